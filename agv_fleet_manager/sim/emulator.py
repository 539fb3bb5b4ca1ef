"""AGV emulator logic (issue 15 item 6): many AGVs that report on their own, not in lockstep,
and faults per AGV. No ROS here: the ``agv_emulator`` node
(:mod:`agv_fleet_manager.ros.agv_emulator_node`) hands it the clock and the route commands
and publishes what :meth:`Emulator.due` returns.

Motion: each AGV drives a *vehicle* made by the host's ``make_vehicle(agv_id, cells, cell,
speed_mps)`` (the node passes the mock AGV's
:class:`~agv_fleet_manager.ros.mock_vehicle.MockAgv`: this layer may not import ``ros``). Its
protocol: ``on_command(cmd, now_s) -> (accepted, why)``, ``update(now_s) -> state`` (a frozen
dataclass with ``agv_id, stamp_s, x, y, yaw, speed_mps, status, cell, edge_*``) and the
attribute ``cell`` (read; ``target`` and ``cmd`` too where it has them); optionally
``advance(now_s)`` (moves it as ``update`` does, no state) with ``xy`` and ``yaw``. A fault
that makes an AGV disobey, or a jump off the lane cells, hands its motion to a
:class:`FreeMover` until it is cleared (it hands back on reaching a cell).

Reporting: an AGV measures its state every ``1/rate_hz`` s times ``1 ± jitter`` (uniform),
from a random phase. Faults (:class:`Faults`) decide what goes out: ``drop`` (probability a
state is not sent), ``delay_s`` (sent that much after it was measured: the stamp is older
than the send time), ``future_s`` (stamped that far ahead), ``freeze`` (nothing sent; it
still follows its commands), ``bad_pose`` (that pose reported instead of the true one);
and how it drives: ``ignore_commands`` (``last``: keeps its last command, ``stand``,
``move``: drives on along the lanes, straightest at each branch from the first, never
waiting), ``too_fast`` (its commanded cells at that multiple of
the speed), ``off_route`` (leaves its commanded cells at the first branch), ``breakdown``
(stops where it is, reports STATUS_ERROR at once, as a vehicle sends its state on an error,
then at its rate, and takes no command until cleared). Actions:
``jump`` (teleport to ``(x, y)`` or a random free lane cell) and ``share_id`` (a second,
parked vehicle at ``(x, y)`` or a random free cell publishing under this AGV's id; None
removes it). :class:`~agv_fleet_manager.sim.emulator_metrics.Metrics` records what was
sent and received and checks the true bodies against each other.

Truth grid (:meth:`Emulator.truth_grid`): every body's true pose at the instants
``k * every_s`` of the clock, exactly, whatever the host's timers do: before anything moves an
AGV past a grid instant, every body is taken to that instant and handed to the sink. Emulators
in several processes on one clock thus sample the same instants, and their samples can be
checked against each other (``benchmarks/node_load.py`` does).
"""

from __future__ import annotations

import heapq
import math
import random
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import fields, replace

import numpy as np
from scipy.spatial import cKDTree

from ..control.messages import STATUS_ERROR, STATUS_HOLDING, STATUS_MOVING, CommandSpec
from ..core.cells import CellGraph, CellId
from .emulator_faults import Faults, FreeMover, check_number, successors, update_faults
from .emulator_metrics import Metrics

__all__ = ["Emulator", "EmulatedAgv", "Faults", "FreeMover", "RATE_RANGE_HZ",
           "update_faults"]
RATE_RANGE_HZ = (0.2, 50.0)


def _cells_after(cmd: CommandSpec | None, now_s: float) -> list[CellId]:
    return [w.cell for w in cmd.waypoints if w.stamp_s > now_s] if cmd else []


def _to_first_branch(cells: CellGraph, cell: CellId, path: list[CellId]) -> list[CellId]:
    """``path`` (the commanded cells after ``cell``) without its waits, up to the first cell
    with a choice of next move (none when ``cell`` is one)."""
    succ = successors(cells)
    out: list[CellId] = []
    if len(succ.get(cell, ())) > 1:
        return out
    for c in path:
        if c == (out[-1] if out else cell):
            continue  # it does not wait
        out.append(c)
        if len(succ.get(c, ())) > 1:
            break
    return out


class EmulatedAgv:
    """One emulated vehicle: its motion, faults, reporting schedule and pending sends."""

    def __init__(self, key: str, publish_as: str, cells: CellGraph, cell: CellId,
                 speed_mps: float, make_vehicle: Callable, period_s: float, jitter: float,
                 rng: random.Random, now_s: float, mover: FreeMover | None = None):
        self.key, self.publish_as, self.mover = key, publish_as, mover
        self.cells, self.speed_mps, self.make_vehicle = cells, speed_mps, make_vehicle
        self.vehicle = make_vehicle(publish_as, cells, cell, speed_mps)
        self.period_s, self.jitter, self.rng = period_s, jitter, rng
        self.faults = Faults()
        self.next_measure_s = now_s + rng.uniform(0.0, period_s)
        self.last_measure_s = self.next_measure_s - period_s
        self.pending: deque = deque()  # (send at s, state): delayed states
        self.version = 0

    def place(self, cell: CellId) -> None:
        """A new vehicle model at ``cell`` (it drives by its commands again)."""
        self.mover = None
        self.vehicle = self.make_vehicle(self.publish_as, self.cells, cell, self.speed_mps)

    def _move(self, now_s: float) -> FreeMover | None:
        m = self.mover
        if m is not None:
            m.update(now_s)
            if m.release and m.target is None:  # cleared, and at a cell: hand back
                self.place(m.cell)
                return None
        return self.mover

    def pose(self, now_s: float) -> tuple[float, float, float]:
        """True (x, y, yaw) at ``now_s`` (moves it there)."""
        m = self._move(now_s)
        if m is not None:
            return (*m.xy, m.yaw)
        v = self.vehicle
        if hasattr(v, "advance"):  # moves it without making a state
            v.advance(now_s)
            return v.xy[0], v.xy[1], v.yaw
        s = v.update(now_s)
        return s.x, s.y, s.yaw

    def state(self, now_s: float):
        """Its true state at ``now_s``, as the vehicle model reports it."""
        m = self._move(now_s)
        s = self.vehicle.update(now_s)
        if m is None:
            return s
        return replace(s, x=m.xy[0], y=m.xy[1], yaw=m.yaw, cell=m.cell, edge_from="",
                       edge_to="", edge_offset_m=0.0,
                       speed_mps=m.speed_mps if m.moving else 0.0,
                       status=STATUS_ERROR if self.faults.breakdown else
                       STATUS_MOVING if m.moving else STATUS_HOLDING)

    def next_s(self) -> float:
        return min(self.next_measure_s, self.pending[0][0]) if self.pending else \
            self.next_measure_s

    def step(self, now_s: float, metrics: Metrics) -> list:
        """Measure (if due) and release delayed states: the states to send now."""
        out = []
        if now_s >= self.next_measure_s - 1e-9:
            f = self.faults
            st = self.state(now_s)
            if f.bad_pose is not None:
                st = replace(st, x=f.bad_pose[0], y=f.bad_pose[1])
            if f.future_s:
                st = replace(st, stamp_s=st.stamp_s + f.future_s)
            metrics.measured += 1
            if f.freeze:
                metrics.frozen += 1
            elif f.drop and self.rng.random() < f.drop:
                metrics.dropped += 1
            elif f.delay_s:
                self.pending.append((now_s + f.delay_s, st))
            else:
                out.append(st)
            self.last_measure_s = now_s
            gap = self.period_s * (1.0 + self.jitter * self.rng.uniform(-1.0, 1.0))
            self.next_measure_s = max(self.next_measure_s + gap, now_s + 0.2 * gap)
        while self.pending and self.pending[0][0] <= now_s + 1e-9:
            out.append(self.pending.popleft()[1])
        return out

    def set_motion(self, now_s: float) -> str:
        """Hand the motion to a mover or back to the vehicle, as the faults say."""
        f, v = self.faults, self.vehicle
        x, y, yaw = self.pose(now_s)
        m = self.mover
        if f.uncontrolled:
            if m is None:
                path = _cells_after(getattr(v, "cmd", None), now_s)
                if f.off_route or f.ignore_commands == "move":  # its own way from the
                    path = _to_first_branch(self.cells, v.cell, path)  # first branch on
                m = self.mover = FreeMover(self.cells, v.cell, (x, y), yaw, 0.0, now_s,
                                           getattr(v, "target", None), path)
            m.release, m.beyond = False, not f.too_fast
            m.speed_mps = 0.0 if f.ignore_commands == "stand" or f.breakdown else \
                self.speed_mps * (f.too_fast or 1.0)
            return "uncontrolled"
        if m is None:
            return ""
        if m.target is None:  # at a cell (or lost off the cells: back on its nearest one)
            self.place(m.cell)
            return "controlled"
        m.release, m.speed_mps = True, self.speed_mps  # drives on to its next cell first
        return "releasing at its next cell"


class Emulator:
    """Every emulated AGV of one process.

    Args:
        cells: the plant's cells (of speed x dt, as the mock AGVs cut them).
        starts: AGV id -> start cell.
        speed_mps: the plant's speed.
        make_vehicle: see the module docstring.
        rates_hz: AGV id -> report rate (Hz, 0.2-50); jitter: fraction of the period.
        safety_distance_m, footprints: for the independent check of the true bodies
            (footprints: AGV id -> Footprint; a twin has its AGV's).
        now_s: the start instant; seed: phases, jitter, drops and random places.
    """

    def __init__(self, cells: CellGraph, starts: Mapping[str, CellId], speed_mps: float,
                 make_vehicle: Callable, rates_hz: Mapping[str, float], jitter: float,
                 safety_distance_m: float, footprints: Mapping, now_s: float, seed: int = 0):
        self.cells, self.speed, self.make_vehicle = cells, float(speed_mps), make_vehicle
        self.jitter, self.footprints = jitter, dict(footprints)
        self.rng = random.Random(seed)
        self.units: dict[str, EmulatedAgv] = {}
        for a, c in starts.items():
            self.units[a] = self._unit(a, a, c, rates_hz[a], jitter, now_s)
        self.metrics = Metrics(list(starts), safety_distance_m, now_s)
        self._heap: list = []
        self._seq = 0
        for u in self.units.values():
            self._push(u)
        self._grid_s = 0.0
        self._next_grid = math.inf
        self._sink: Callable | None = None

    def truth_grid(self, every_s: float, sink: Callable, now_s: float) -> None:
        """From now on, call ``sink(t, keys, xy, yaw)`` with every body's true pose at each
        instant ``t = k * every_s`` (k an integer) as the clock passes it (see the module)."""
        every_s = check_number(every_s, "truth grid interval (s)", 0.01, 3600.0)
        self._grid_s, self._sink = every_s, sink
        self._next_grid = math.ceil(now_s / every_s - 1e-9) * every_s

    def _catch_up(self, now_s: float) -> None:
        """Hand the sink every grid instant up to ``now_s`` before anything moves past it."""
        while self._next_grid <= now_s + 1e-9:
            t = self._next_grid
            self._next_grid = (round(t / self._grid_s) + 1) * self._grid_s
            self._sink(t, *self._poses(t))

    def _unit(self, key: str, publish_as: str, cell: CellId, rate_hz: float, jitter: float,
              now_s: float, mover: FreeMover | None = None) -> EmulatedAgv:
        return EmulatedAgv(key, publish_as, self.cells, cell, self.speed, self.make_vehicle,
                           self._period(rate_hz, publish_as), jitter,
                           random.Random(self.rng.random()), now_s, mover)

    @staticmethod
    def _period(rate_hz: float, agv: str) -> float:
        lo, hi = RATE_RANGE_HZ
        if not lo <= rate_hz <= hi:
            raise ValueError(f"report rate of AGV {agv} = {rate_hz!r} Hz is out of [{lo}, {hi}]")
        return 1.0 / rate_hz

    def _push(self, u: EmulatedAgv) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (u.next_s(), self._seq, u.key, u.version))

    def next_due_s(self) -> float:
        return self._heap[0][0] if self._heap else math.inf

    def due(self, now_s: float) -> list:
        """The states to publish at ``now_s`` (each under its ``agv_id``), in order."""
        self._catch_up(now_s)
        out = []
        while self._heap and self._heap[0][0] <= now_s + 1e-9:
            _, _, key, version = heapq.heappop(self._heap)
            u = self.units.get(key)
            if u is None or u.version != version:
                continue
            for st in u.step(now_s, self.metrics):
                st = st if st.agv_id == u.publish_as else replace(st, agv_id=u.publish_as)
                self.metrics.sent(st, now_s, twin=u.key != u.publish_as)
                out.append(st)
            self._push(u)
        return out

    def on_command(self, agv: str, cmd: CommandSpec, now_s: float,
                   dds_recv_s: float | None = None) -> str:
        """Hand ``cmd`` (for ``agv``, received at ``now_s``; by DDS at ``dds_recv_s``) to its
        AGV as its faults allow; returns '' (accepted), 'ignored' or the vehicle's reason
        for refusing it."""
        self._catch_up(now_s)
        u = self.units[agv]
        before = u.pose(now_s)
        self.metrics.command(agv, cmd, now_s, before, dds_recv_s=dds_recv_s)
        f, m = u.faults, u.mover
        if m is not None and not m.release:
            if f.too_fast:
                m.follow(_cells_after(cmd, now_s))
            if f.off_route:
                m.avoid = frozenset(w.cell for w in cmd.waypoints)
        if m is not None or f.ignore_commands == "last":
            self.metrics.ignore(agv)
            return "ignored"
        ok, why = u.vehicle.on_command(cmd, now_s)
        self.metrics.moved_on_command(agv, before, u.pose(now_s))
        if ok or "not newer" in why:
            return ""
        self.metrics.refusal(agv, why, now_s)
        return why or "refused"

    def set_faults(self, agv: str, changes: Mapping, now_s: float) -> list[str]:
        """Apply fault ``changes`` to ``agv`` (merged into its faults); what happened."""
        u = self.units.get(agv)
        if u is None or u.key != u.publish_as:
            raise ValueError(f"no emulated AGV {agv!r}; this emulator has "
                             f"{self.agv_ids()[:20]}")
        self._catch_up(now_s)
        was_broken = u.faults.breakdown
        u.faults, actions = update_faults(u.faults, changes, agv)
        done = [x for x in [u.set_motion(now_s)] if x]
        if u.faults.breakdown and not was_broken:  # an error is an event: its state goes
            u.next_measure_s = now_s  # out now (VDA 5050 2.1, 6.10), then at its rate
            u.version += 1
            self._push(u)
        if "jump" in actions:
            done.append(self._jump(u, actions["jump"], now_s))
        if "share_id" in actions:
            done.append(self._twin(u, actions["share_id"], now_s))
        return done

    def agv_ids(self) -> list[str]:
        return [k for k, u in self.units.items() if k == u.publish_as]

    def clear(self, agv: str | None, now_s: float) -> None:
        """Every fault of ``agv`` (None: of every AGV) off, its twin removed."""
        for a in [agv] if agv else self.agv_ids():
            self.set_faults(a, {f.name: getattr(Faults(), f.name) for f in fields(Faults)},
                            now_s)
            self.units.pop(f"{a}#twin", None)

    def set_rate(self, agv: str | None, rate_hz: float | None, jitter: float | None) -> None:
        for u in [self.units[agv]] if agv else list(self.units.values()):
            if rate_hz is not None:
                u.period_s = self._period(rate_hz, u.key)
                u.next_measure_s = min(u.next_measure_s, u.last_measure_s + u.period_s)
            if jitter is not None:
                u.jitter = check_number(jitter, "jitter", 0.0, 0.9)
            u.version += 1
            self._push(u)

    def free_cell(self, now_s: float, margin_m: float = 1.0) -> CellId:
        """A random lane cell at least the safety distance + ``margin_m`` from every body."""
        xy = self.true_xy(now_s)[1]
        d, _ = cKDTree(xy).query(self.cells.xy)
        ok = np.flatnonzero(d >= self.metrics.safety_m + margin_m)
        if not len(ok):
            raise ValueError("no lane cell is free of the other AGVs; give a pose instead")
        return int(ok[self.rng.randrange(len(ok))])

    def _place(self, where, now_s: float) -> tuple[CellId, tuple[float, float], bool]:
        if where == "random":
            c = self.free_cell(now_s)
            return c, tuple(map(float, self.cells.xy[c])), True
        c, d = self.cells.nearest_cell(*where)
        return c, where, d < 0.05

    def _jump(self, u: EmulatedAgv, where, now_s: float) -> str:
        c, xy, on_cell = self._place(where, now_s)
        if u.faults.uncontrolled or not on_cell:  # off the cells it stands there, lost
            m = u.mover or FreeMover(self.cells, c, xy, u.pose(now_s)[2], 0.0, now_s)
            m.cell, m.target, m.xy, m.path, m.t = c, None, xy, deque(), now_s
            u.mover = m
        else:
            u.place(c)
        return f"jumped to ({xy[0]:.2f}, {xy[1]:.2f}), cell {c}"

    def _twin(self, u: EmulatedAgv, where, now_s: float) -> str:
        key = f"{u.publish_as}#twin"
        if where is None:
            return "twin removed" if self.units.pop(key, None) else ""
        c, xy, _ = self._place(where, now_s)
        twin = self.units[key] = self._unit(key, u.publish_as, c, 1.0 / u.period_s, u.jitter,
                                            now_s, FreeMover(self.cells, c, xy, 0.0, 0.0, now_s))
        self._push(twin)
        return f"twin of {u.publish_as} at ({xy[0]:.2f}, {xy[1]:.2f}), cell {c}"

    def true_xy(self, now_s: float) -> tuple[list[str], np.ndarray, np.ndarray]:
        """(unit keys, true centres (n, 2), headings (n,)) of every body now."""
        self._catch_up(now_s)
        return self._poses(now_s)

    def _poses(self, now_s: float) -> tuple[list[str], np.ndarray, np.ndarray]:
        keys = list(self.units)
        poses = np.array([self.units[k].pose(now_s) for k in keys], dtype=float).reshape(-1, 3)
        return keys, poses[:, :2], poses[:, 2]

    def check(self, now_s: float) -> None:
        """The independent safety check of the true bodies at ``now_s``."""
        keys, xy, yaw = self.true_xy(now_s)
        fps = [self.footprints[k.split("#")[0]] for k in keys]
        self.metrics.check(now_s, keys, xy, yaw, fps)
