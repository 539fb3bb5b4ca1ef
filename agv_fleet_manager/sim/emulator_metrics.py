"""What the AGV emulator (:mod:`agv_fleet_manager.sim.emulator`) measures, from its side.

* States measured, sent, dropped, frozen; commands received per AGV and per cycle (a
  command's ``plan_id`` is the planner's cycle: ``cycles`` is ``[plan_id, AGVs, holds]``),
  ignored and refused (with the vehicle's reason).
* Latencies (ms percentiles): ``used_state_to_command`` (the send time of the state a plan
  was built from, as the planner's status names it by stamp, to the receipt of that cycle's
  command: issue 15 item 5), ``state_to_next_command`` (every state's send time to the next
  command received for that AGV), ``instant_to_command`` (the command's stamp, the last
  time step before it was sent, to its receipt), ``due_to_command`` (the instant the
  cycle's timer fired and its states were taken, from the planner's ``/diagnostics``
  ``cycle_due_s``, to that cycle's command's DDS receipt at the AGV: the planner's
  reaction time, processing and delivery together, not the emulator's own callback
  queue), ``dds_to_callback`` (DDS receipt to the callback),
  ``plan_instant_to_command`` (the instant a cycle's plan is for, from its status, to that
  cycle's command taken by the AGV: above 0, the AGV took the plan after its instant, while
  others may already have driven it).
* Commands that put an AGV behind: ``backward`` (the command's position at its receipt lies
  behind where the AGV truly is, along its heading), ``behind_reported`` (behind the last
  pose it sent: issue 15 item 2 asks for holds at or ahead of it) and ``teleport`` (how far
  the vehicle model's position changed on taking it: what the mock AGV does with it).
* Safety of the true bodies (twins included), at each :meth:`check`, with
  :class:`~agv_fleet_manager.sim.measure.PlaneMeter` (shared with the simulator and the
  fleet monitor, never with the planner or its validator): centres closer than the safety
  distance (near misses) and bodies overlapping (contacts); and the distance the true
  bodies drove between checks (``distance_m``: does the fleet move?).
"""

from __future__ import annotations

import math
from array import array
from collections import defaultdict

import numpy as np
from scipy.spatial import cKDTree

from ..control.messages import CommandSpec
from .measure import PlaneMeter

MAX_EVENTS = 50  # violations / refusals kept for the report
BEHIND_M = 0.01  # a commanded position this far behind (along the heading) counts


def percentiles_ms(values_s) -> dict:
    a = np.asarray(values_s, dtype=float) * 1e3
    if not len(a):
        return {"n": 0}
    p = np.percentile(a, [50, 90, 99])
    return {"n": int(len(a)), "p50": round(float(p[0]), 1), "p90": round(float(p[1]), 1),
            "p99": round(float(p[2]), 1), "max": round(float(a.max()), 1)}


def command_xy(cmd: CommandSpec, t_s: float) -> tuple[float, float] | None:
    """Where ``cmd`` puts its AGV at ``t_s`` (straight lines between waypoints)."""
    w = cmd.waypoints
    if not w:
        return None
    if t_s <= w[0].stamp_s:
        return w[0].x, w[0].y
    for a, b in zip(w, w[1:]):
        if t_s < b.stamp_s:
            f = (t_s - a.stamp_s) / (b.stamp_s - a.stamp_s)
            return a.x + f * (b.x - a.x), a.y + f * (b.y - a.y)
    return w[-1].x, w[-1].y


def _us(t_s: float) -> int:
    return int(round(t_s * 1e6))


class Metrics:
    """Counters and samples of one emulator since ``start_s`` (see the module docstring)."""

    def __init__(self, agv_ids, safety_distance_m: float, start_s: float):
        self.agv_ids = list(agv_ids)
        self.safety_m = float(safety_distance_m)
        self._meter: tuple[tuple, PlaneMeter] | None = None
        #: called as ``on_behind(kind, agv, now_s, behind_m, hold)`` for each command counted
        #: in ``backward`` or ``behind_reported`` (kind): a host that knows more (the soak:
        #: was that AGV under a fault?) classes them (kept through :meth:`reset`)
        self.on_behind = None
        self.reset(start_s)

    def reset(self, now_s: float) -> None:
        self.start_s = now_s
        self.measured = self.frozen = self.dropped = self.twin_sent = 0
        self.sent_n = 0
        self.commands: dict[str, int] = dict.fromkeys(self.agv_ids, 0)
        self.ignored = 0
        self.refusals: list[tuple[float, str, str]] = []
        self.refused = 0
        self.per_cycle: dict[int, list[int]] = defaultdict(lambda: [0, 0])  # [AGVs, holds]
        self.lat = {k: array("d") for k in ("used_state_to_command", "state_to_next_command",
                                            "instant_to_command", "dds_to_callback",
                                            "due_to_command", "plan_instant_to_command")}
        self._unanswered: dict[str, array] = defaultdict(lambda: array("d"))
        self._sends: dict[str, dict[int, float]] = defaultdict(dict)  # stamp us -> send s
        self._recv: dict[str, dict[int, float]] = defaultdict(dict)  # plan id -> receipt s
        self._dds: dict[str, dict[int, float]] = defaultdict(dict)  # plan id -> DDS receipt s
        self._inputs: dict[int, tuple] = {}  # cycle -> (agvs, stamps) from the status
        self._due: dict[int, float] = {}  # cycle -> its due instant (planner diagnostics)
        self._instant: dict[int, float] = {}  # cycle -> its plan's instant (its status)
        self.statuses: list[tuple] = []
        self.backward = {"count": 0, "max_m": 0.0, "holds": 0, "worst": None}
        self.behind_reported = {"count": 0, "max_m": 0.0, "holds": 0, "worst": None}
        self._last_sent: dict[str, tuple[float, float, float]] = {}
        self.teleport = {"count": 0, "back_count": 0, "max_back_m": 0.0, "max_fwd_m": 0.0}
        self.checks = self.near = self.contacts = 0
        self.min_centre_m = math.inf
        self.violations: list[dict] = []
        self.pairs_near: dict[tuple[str, str], float] = {}
        self.distance_m = 0.0  # driven by the true bodies, summed over the checks
        self._check_xy: dict[str, tuple[float, float]] = {}

    # -- traffic --------------------------------------------------------------------------

    def sent(self, st, now_s: float, twin: bool = False) -> None:
        if twin:
            self.twin_sent += 1
            return
        self.sent_n += 1
        if math.isfinite(st.x) and math.isfinite(st.y):
            self._last_sent[st.agv_id] = (st.x, st.y, st.yaw)
        self._unanswered[st.agv_id].append(now_s)
        self._sends[st.agv_id][_us(st.stamp_s)] = now_s

    def command(self, agv: str, cmd: CommandSpec, now_s: float, pose, cells=None,
                dds_recv_s: float | None = None) -> None:
        """A command received at ``now_s`` while the AGV truly was at ``pose`` (x, y, yaw)."""
        self.commands[agv] = self.commands.get(agv, 0) + 1
        pc = self.per_cycle[cmd.plan_id]
        pc[0] += 1
        pc[1] += bool(cmd.hold)
        self._recv[agv][cmd.plan_id] = now_s
        self._dds[agv][cmd.plan_id] = now_s if dds_recv_s is None else dds_recv_s
        self.lat["instant_to_command"].append(now_s - cmd.stamp_s)
        if dds_recv_s is not None:
            self.lat["dds_to_callback"].append(now_s - dds_recv_s)
        un = self._unanswered[agv]
        self.lat["state_to_next_command"].extend(now_s - s for s in un)
        del un[:]
        xy = command_xy(cmd, now_s)
        if xy is None:
            return
        self._behind("backward", agv, cmd, now_s, xy, pose)
        if agv in self._last_sent:
            self._behind("behind_reported", agv, cmd, now_s, xy, self._last_sent[agv])

    def _behind(self, kind: str, agv: str, cmd: CommandSpec, now_s: float, xy, pose) -> None:
        """Count ``cmd`` in record ``kind`` when ``xy`` lies behind ``pose`` (x, y, yaw) on
        its lane."""
        rec = getattr(self, kind)
        x, y, yaw = pose
        dx, dy = xy[0] - x, xy[1] - y
        behind = -(dx * math.cos(yaw) + dy * math.sin(yaw))
        lateral = abs(-dx * math.sin(yaw) + dy * math.cos(yaw))
        if behind > BEHIND_M and lateral < 0.3:
            rec["count"] += 1
            rec["holds"] += bool(cmd.hold)
            if behind > rec["max_m"]:
                rec["max_m"] = round(behind, 3)
                rec["worst"] = {"agv": agv, "plan_id": cmd.plan_id, "t": round(now_s, 3),
                                "hold": cmd.hold, "from_xy": [round(x, 3), round(y, 3)],
                                "commanded_xy": [round(xy[0], 3), round(xy[1], 3)]}
            if self.on_behind is not None:
                self.on_behind(kind, agv, now_s, behind, bool(cmd.hold))

    def moved_on_command(self, agv: str, before, after) -> None:
        """How the vehicle model's position changed on taking a command (no time passed)."""
        dx, dy = after[0] - before[0], after[1] - before[1]
        if math.hypot(dx, dy) < 0.01:
            return
        along = dx * math.cos(before[2]) + dy * math.sin(before[2])
        t = self.teleport
        t["count"] += 1
        if along < 0:
            t["back_count"] += 1
            t["max_back_m"] = max(t["max_back_m"], round(-along, 3))
        else:
            t["max_fwd_m"] = max(t["max_fwd_m"], round(along, 3))

    def ignore(self, agv: str) -> None:
        self.ignored += 1

    def refusal(self, agv: str, why: str, now_s: float) -> None:
        self.refused += 1
        if len(self.refusals) < MAX_EVENTS:
            self.refusals.append((round(now_s, 3), agv, why[:200]))

    def status(self, cycle: int, backend: str, instant_s: float, agvs, stamps, stale,
               recv_s: float) -> None:
        """A planner status (received at ``recv_s``): what its plan was built from."""
        self.statuses.append((int(cycle), backend, round(instant_s, 3), len(stale),
                              round(recv_s - instant_s, 3)))
        if cycle > 0:
            self._inputs[int(cycle)] = (list(agvs), list(stamps))
            self._instant[int(cycle)] = float(instant_s)
        self._match(before_cycle=int(cycle))
        cutoff = recv_s - 60.0
        for a in list(self._sends):
            d = self._sends[a]
            if len(d) > 4096:
                self._sends[a] = {k: s for k, s in d.items() if s >= cutoff}

    def due(self, cycle: int, due_s: float) -> None:
        """The planner's diagnostics: ``cycle``'s timer fired (its states were taken) at
        ``due_s``; paired with that cycle's commands like the status inputs."""
        if cycle > 0:
            self._due[int(cycle)] = float(due_s)

    def _match(self, before_cycle: int | None = None) -> None:
        """Pair each status's input stamps with the state sends and that cycle's commands
        (cycles before ``before_cycle``: their commands have surely arrived)."""
        for cyc in sorted(self._inputs):
            if before_cycle is not None and cyc >= before_cycle:
                break
            agvs, stamps = self._inputs.pop(cyc)
            for a, st in zip(agvs, stamps):
                sent = self._sends.get(a, {}).get(_us(st)) if st >= 0 else None
                recv = self._recv.get(a, {}).get(cyc)
                if sent is not None and recv is not None:
                    self.lat["used_state_to_command"].append(recv - sent)
        self._pair(self._instant, self._recv, "plan_instant_to_command", before_cycle)
        self._pair(self._due, self._dds, "due_to_command", before_cycle)
        for d in (*self._recv.values(), *self._dds.values()):
            if len(d) > 64:
                for k in sorted(d)[:-32]:
                    del d[k]

    def _pair(self, starts: dict[int, float], ends: dict[str, dict[int, float]], key: str,
              before_cycle: int | None) -> None:
        """For each cycle in ``starts`` (cycle -> an instant; taken out) before
        ``before_cycle``: each AGV's time in ``ends`` (AGV -> cycle -> time) less it, into
        latency ``key``."""
        for cyc in sorted(starts):
            if before_cycle is not None and cyc >= before_cycle:
                break
            t0 = starts.pop(cyc)
            for d in ends.values():
                if cyc in d:
                    self.lat[key].append(d[cyc] - t0)

    # -- safety ---------------------------------------------------------------------------

    def check(self, now_s: float, keys, xy: np.ndarray, yaw: np.ndarray, footprints) -> None:
        sig = tuple(keys)
        if self._meter is None or self._meter[0] != sig:
            self._meter = (sig, PlaneMeter(self.safety_m, footprints))
        inst = self._meter[1].measure(xy, yaw)
        self.checks += 1
        last = self._check_xy
        for k, (x, y) in zip(keys, xy.tolist()):
            if k in last:
                self.distance_m += math.hypot(x - last[k][0], y - last[k][1])
            last[k] = (x, y)
        if len(xy) > 1:
            d, _ = cKDTree(xy).query(xy, k=2)
            self.min_centre_m = min(self.min_centre_m, float(d[:, 1].min()))
        self.near += len(inst.near)
        self.contacts += len(inst.contact)
        for i, j in sorted(inst.near | inst.contact):
            pair = (keys[i], keys[j])
            d = inst.centre_m[(i, j)]
            self.pairs_near[pair] = min(d, self.pairs_near.get(pair, math.inf))
            if len(self.violations) < MAX_EVENTS:
                self.violations.append({"t": round(now_s, 3), "a": keys[i], "b": keys[j],
                                        "centre_m": round(d, 3),
                                        "contact": (i, j) in inst.contact})

    # -- report ---------------------------------------------------------------------------

    def report(self, now_s: float, samples: bool = False) -> dict:
        """Everything since the last reset; ``samples``: also every latency sample (s), for
        merging the reports of several emulators."""
        self._match()
        per_agv = list(self.commands.values())
        extra = {"latency_samples_s": {k: [round(x, 5) for x in v] for k, v in
                                       self.lat.items()}} if samples else {}
        return extra | {
            "window_s": [round(self.start_s, 3), round(now_s, 3)],
            "agvs": len(self.agv_ids),
            "states": {"measured": self.measured, "sent": self.sent_n,
                       "dropped": self.dropped, "frozen": self.frozen,
                       "twin_sent": self.twin_sent},
            "commands": {"received": sum(per_agv), "per_agv": dict(self.commands),
                         "ignored": self.ignored, "refused": self.refused,
                         "refusals": self.refusals[:10]},
            "cycles": [[c, n, h] for c, (n, h) in sorted(self.per_cycle.items())],
            "statuses": self.statuses,
            "latency_ms": {k: percentiles_ms(v) for k, v in self.lat.items()},
            "backward": self.backward, "behind_reported": self.behind_reported,
            "teleport": self.teleport,
            "distance_m": round(self.distance_m, 1),
            "safety": {"checks": self.checks, "safety_distance_m": self.safety_m,
                       "min_centre_m": None if math.isinf(self.min_centre_m)
                       else round(self.min_centre_m, 3),
                       "near_misses": self.near, "contacts": self.contacts,
                       "pairs": {f"{a}|{b}": round(d, 3) for (a, b), d in
                                 sorted(self.pairs_near.items())[:MAX_EVENTS]},
                       "violations": self.violations[:20]},
        }
