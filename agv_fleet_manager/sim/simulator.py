"""Plant simulator: the world around the fleet manager. It executes each cycle's plan step by
step (motion), hands out the goals of task routes as AGVs arrive, and measures what the paper
measures (working/waiting rate) plus what a plant engineer needs (collisions, near misses,
deadlocks, throughput, planning latency). All planning and coordination is the
:class:`~agv_fleet_manager.control.fleet.FleetManager`'s, which the simulator drives exactly
as the ROS ``planner`` node and bag replay do.

Safety is measured independently of the planner and its validator (:mod:`.measure`): at
every sub-step the AGVs are moved linearly between cells, facing their motion, and each
nearby pair is checked in the plane: bodies overlapping is a collision, centres closer than
the safety distance a near miss; the smallest centre distance and body gap are reported.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..control.detours import DetourPolicy
from ..control.fleet import FleetManager
from ..control.tasks import OneShot, RandomGoals, TaskSource
from ..core.cells import CellGraph
from ..core.plant import Footprint, Plant, check_fleet_starts
from ..core.routes import RouteDatabase
from ..core.types import FleetSnapshot, PlanningConfig
from .measure import PlaneMeter, lane_headings, moving_headings

__all__ = ["OneShot", "RandomGoals", "SimResult", "Simulator", "TaskSource"]


@dataclass
class SimResult:
    """Metrics of one run (all rates are fractions in [0, 1])."""

    controller: str
    duration_s: float
    working_rate: float
    waiting_rate: float
    throughput_laps_per_h: float
    tasks_done: int
    throughput_tasks_per_h: float
    distance_m: float
    collisions: int  # episodes of two bodies overlapping
    near_misses: int  # episodes of two centres closer than the safety distance
    deadlocks: int
    min_distance_m: float  # smallest centre distance in the plane (m)
    latency_ms: dict[str, float]
    cycles: int
    fallbacks: int
    validator_rejections: int
    wall_s: float
    waiting_s_per_cell: np.ndarray = field(repr=False, default=None)
    per_agv_waiting_rate: dict[str, float] = field(default_factory=dict)
    min_gap_m: float = math.inf  # smallest clearance between two bodies in the plane (m)
    safety_distance_m: float = 0.0  # the one near misses are measured against (m)

    def as_dict(self) -> dict:
        return {
            "controller": self.controller,
            "duration_s": self.duration_s,
            "working_rate": round(self.working_rate, 4),
            "waiting_rate": round(self.waiting_rate, 4),
            "throughput_laps_per_h": round(self.throughput_laps_per_h, 2),
            "tasks_done": self.tasks_done,
            "throughput_tasks_per_h": round(self.throughput_tasks_per_h, 2),
            "distance_m": round(self.distance_m, 1),
            "collisions": self.collisions,
            "near_misses": self.near_misses,
            "deadlocks": self.deadlocks,
            "min_distance_m": round(self.min_distance_m, 3),
            "min_gap_m": round(self.min_gap_m, 3),
            "safety_distance_m": self.safety_distance_m,
            "latency_ms": {k: round(v, 3) for k, v in self.latency_ms.items()},
            "cycles": self.cycles,
            "fallbacks": self.fallbacks,
            "validator_rejections": self.validator_rejections,
            "wall_s": round(self.wall_s, 2),
            "per_agv_waiting_rate": {k: round(v, 4) for k, v in self.per_agv_waiting_rate.items()},
        }


class SafetyMeter:
    """The simulator's own safety measurement in the plane (:class:`.measure.PlaneMeter`;
    nothing shared with the planner or its validator): collisions (bodies overlap) and near
    misses (centres closer than the safety distance) at ``substeps`` points of every step,
    each counted once per episode of a pair.

    Args:
        footprints: each AGV's body, in the fleet's order.
    """

    def __init__(self, cells: CellGraph, config: PlanningConfig,
                 footprints: list[Footprint], substeps: int):
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.cells, self.config, self.substeps = cells, config, substeps
        self.meter = PlaneMeter(config.safety_distance_m, footprints)
        self._lane_heading = lane_headings(cells)
        self._heading: np.ndarray | None = None  # each AGV's heading after the last step

    def check(self, prev, new, in_contact, in_near) -> tuple[int, int, float, float]:
        """One step from cells ``prev`` to ``new``: ``(new collisions, new near misses,
        smallest centre distance, smallest body gap)`` (m; inf when nobody came near).
        ``in_contact`` and ``in_near`` hold the pairs of the ongoing episodes."""
        xy = self.cells.xy
        a, b = xy[prev], xy[new]
        first = self._heading is None
        if first:
            self._heading = self._lane_heading[prev]
        heading = moving_headings(a, b, self._heading)
        contact_now: set[tuple[int, int]] = set()
        near_now: set[tuple[int, int]] = set()
        min_d = min_gap = math.inf
        for k in range(0 if first else 1, self.substeps + 1):
            f = k / self.substeps
            m = self.meter.measure(a + f * (b - a), heading if k else self._heading)
            contact_now |= m.contact
            near_now |= m.near
            min_d, min_gap = min(min_d, m.min_centre_m), min(min_gap, m.min_gap_m)
        self._heading = heading
        collisions = len(contact_now - in_contact)
        near = len(near_now - in_near)
        in_contact.clear()
        in_contact.update(contact_now)
        in_near.clear()
        in_near.update(near_now)
        return collisions, near, min_d, min_gap


@dataclass
class _Tally:
    """What one run counts, step by step."""

    n: int
    num_cells: int
    waiting_steps: np.ndarray = None
    busy_agv: np.ndarray = None
    wait_cell: np.ndarray = None
    world_still: np.ndarray = None
    stalled: np.ndarray = None
    laps: int = 0
    dist_cells: int = 0
    busy_steps: int = 0
    collisions: int = 0
    near: int = 0
    deadlocks: int = 0
    min_d: float = math.inf
    min_gap: float = math.inf
    fallbacks: int = 0
    rejections: int = 0
    latencies: list = field(default_factory=list)
    in_contact: set = field(default_factory=set)
    in_near: set = field(default_factory=set)

    def __post_init__(self):
        self.waiting_steps = np.zeros(self.n)
        self.busy_agv = np.zeros(self.n)
        self.wait_cell = np.zeros(self.num_cells)
        self.world_still = np.zeros(self.n, dtype=np.int64)
        self.stalled = np.zeros(self.n, dtype=bool)



class Simulator:
    """Runs a controller, through a :class:`FleetManager`, on a plant's default fleet (each
    AGV on its loop route) or on task routes.

    Args:
        plant, cells: the site and its cells (``cells.cell_length_m == config.cell_length_m``).
        config: planning parameters (period, horizon, dt, safety distance).
        controller: anything with ``plan(FleetSnapshot) -> Plan`` and a ``name``.
        deadlock_timeout_s: an AGV with a task that has not moved this long is a deadlock.
        substeps: positions checked per time step for the continuous distance.
        starts, tasks: AGV id -> start node, and where goals come from: task routes
            instead of the plant's loop fleet.
        routes: route database (shared between runs on one plant).
        detours: the fleet manager's coordination policy (off by default).
    """

    def __init__(self, plant: Plant, cells: CellGraph, config: PlanningConfig, controller,
                 deadlock_timeout_s: float = 60.0, substeps: int = 4,
                 starts: dict[str, str] | None = None, tasks: TaskSource | None = None,
                 routes: RouteDatabase | None = None, detours: DetourPolicy | None = None):
        if abs(cells.cell_length_m - config.cell_length_m) > 1e-9:
            raise ValueError(
                f"cells are {cells.cell_length_m} m but speed x dt is {config.cell_length_m} m"
            )
        if (starts is None) != (tasks is None):
            raise ValueError("give both 'starts' and 'tasks', or neither (loop fleet)")
        if starts is None and not plant.fleet:
            raise ValueError(f"plant {plant.name!r} has no 'fleet' section to simulate")
        unsafe = check_fleet_starts(plant) if starts is None else []
        if unsafe:
            raise ValueError(f"{unsafe[0]} (the fleet cannot start safely)")
        self.plant, self.cells, self.config, self.controller = plant, cells, config, controller
        self.deadlock_timeout_s = deadlock_timeout_s
        ids = list(starts) if starts is not None else [f.agv_id for f in plant.fleet]
        self.manager = FleetManager(cells, config, controller, ids, routes=routes,
                                    detours=detours, tasks=tasks)
        self.routes = self.manager.routes
        self._loop_len = np.zeros(len(ids), dtype=np.int64)  # route length of loop AGVs
        if starts is not None:
            self.manager.start_tasks(starts)
        for i, fe in enumerate(plant.fleet if starts is None else ()):
            self.manager.place_on_route(fe.agv_id, fe.route, fe.start)
            v = self.manager.vehicles[i]
            if fe.start_offset_m:  # mid-lane: that many cells further along its route
                v.advance(cells.cells_along(plant.route_hops(fe.route, fe.start),
                                            fe.start_offset_m))
            if v.loop:
                self._loop_len[i] = len(v.path)
        self.safety = SafetyMeter(cells, config, [plant.footprint(i) for i in ids], substeps)

    # What the fleet manager knows, for reports and tests.
    @property
    def agvs(self):
        return self.manager.vehicles

    @property
    def tasks_done(self) -> int:
        return self.manager.tasks_done

    @property
    def arrivals(self) -> dict[str, float]:
        return self.manager.arrivals

    @property
    def last_arrival(self) -> dict[str, float]:
        return self.manager.last_arrival

    @property
    def maneuver_stats(self) -> dict:
        return self.manager.maneuver_stats

    def snapshot(self, cycle: int, time_s: float) -> FleetSnapshot:
        return self.manager.snapshot(cycle, time_s)

    def run(self, duration_s: float, progress: Callable[[float], None] | None = None,
            until: Callable[[], bool] | None = None) -> SimResult:
        """Simulate ``duration_s`` (or until ``until()`` is true after a cycle)."""
        dt = self.config.dt_s
        steps_total = int(round(duration_s / dt))
        tally = _Tally(len(self.agvs), self.cells.num_cells)
        wall0 = time.perf_counter()
        step = cycle = 0
        while step < steps_total:
            snap = self.manager.snapshot(cycle, step * dt)
            out = self.manager.decide(snap)
            tally.latencies.append(out.plan.timing_s.get("total", 0.0))
            tally.fallbacks += bool(out.fallback)
            tally.rejections += out.rejected
            step = self._execute(out.plan.trajectories, step, steps_total, tally)
            cycle += 1
            if progress is not None:
                progress(min(step * dt, duration_s))
            if until is not None and until():
                break
        return self._result(tally, step, cycle, time.perf_counter() - wall0)

    def _execute(self, traj: np.ndarray, step: int, steps_total: int, t: _Tally) -> int:
        """Move every AGV along the first ``execute_steps`` of its planned cells; returns
        the step reached."""
        dt = self.config.dt_s
        deadlock_steps = max(1, int(round(self.deadlock_timeout_s / dt)))
        for s in range(1, self.config.execute_steps + 1):
            if step >= steps_total:
                break
            prev = np.array([a.cell for a in self.agvs])
            new = traj[:, s]
            busy = self.manager.observe_step(new, (step + 1) * dt)
            moved = new != prev
            t.dist_cells += int(moved.sum())
            loops = moved & (self._loop_len > 0)
            if loops.any():  # a lap is done each time the route index passes its length
                idx = np.array([a.index for a in self.agvs])
                t.laps += int((idx[loops] % self._loop_len[loops] == 0).sum())
            wait = ~moved & busy
            t.waiting_steps += wait
            np.add.at(t.wait_cell, prev[wait], dt)
            t.world_still = np.where(moved, 0, t.world_still + wait)
            t.stalled &= ~moved
            new_stall = (t.world_still >= deadlock_steps) & ~t.stalled
            t.deadlocks += int(new_stall.sum())
            t.stalled |= new_stall
            t.busy_steps += int(busy.sum())
            t.busy_agv += busy
            c, nr, md, mg = self.safety.check(prev, new, t.in_contact, t.in_near)
            t.collisions += c
            t.near += nr
            t.min_d = min(t.min_d, md)
            t.min_gap = min(t.min_gap, mg)
            step += 1
        return step

    def _result(self, t: _Tally, step: int, cycle: int, wall: float) -> SimResult:
        dt = self.config.dt_s
        lat = np.asarray(t.latencies) * 1000.0
        waiting_rate = float(t.waiting_steps.sum() / max(t.busy_steps, 1))

        def pct(q):
            return float(np.percentile(lat, q)) if len(lat) else 0.0

        return SimResult(
            controller=self.controller.name,
            duration_s=step * dt,
            working_rate=1.0 - waiting_rate,
            waiting_rate=waiting_rate,
            throughput_laps_per_h=t.laps / (step * dt) * 3600.0 if step else 0.0,
            tasks_done=self.tasks_done,
            throughput_tasks_per_h=self.tasks_done / (step * dt) * 3600.0 if step else 0.0,
            distance_m=t.dist_cells * self.cells.cell_length_m,
            collisions=t.collisions,
            near_misses=t.near,
            deadlocks=t.deadlocks,
            min_distance_m=t.min_d,
            latency_ms={"p50": pct(50), "p99": pct(99),
                        "max": float(lat.max()) if len(lat) else 0.0},
            cycles=cycle,
            fallbacks=t.fallbacks,
            validator_rejections=t.rejections,
            wall_s=wall,
            waiting_s_per_cell=t.wait_cell,
            per_agv_waiting_rate={a.agv_id: float(w / max(b, 1))
                                  for a, w, b in zip(self.agvs, t.waiting_steps, t.busy_agv)},
            min_gap_m=t.min_gap,
            safety_distance_m=self.config.safety_distance_m,
        )
