"""What the fleet monitor measures from the AGV states it observes (the demo's and the
integration tests' independent check).

It shares no code with the planner's conflict index or the plan validator: safety is
measured in the plane by :mod:`agv_fleet_manager.sim.measure` (the simulator's own
measurement): each AGV's body (its footprint from the plant file, facing its reported yaw,
else its motion, else its lane) is tested against the others'; bodies overlapping is a
collision, centres closer than the safety distance a safety violation (a near miss). The
distance along the lanes (each pose projected onto the nearest physical lane, Dijkstra over
plant nodes) is reported too, for information. States are grouped by stamp (the mock AGVs
all report at the same instants under the lockstep clock) and each group is checked.
Working rate is measured per time step ``dt``: an AGV that did not move between two
consecutive step instants waited that step, at the cell it stood on.

With ``substeps`` > 1, collisions and near misses are also checked at points between two
consecutive checked instants (at most ``dt`` apart), moving each AGV in a straight line
between its two reported positions (the mock AGVs' motion model; what a head-on swap or a
corner cut between two reports would hide). With goals (one-shot runs), it records when
each AGV came to rest at its goal for good (the last time it arrived there and stayed), and
the first instant at which every AGV stood at its goal.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

from ..core.cells import CellGraph
from ..core.plant import Footprint, Plant
from ..core.plant_model import DEFAULT_WIDTH_RATIO
from ..sim.measure import PlaneMeter, lane_headings


class LaneGeometry:
    """Points on lanes and distances along them (m)."""

    def __init__(self, plant: Plant, cutoff_m: float = 50.0):
        self.plant = plant
        self.lanes = plant.physical_lanes()
        self.length = np.array([
            plant.graph.edges[u, v]["length_m"] if plant.graph.has_edge(u, v)
            else plant.graph.edges[v, u]["length_m"] for u, v in self.lanes])
        self.a = np.array([plant.xy(u) for u, _ in self.lanes], dtype=float)
        self.b = np.array([plant.xy(v) for _, v in self.lanes], dtype=float)
        self._und = nx.Graph()
        for (u, v), L in zip(self.lanes, self.length):
            self._und.add_edge(u, v, length_m=float(L))
        self.cutoff_m = cutoff_m
        self._from: dict = {}

    def locate(self, x: float, y: float) -> tuple[int, float, float]:
        """(lane index, offset from the lane's first node along it (m), distance to it (m))."""
        p = np.array([x, y])
        d = self.b - self.a
        dd = np.einsum("ij,ij->i", d, d)
        s = np.clip(np.einsum("ij,ij->i", p - self.a, d) / dd, 0.0, 1.0)
        dist = np.hypot(*(p - (self.a + s[:, None] * d)).T)
        k = int(np.argmin(dist))
        return k, float(s[k] * self.length[k]), float(dist[k])

    def _node_dist(self, a, b) -> float:
        if a == b:
            return 0.0
        d = self._from.get(a)
        if d is None:
            d = nx.single_source_dijkstra_path_length(self._und, a, cutoff=self.cutoff_m,
                                                      weight="length_m")
            self._from[a] = d
        return d.get(b, math.inf)

    def distance(self, p1: tuple[int, float], p2: tuple[int, float]) -> float:
        """Distance along lanes between two located points ``(lane, offset)`` (m; inf beyond
        the cutoff)."""
        (l1, o1), (l2, o2) = p1, p2
        best = abs(o1 - o2) if l1 == l2 else math.inf
        (u1, v1), (u2, v2) = self.lanes[l1], self.lanes[l2]
        L1, L2 = self.length[l1], self.length[l2]
        for n1, d1 in ((u1, o1), (v1, L1 - o1)):
            for n2, d2 in ((u2, o2), (v2, L2 - o2)):
                best = min(best, d1 + self._node_dist(n1, n2) + d2)
        return float(best)


def _percentiles(values_s: Sequence[float]) -> dict[str, float]:
    if not values_s:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    a = np.asarray(values_s) * 1000.0
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


@dataclass
class _Pending:
    pos: dict[str, tuple[float, float]] = field(default_factory=dict)
    yaw: dict[str, float] = field(default_factory=dict)


def _footprint(plant: Plant, agv_id: str, length_m: float) -> Footprint:
    """AGV ``agv_id``'s body: its own size from the plant's fleet section, else
    ``length_m`` long (the plant's width where that is the plant's length, else
    ``DEFAULT_WIDTH_RATIO`` of it)."""
    own = next((f for f in plant.fleet if f.agv_id == agv_id), None)
    if own is not None and (own.agv_length_m is not None or own.agv_width_m is not None):
        return plant.footprint(agv_id)
    if abs(length_m - plant.params.agv_length_m) < 1e-12:
        return plant.params.footprint
    return Footprint(length_m, DEFAULT_WIDTH_RATIO * length_m)


class FleetObserver:
    """Accumulates safety and work metrics from observed states, statuses and commands.

    Args:
        plant, cells: the site (cells only to bin waiting time for the waiting-time map).
        agv_ids: the AGVs to watch.
        dt_s: the time step; working rate is counted at multiples of it.
        safety_distance_m: required distance between centres in the plane.
        agv_length_m: the body length of AGVs without their own size in the plant's fleet
            section (:func:`_footprint`); bodies overlapping is a collision.
        goals: AGV id -> goal position (x, y) in m, for one-shot arrival times (optional).
        substeps: collisions and near misses are also checked at ``substeps - 1`` points
            between consecutive checked instants (1: only at the reported instants).
        goal_tolerance_m: an AGV this close to its goal position is there.
    """

    def __init__(self, plant: Plant, cells: CellGraph, agv_ids: Sequence[str], dt_s: float,
                 safety_distance_m: float, agv_length_m: float, *,
                 goals: Mapping[str, tuple[float, float]] | None = None, substeps: int = 1,
                 goal_tolerance_m: float = 0.05):
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.agv_ids = tuple(agv_ids)
        self.meter = PlaneMeter(safety_distance_m, [_footprint(plant, a, float(agv_length_m))
                                                    for a in self.agv_ids])
        self._row = {a: k for k, a in enumerate(self.agv_ids)}  # footprint of each AGV
        reach = self.meter.reach
        # distances along lanes only matter up to a few times the pairs' straight distance
        self.geo = LaneGeometry(plant, cutoff_m=max(10.0, 3.0 * reach))
        self.cells = cells
        self._lane_heading = lane_headings(cells)
        self._heading: dict[str, float] = {}  # each AGV's heading at its last checked instant
        self.dt = float(dt_s)
        self.safety = float(safety_distance_m)
        self.length = float(agv_length_m)
        self.window: tuple[float, float] | None = None  # measured plant time [t0, t1]
        self._groups: dict[int, _Pending] = {}
        self._newest = -math.inf
        self.groups_checked = 0
        self.states = 0
        self.min_euclid_m = math.inf  # smallest centre distance in the plane
        self.min_gap_m = math.inf  # smallest clearance between two bodies
        self.min_lane_m = math.inf  # smallest distance along the lanes (information)
        self.worst: dict | None = None
        self.collisions = 0
        self.safety_violations = 0
        self._contact: set[tuple[str, str]] = set()
        self._unsafe: set[tuple[str, str]] = set()
        self.violations: list[dict] = []
        self._last_step: dict[str, tuple[float, float, float]] = {}  # agv -> (t, x, y)
        self.steps = dict.fromkeys(self.agv_ids, 0)
        self.waiting = dict.fromkeys(self.agv_ids, 0)
        self.waiting_s_per_cell = np.zeros(cells.num_cells)
        self.statuses: list[dict] = []
        self.commands = dict.fromkeys(self.agv_ids, 0)
        self.last_command: dict[str, tuple[float, float]] = {}  # agv -> (stamp, expiry)
        # recent history per AGV, attached to violations: (t, x, y) and commands
        self._recent = {a: deque(maxlen=16) for a in self.agv_ids}
        self._recent_cmds = {a: deque(maxlen=3) for a in self.agv_ids}
        self.substeps = substeps
        self._reach = reach
        self._prev_group: tuple[float, dict[str, tuple[float, float]]] | None = None
        self._last_checked: tuple[int, dict[str, tuple[float, float]]] | None = None
        self.interpolated_collisions = 0  # of collisions: seen between two reports
        self._located: dict[tuple[float, float], tuple[int, float, float]] = {}
        unknown = sorted(set(goals or ()) - set(self.agv_ids))
        if unknown:
            raise ValueError(f"goals for AGV(s) {unknown[:10]} that are not watched "
                             f"({list(self.agv_ids)[:10]}...); add them to agv_ids")
        self.goal_xy = {a: (float(x), float(y)) for a, (x, y) in (goals or {}).items()}
        self.goal_tolerance_m = float(goal_tolerance_m)
        self._goal_since: dict[str, float | None] = dict.fromkeys(self.goal_xy)
        self._goal_stamp: dict[str, float] = {}
        self.all_at_goal_s: float | None = None  # first instant every AGV stood at its goal
        self.plan_origin_s: float | None = None  # first cycle that planned everyone

    def set_window(self, t0: float, duration_s: float) -> None:
        self.window = (t0, t0 + duration_s)

    def _in_window(self, t: float) -> bool:
        return self.window is None or self.window[0] - 1e-6 <= t <= self.window[1] + 1e-6

    # -- inputs ---------------------------------------------------------------------------

    def add_state(self, agv_id: str, t: float, x: float, y: float,
                  yaw: float | None = None) -> None:
        """A reported position (m) at plant time ``t``; ``yaw`` (rad) is the AGV's heading
        where the report has one (else it is taken from the AGV's motion, or its lane)."""
        if agv_id not in self.steps or not (math.isfinite(x) and math.isfinite(y)):
            return
        if yaw is not None and not math.isfinite(yaw):
            yaw = None
        self.states += 1
        self._recent[agv_id].append((round(t, 3), round(x, 3), round(y, 3)))
        key = int(round(t * 1e6))
        self._newest = max(self._newest, t)
        self._count_step(agv_id, t, x, y)
        self._note_goal(agv_id, t, x, y)
        last = self._last_checked
        if last is not None and key == last[0]:
            # Another state for the instant just checked (a mock AGV reports again after each
            # command): check the instant again only if the AGV is somewhere else now.
            old = last[1].get(agv_id)
            if old is None or abs(old[0] - x) > 1e-9 or abs(old[1] - y) > 1e-9:
                self._check_group(t, {**last[1], agv_id: (x, y)},
                                  {agv_id: yaw} if yaw is not None else {})
            return
        group = self._groups.setdefault(key, _Pending())
        group.pos[agv_id] = (x, y)
        if yaw is not None:
            group.yaw[agv_id] = yaw
        done = [k for k, g in self._groups.items()
                if len(g.pos) == len(self.agv_ids) or k * 1e-6 < self._newest - 5.0]
        for k in sorted(done):
            g = self._groups.pop(k)
            self._check_group(k * 1e-6, g.pos, g.yaw)

    def add_status(self, stamp_s: float, cycle: int, backend: str, solve_time_s: float,
                   fallback: str, stale: Sequence[str], message: str = "") -> None:
        self.statuses.append({"t": stamp_s, "cycle": cycle, "backend": backend,
                              "solve_time_s": solve_time_s, "fallback": fallback,
                              "stale": list(stale), "message": message})

    def add_command(self, agv_id: str, stamp_s: float, valid_for_s: float,
                    cells: Sequence[int] = (), plan_id: int = 0) -> None:
        if agv_id in self.commands:
            self._recent_cmds[agv_id].append({"t": stamp_s, "plan_id": plan_id,
                                              "cells": list(cells)})
            self.commands[agv_id] += 1
            self.last_command[agv_id] = (stamp_s, stamp_s + valid_for_s)

    def note_cycle(self, instant_s: float, complete: bool) -> None:
        """A planner cycle for ``instant_s``; ``complete``: it planned every AGV from its
        state and with its task. The first complete one is where one-shot costs count
        from (the in-process simulator's time 0)."""
        if complete and self.plan_origin_s is None:
            self.plan_origin_s = float(instant_s)

    def finish(self) -> None:
        for k in sorted(self._groups):
            g = self._groups.pop(k)
            self._check_group(k * 1e-6, g.pos, g.yaw)

    # -- checks ---------------------------------------------------------------------------

    def _at_goal(self, agv_id: str, x: float, y: float) -> bool:
        gx, gy = self.goal_xy[agv_id]
        return math.hypot(x - gx, y - gy) <= self.goal_tolerance_m

    def _note_goal(self, agv_id: str, t: float, x: float, y: float) -> None:
        """Since when the AGV stands at its goal (its states in stamp order; older ones are
        out of order and ignored)."""
        if agv_id not in self.goal_xy or t < self._goal_stamp.get(agv_id, -math.inf) - 1e-9:
            return
        self._goal_stamp[agv_id] = t
        if not self._at_goal(agv_id, x, y):
            self._goal_since[agv_id] = None
        elif self._goal_since[agv_id] is None:
            self._goal_since[agv_id] = t

    def _locate(self, xy: tuple[float, float]) -> tuple[int, float, float]:
        key = (round(xy[0], 6), round(xy[1], 6))
        loc = self._located.get(key)
        if loc is None:
            if len(self._located) > 200_000:  # bounded (positions mid-move are many)
                self._located.clear()
            loc = self._located[key] = self.geo.locate(*xy)
        return loc

    def _count_step(self, agv_id: str, t: float, x: float, y: float) -> None:
        n = t / self.dt
        if abs(n - round(n)) > 1e-6:
            return  # not a step instant
        prev = self._last_step.get(agv_id)
        self._last_step[agv_id] = (t, x, y)
        if prev is None or abs(t - prev[0] - self.dt) > 1e-6:
            return
        if self.window is None or not (self._in_window(prev[0]) and self._in_window(t)):
            return  # before the first plan, or after the measured window
        self.steps[agv_id] += 1
        if math.hypot(x - prev[1], y - prev[2]) < 1e-3:
            self.waiting[agv_id] += 1
            c, _ = self.cells.nearest_cell(x, y)
            self.waiting_s_per_cell[c] += self.dt

    def _headings(self, pos: dict[str, tuple[float, float]], yaw: Mapping[str, float]
                  ) -> dict[str, float]:
        """Each AGV's heading now: its reported yaw, else along its motion since the last
        checked instant, else as then, else along its lane."""
        prev = self._prev_group[1] if self._prev_group is not None else {}
        out = {}
        for a, (x, y) in pos.items():
            if a in yaw:
                out[a] = float(yaw[a])
                continue
            p = prev.get(a)
            if p is not None and math.hypot(x - p[0], y - p[1]) > 1e-6:
                out[a] = math.atan2(y - p[1], x - p[0])
            elif a in self._heading:
                out[a] = self._heading[a]
            else:
                out[a] = float(self._lane_heading[self.cells.nearest_cell(x, y)[0]])
        return out

    def _measure(self, ids: list[str], xy: np.ndarray, heading: np.ndarray, contact_now: set,
                 unsafe_now: set, detail: dict, extra: dict) -> None:
        """One instant through the plane meter: pairs in contact or too near, with detail."""
        m = self.meter.measure(xy, heading, np.array([self._row[a] for a in ids]))
        self.min_euclid_m = min(self.min_euclid_m, m.min_centre_m)
        self.min_gap_m = min(self.min_gap_m, m.min_gap_m)
        for (i, j), d_c in m.centre_m.items():
            pair = (ids[i], ids[j])
            if self.worst is None or d_c < self.worst["euclid_m"]:
                self.worst = {"t": extra.get("t", extra.get("t_between")), "agvs": list(pair),
                              "euclid_m": d_c, "gap_m": m.gap_m[(i, j)]}
            if (i, j) not in m.contact and (i, j) not in m.near:
                continue
            if (i, j) in m.contact:
                contact_now.add(pair)
            if (i, j) in m.near:
                unsafe_now.add(pair)
            if pair not in detail:
                detail[pair] = {
                    **extra, "euclid_m": round(d_c, 4), "gap_m": round(m.gap_m[(i, j)], 4),
                    "pos": {ids[i]: tuple(xy[i]), ids[j]: tuple(xy[j])},
                    "history": {x: list(self._recent[x]) for x in pair},
                    "commands": {x: list(self._recent_cmds[x]) for x in pair}}

    def _check_between(self, t: float, pos: dict[str, tuple[float, float]],
                       heading: dict[str, float], contact_now: set, unsafe_now: set,
                       detail: dict) -> None:
        """Collisions and near misses at the substeps between the previous checked instant
        and ``t``."""
        prev = self._prev_group
        if self.substeps < 2 or prev is None or not 0 < t - prev[0] <= self.dt + 1e-6:
            return
        ids = sorted(set(pos) & set(prev[1]))
        if len(ids) < 2:
            return
        a = np.array([prev[1][i] for i in ids])
        b = np.array([pos[i] for i in ids])
        h = np.array([heading[i] for i in ids])
        for k in range(1, self.substeps):
            f = k / self.substeps
            self._measure(ids, a + f * (b - a), h, contact_now, unsafe_now, detail,
                          {"interpolated": True,
                           "t_between": round(prev[0] + f * (t - prev[0]), 6)})

    def _check_group(self, t: float, pos: dict[str, tuple[float, float]],
                     yaw: Mapping[str, float] | None = None) -> None:
        self.groups_checked += 1
        ids = sorted(pos)
        contact_now, unsafe_now = set(), set()
        detail = {}
        heading = self._headings(pos, yaw or {})
        self._check_between(t, pos, heading, contact_now, unsafe_now, detail)
        between = set(contact_now)
        self._prev_group = (t, pos)
        self._heading.update(heading)
        key = int(round(t * 1e6))
        if self._last_checked is None or key >= self._last_checked[0]:
            self._last_checked = (key, pos)
        if self.goal_xy and self.all_at_goal_s is None and len(pos) == len(self.agv_ids) \
                and all(self._at_goal(a, *pos[a]) for a in ids):
            self.all_at_goal_s = t
        pts = np.array([pos[a] for a in ids]) if ids else np.zeros((0, 2))
        self._measure(ids, pts, np.array([heading[a] for a in ids]), contact_now,
                      unsafe_now, detail, {"t": t})
        # along the lanes, for information: never shorter than in the plane
        near = sorted(cKDTree(pts).query_pairs(self.meter.reach)) if len(ids) > 1 else []
        for i, j in near:
            a, b = ids[i], ids[j]
            d_l = self.geo.distance(self._locate(pos[a])[:2], self._locate(pos[b])[:2])
            self.min_lane_m = min(self.min_lane_m, d_l)
            if (a, b) in detail and "lane_m" not in detail[(a, b)]:
                detail[(a, b)]["lane_m"] = round(d_l, 4)
        for pair in sorted(contact_now - self._contact):
            self.collisions += 1
            self.interpolated_collisions += pair in between
            self.violations.append({"t": t, "kind": "collision", "agvs": list(pair),
                                    **detail[pair]})
        for pair in sorted(unsafe_now - self._unsafe):
            self.safety_violations += 1
            self.violations.append({"t": t, "kind": "safety", "agvs": list(pair),
                                    **detail[pair]})
        self._contact, self._unsafe = contact_now, unsafe_now

    # -- results --------------------------------------------------------------------------

    def report(self) -> dict:
        steps = sum(self.steps.values())
        waits = sum(self.waiting.values())
        sts = [s for s in self.statuses if self._in_window(s["t"])]
        backends: dict[str, int] = {}
        for s in sts:
            backends[s["backend"]] = backends.get(s["backend"], 0) + 1
        return {
            "window_s": list(self.window) if self.window else None,
            "agv_steps": steps,
            "working_rate": 1.0 - waits / steps if steps else 0.0,
            "waiting_rate": waits / steps if steps else 0.0,
            "per_agv_working_rate": {a: (1.0 - self.waiting[a] / n if n else 0.0)
                                     for a, n in self.steps.items()},
            "collisions": self.collisions,
            "safety_violations": self.safety_violations,
            "violations": self.violations[:20],
            "min_euclid_m": self.min_euclid_m if math.isfinite(self.min_euclid_m) else None,
            "min_gap_m": self.min_gap_m if math.isfinite(self.min_gap_m) else None,
            "min_lane_m": self.min_lane_m if math.isfinite(self.min_lane_m) else None,
            "worst_pair": self.worst,
            "states": self.states,
            "instants_checked": self.groups_checked,
            "cycles": len(sts),
            "fallbacks": sum(1 for s in sts if s["fallback"]),
            "backends": backends,
            "solve_latency_ms": _percentiles([s["solve_time_s"] for s in sts]),
            "commands": dict(self.commands),
            "waiting_s_per_cell": self.waiting_s_per_cell.tolist(),
            "substeps": self.substeps,
            "interpolated_collisions": self.interpolated_collisions,
            **self.goal_report(),
        }

    def n_at_goal(self) -> int:
        """How many AGVs stand at their goal (by their newest state)."""
        return sum(s is not None for s in self._goal_since.values())

    def goal_report(self) -> dict:
        """One-shot measures (empty without goals): per AGV the instant since which it has
        stood at its goal (None: not there now), how many are there, the first instant all
        were, and costs counted from the first planner cycle that planned every AGV (else
        from the first motion command; an AGV that started at its goal costs 0): sum of
        costs and makespan once all are there."""
        if not self.goal_xy:
            return {}
        t0 = self.plan_origin_s
        if t0 is None:
            t0 = self.window[0] if self.window else 0.0
        since = dict(self._goal_since)
        costs = {a: max(0.0, s - t0) for a, s in since.items() if s is not None}
        every = len(costs) == len(self.goal_xy)
        return {"goal_since_s": since, "at_goal": len(costs), "all_at_goal_s":
                self.all_at_goal_s, "cost_origin_s": t0, "costs_s": costs,
                "sum_of_costs_s": float(sum(costs.values())) if every else None,
                "sum_of_costs_at_goal_s": float(sum(costs.values())),
                "makespan_s": float(max(costs.values(), default=0.0)) if every else None}
