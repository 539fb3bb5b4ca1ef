"""Plant simulator: executes each cycle's plan step by step and measures what the paper
measures (working/waiting rate) plus what a plant engineer needs (collisions, near misses,
deadlocks, throughput, planning latency).

Safety is measured independently of the planner: at every sub-step the AGVs are moved
linearly between cells, nearby pairs are found with a k-d tree, and their Euclidean distance
(physical contact) and distance along the lanes (safety distance) are checked.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..core.cells import CellGraph
from ..core.plant import Plant
from ..core.routes import RouteDatabase
from ..core.types import AgvSnapshot, FleetSnapshot, PlanningConfig
from ..core.validator import PlanValidator


@dataclass
class AgvRun:
    """An AGV in the simulator: its route (cells) and how far along it it is.

    A loop route wraps around; a task route ends at the task's goal.
    """

    agv_id: str
    route: tuple[int, ...]
    index: int  # position in route (monotone; cell = route[index % len] for loops)
    priority_route: bool = False
    loop: bool = True
    done: bool = False
    still_steps: int = 0
    stalled: bool = False

    @property
    def cell(self) -> int:
        if self.loop:
            return self.route[self.index % len(self.route)]
        return self.route[self.index]

    @property
    def has_task(self) -> bool:
        return not self.done

    def path_ahead(self, n: int) -> tuple[int, ...]:
        if self.loop:
            L = len(self.route)
            return tuple(self.route[(self.index + k) % L] for k in range(n))
        return tuple(self.route[self.index : self.index + n])


class TaskSource:
    """Goals for AGVs on task routes. ``next_goal`` returns a plant node, or None when the
    AGV has no more tasks (one-shot runs)."""

    def next_goal(self, agv_id: str, at_node: str) -> str | None:  # pragma: no cover
        raise NotImplementedError


class RandomGoals(TaskSource):
    """Lifelong: a new goal, drawn from ``goals``, every time an AGV arrives."""

    def __init__(self, goals: list[str], seed: int = 0):
        if not goals:
            raise ValueError("RandomGoals needs at least one goal node")
        self.goals = list(goals)
        self.rng = np.random.default_rng(seed)

    def next_goal(self, agv_id, at_node):
        while True:
            g = self.goals[int(self.rng.integers(len(self.goals)))]
            if g != at_node or len(self.goals) == 1:
                return g


class OneShot(TaskSource):
    """Each AGV gets one goal; after reaching it, it is done (and parks there)."""

    def __init__(self, goals: dict[str, str]):
        self.goals = dict(goals)
        self.given: set[str] = set()

    def next_goal(self, agv_id, at_node):
        if agv_id in self.given:
            return None
        self.given.add(agv_id)
        return self.goals[agv_id]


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
    collisions: int
    near_misses: int
    deadlocks: int
    min_distance_m: float
    latency_ms: dict[str, float]
    cycles: int
    fallbacks: int
    validator_rejections: int
    wall_s: float
    waiting_s_per_cell: np.ndarray = field(repr=False, default=None)
    per_agv_waiting_rate: dict[str, float] = field(default_factory=dict)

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
            "latency_ms": {k: round(v, 3) for k, v in self.latency_ms.items()},
            "cycles": self.cycles,
            "fallbacks": self.fallbacks,
            "validator_rejections": self.validator_rejections,
            "wall_s": round(self.wall_s, 2),
            "per_agv_waiting_rate": {k: round(v, 4) for k, v in self.per_agv_waiting_rate.items()},
        }


class Simulator:
    """Runs a controller on a plant's default fleet (each AGV on its loop route).

    Args:
        plant, cells: the site and its cells (``cells.cell_length_m == config.cell_length_m``).
        config: planning parameters (period, horizon, dt, safety distance).
        controller: anything with ``plan(FleetSnapshot) -> Plan`` and a ``name``.
        deadlock_timeout_s: an AGV with a task that has not moved this long is a deadlock.
        substeps: positions checked per time step for the continuous distance.
    """

    def __init__(self, plant: Plant, cells: CellGraph, config: PlanningConfig, controller,
                 deadlock_timeout_s: float = 60.0, substeps: int = 4,
                 starts: dict[str, str] | None = None, tasks: TaskSource | None = None,
                 routes: RouteDatabase | None = None):
        """``starts`` (AGV id → start node) with ``tasks`` runs task routes instead of the
        plant's loop fleet."""
        if abs(cells.cell_length_m - config.cell_length_m) > 1e-9:
            raise ValueError(
                f"cells are {cells.cell_length_m} m but speed x dt is {config.cell_length_m} m"
            )
        if (starts is None) != (tasks is None):
            raise ValueError("give both 'starts' and 'tasks', or neither (loop fleet)")
        if starts is None and not plant.fleet:
            raise ValueError(f"plant {plant.name!r} has no 'fleet' section to simulate")
        self.plant, self.cells, self.config, self.controller = plant, cells, config, controller
        self.deadlock_timeout_s = deadlock_timeout_s
        self.substeps = substeps
        self.routes = routes or RouteDatabase(cells)
        self.tasks = tasks
        self.tasks_done = 0
        self.arrivals: dict[str, float] = {}
        self.agvs: list[AgvRun] = []
        self._cell_node = {c: n for n, c in cells.node_cell.items()}
        if starts is not None:
            for aid, node in starts.items():
                run = AgvRun(aid, (cells.node_cell[node],), 0, loop=False)
                self.agvs.append(run)
                self._next_task(run, 0.0)
        for fe in plant.fleet if starts is None else ():
            route = self.routes.loop(fe.route)
            start = cells.node_cell[fe.start]
            self.agvs.append(AgvRun(fe.agv_id, route, route.index(start),
                                    plant.routes[fe.route].priority))
        self.lookahead = max(config.horizon_steps,
                             int(round(config.follower_lookahead_m / config.cell_length_m))) + 1
        self.validator = PlanValidator(cells, config.safety_distance_m, config.speed_mps,
                                       config.dt_s)
        self.agv_length = plant.params.agv_length_m

    def _next_task(self, a: AgvRun, time_s: float) -> None:
        """Give a task-route AGV standing at the end of its route its next route."""
        node = self._cell_node[a.cell]
        goal = self.tasks.next_goal(a.agv_id, node)
        if goal is None:
            a.done = True
            a.route, a.index = (a.cell,), 0
            self.arrivals.setdefault(a.agv_id, time_s)
            return
        path = self.routes.shortest(node, goal)
        a.route, a.index = path, 0
        if len(path) == 1:  # already there
            self.tasks_done += 1
            self._next_task(a, time_s)

    def snapshot(self, cycle: int, time_s: float) -> FleetSnapshot:
        return FleetSnapshot(
            tuple(AgvSnapshot(a.agv_id, a.path_ahead(self.lookahead), active=not a.done)
                  for a in self.agvs),
            time_s=time_s,
            cycle=cycle,
        )

    def run(self, duration_s: float, progress: Callable[[float], None] | None = None
            ) -> SimResult:
        cfg = self.config
        dt, E = cfg.dt_s, cfg.execute_steps
        n = len(self.agvs)
        steps_total = int(round(duration_s / dt))
        wait_cell = np.zeros(self.cells.num_cells)
        waiting_steps = np.zeros(n)
        laps = 0
        dist_cells = 0
        collisions = near = deadlocks = 0
        in_contact: set[tuple[int, int]] = set()
        in_near: set[tuple[int, int]] = set()
        min_d = math.inf
        latencies = []
        fallbacks = rejections = 0
        wall0 = time.perf_counter()
        step = 0
        cycle = 0
        deadlock_steps = max(1, int(round(self.deadlock_timeout_s / dt)))
        busy_steps = 0
        busy_agv = np.zeros(n)  # steps each AGV had a task
        while step < steps_total:
            snap = self.snapshot(cycle, step * dt)
            plan = self.controller.plan(snap)
            latencies.append(plan.timing_s.get("total", 0.0))
            if plan.fallback:
                fallbacks += 1
            if plan.validation is not None and not plan.validation.ok:
                rejections += 1
            traj = plan.trajectories
            for s in range(1, E + 1):
                if step >= steps_total:
                    break
                prev = np.array([a.cell for a in self.agvs])
                new = traj[:, s]
                for i, a in enumerate(self.agvs):
                    if new[i] != prev[i]:
                        ahead = a.path_ahead(2)
                        if len(ahead) < 2 or new[i] != ahead[1]:
                            raise RuntimeError(
                                f"controller {self.controller.name} moved {a.agv_id} off its "
                                f"route: {prev[i]} -> {new[i]}"
                            )
                        a.index += 1
                        dist_cells += 1
                        if a.loop and a.index % len(a.route) == 0:
                            laps += 1
                        a.still_steps = 0
                        a.stalled = False
                    elif a.has_task:
                        waiting_steps[i] += 1
                        wait_cell[prev[i]] += dt
                        a.still_steps += 1
                        if a.still_steps >= deadlock_steps and not a.stalled:
                            a.stalled = True
                            deadlocks += 1
                busy = np.array([a.has_task for a in self.agvs])
                busy_steps += int(busy.sum())
                busy_agv += busy
                for a in self.agvs:
                    if not a.loop and not a.done and a.index == len(a.route) - 1:
                        self.tasks_done += 1
                        self._next_task(a, (step + 1) * dt)
                # Continuous distance between prev and new positions.
                c, nr, md = self._check_motion(prev, new, in_contact, in_near)
                collisions += c
                near += nr
                min_d = min(min_d, md)
                step += 1
            cycle += 1
            if progress is not None:
                progress(min(step * dt, duration_s))
        wall = time.perf_counter() - wall0
        lat = np.asarray(latencies) * 1000.0
        waiting_rate = float(waiting_steps.sum() / max(busy_steps, 1))
        return SimResult(
            controller=self.controller.name,
            duration_s=step * dt,
            working_rate=1.0 - waiting_rate,
            waiting_rate=waiting_rate,
            throughput_laps_per_h=laps / (step * dt) * 3600.0 if step else 0.0,
            tasks_done=self.tasks_done,
            throughput_tasks_per_h=self.tasks_done / (step * dt) * 3600.0 if step else 0.0,
            distance_m=dist_cells * self.cells.cell_length_m,
            collisions=collisions,
            near_misses=near,
            deadlocks=deadlocks,
            min_distance_m=min_d,
            latency_ms={
                "p50": float(np.percentile(lat, 50)) if len(lat) else 0.0,
                "p99": float(np.percentile(lat, 99)) if len(lat) else 0.0,
                "max": float(lat.max()) if len(lat) else 0.0,
            },
            cycles=cycle,
            fallbacks=fallbacks,
            validator_rejections=rejections,
            wall_s=wall,
            waiting_s_per_cell=wait_cell,
            per_agv_waiting_rate={a.agv_id: float(w / max(b, 1))
                                  for a, w, b in zip(self.agvs, waiting_steps, busy_agv)},
        )

    def _check_motion(self, prev, new, in_contact, in_near):
        """Collisions (bodies touch: Euclidean < AGV length) and near misses (closer than the
        safety distance along the lanes), counted once per episode of a pair."""
        xy = self.cells.xy
        a, b = xy[prev], xy[new]
        collisions = near = 0
        min_d = math.inf
        contact_now: set[tuple[int, int]] = set()
        near_now: set[tuple[int, int]] = set()
        reach = max(self.config.safety_distance_m, self.agv_length) + 2 * self.cells.cell_length_m
        for k in range(1, self.substeps + 1):
            f = k / self.substeps
            p = a + f * (b - a)
            for i, j in cKDTree(p).query_pairs(reach):
                d_e = float(np.hypot(*(p[i] - p[j])))
                min_d = min(min_d, d_e)
                key = (i, j)
                if d_e < self.agv_length - 1e-9:
                    contact_now.add(key)
                if k == self.substeps:
                    d_l = self.validator.lane_distance(int(new[i]), int(new[j]))
                    if d_l < self.config.safety_distance_m - 1e-6:
                        near_now.add(key)
        collisions += len(contact_now - in_contact)
        near += len(near_now - in_near)
        in_contact.clear()
        in_contact.update(contact_now)
        in_near.clear()
        in_near.update(near_now)
        return collisions, near, min_d
