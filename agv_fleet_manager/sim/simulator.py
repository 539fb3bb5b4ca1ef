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
from ..core.detours import DetourPlanner, DetourPolicy, refuge_path, standoffs, waits_for
from ..core.maneuver import Maneuver, RegionDistances, joint_plan, region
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
    aside: bool = False  # moved off its goal to let another pass; on its way back (detours)
    yield_to: int | None = None  # giving way (standoff rule): index of the AGV it yields to
    yield_goal: int = -1  # the goal cell it resumes afterwards
    yield_steps: int = 0
    pen: tuple | None = None  # remembered penalised tree (goal, dist, next) and steps left
    pen_left: int = 0
    age_steps: int = 0  # steps since it last came to rest at a goal (standoff rule "age")
    best_togo: float = math.inf  # least distance to its goal so far, and steps since then
    no_progress_steps: int = 0
    progress_goal: int = -1
    pushed_by: set = field(default_factory=set)  # AGVs it left its goal for (standoff rule)
    home_best: float = math.inf  # least distance to its own goal since it last had a new one
    home_goal: int = -1
    stale_steps: int = 0  # steps since then that it came no nearer (maneuver trigger)
    parked_steps: int = 0  # steps at its goal since it last came back there
    maneuver: Maneuver | None = None  # taking part in a coordinated maneuver
    maneuver_slot: int = -1  # its index among the maneuver's members
    maneuver_home: int = -1  # the cell it heads for once the maneuver is over
    maneuver_parked: bool = False  # was parked at its goal when the maneuver began
    maneuver_arrived: float | None = None  # when it came to rest at its goal in the maneuver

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
                 routes: RouteDatabase | None = None, detours: DetourPolicy | None = None):
        """``starts`` (AGV id → start node) with ``tasks`` runs task routes instead of the
        plant's loop fleet. ``detours`` (task routes only; off by default) offers the planner
        alternative paths, move-aside candidates for parked AGVs and waiting priorities
        (:mod:`..core.detours`); an AGV whose plan follows a detour takes it as its route."""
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
        self.last_arrival: dict[str, float] = {}  # latest time each AGV came to rest at its goal
        self.detours = detours
        self.detour_planner = DetourPlanner(cells) if detours is not None else None
        self._offered: list = []
        self._step = 0
        self.maneuvers: list[Maneuver] = []  # under way
        self.maneuver_stats = {"started": 0, "finished": 0, "aborted": 0, "no_plan": 0,
                               "agents": 0, "search_s_total": 0.0, "search_s_max": 0.0}
        self._maneuver_seed = 0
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
            self.last_arrival[a.agv_id] = time_s
            return
        path = self.routes.shortest(node, goal)
        a.route, a.index = path, 0
        if len(path) == 1:  # already there
            self.tasks_done += 1
            self._next_task(a, time_s)

    def _arrive(self, a: AgvRun, time_s: float) -> None:
        """A task-route AGV reached the end of its route: its goal."""
        a.age_steps = 0
        if a.aside:  # back at its goal after letting another pass
            a.done, a.aside = True, False
            a.pushed_by.clear()
            a.route, a.index = (a.cell,), 0
            self.last_arrival[a.agv_id] = time_s
            return
        a.stale_steps = a.parked_steps = 0  # a fresh start for the next task (or parking)
        self.tasks_done += 1
        self._next_task(a, time_s)

    def snapshot(self, cycle: int, time_s: float) -> FleetSnapshot:
        if self.detours is not None:
            return self._detour_snapshot(cycle, time_s)
        return FleetSnapshot(
            tuple(AgvSnapshot(a.agv_id, a.path_ahead(self.lookahead), active=not a.done)
                  for a in self.agvs),
            time_s=time_s,
            cycle=cycle,
        )

    def _detour_snapshot(self, cycle: int, time_s: float) -> FleetSnapshot:
        """Snapshot with detours, move-aside paths and waiting priorities (issue 7)."""
        pol, dp = self.detours, self.detour_planner
        K = self.config.horizon_steps
        occ = np.zeros(self.cells.num_cells, dtype=bool)
        occ[[a.cell for a in self.agvs]] = True
        # Cells of AGVs that stand still (parked, waiting): what a re-route goes around.
        still = np.zeros(self.cells.num_cells, dtype=bool)
        still[[a.cell for a in self.agvs if a.done or a.still_steps > 0]] = True
        self._track_progress()
        if pol.maneuver_after_steps:
            self._update_maneuvers(time_s)
        self._resolve_standoffs(occ)
        out, self._offered = [], []
        for i, a in enumerate(self.agvs):
            c = a.cell
            if a.maneuver is not None:  # follows its part of a coordinated maneuver
                m = a.maneuver
                k = m.allowed(a.maneuver_slot, [self.agvs[j].index for j in m.agents])
                path = a.route[a.index : min(k, a.index + self.lookahead - 1) + 1]
                out.append(AgvSnapshot(a.agv_id, path, active=len(path) > 1,
                                       priority=self._maneuver_priority()))
                self._offered.append(())
                continue
            if a.yield_to is not None and a.index == len(a.route) - 1:
                out.append(AgvSnapshot(a.agv_id, (c,)))  # waits in its refuge
                self._offered.append(())
                continue
            if a.loop:
                out.append(AgvSnapshot(a.agv_id, a.path_ahead(self.lookahead)))
                self._offered.append(())
                continue
            if a.done:
                paths = dp.aside(c) if pol.move_aside else []
                out.append(AgvSnapshot(a.agv_id, (c,), active=bool(paths),
                                       priority=pol.parked_priority, detours=tuple(paths),
                                       path_gains=((0.0,), *([(0.0, -1.0, 0.0)] * len(paths)))))
                self._offered.append(paths)
                continue
            goal = a.route[-1]
            ahead = a.path_ahead(self.lookahead)
            togo = dp.distance(c, goal)
            if togo < a.best_togo or goal != a.progress_goal:
                a.best_togo, a.no_progress_steps, a.progress_goal = togo, 0, goal
            else:
                a.no_progress_steps += self.config.execute_steps
            pen = None
            if self._waiting(a):
                blocked = still.copy()
                blocked[c] = False
                pen = dp.penalised_tree(goal, blocked, pol.penalty_cells)
                a.pen, a.pen_left = (goal, pen), pol.memory_steps
            elif a.pen is not None and a.pen[0] == goal and a.pen_left > 0:
                pen = a.pen[1]  # keep going round what blocked it (no flip-flop)
                a.pen_left -= self.config.execute_steps
            else:
                a.pen = None
            # Giving way: committed to the way to its refuge (no detours).
            full = [] if a.yield_to is not None else dp.alternatives(
                c, goal, ahead[1] if len(ahead) > 1 else None, pol, pen, depth=K)
            dets = tuple(p[: K + 1] for p in full)
            rank = self._rank(i)
            a.age_steps += self.config.execute_steps
            waited = a.age_steps if pol.priority_by == "age" else a.still_steps
            prio = (pol.parked_priority if a.aside and pol.returning_parked_priority
                    else pol.priority(waited, rank))
            # A waiting AGV measures progress in the penalised distance: going round what
            # stands in its way is progress.
            dist = pen[0] if pen is not None else None
            out.append(AgvSnapshot(a.agv_id, ahead, priority=prio, detours=dets,
                                   path_gains=(dp.gains(ahead, goal, dist),
                                               *(dp.gains(p, goal, dist) for p in dets))))
            self._offered.append(full)
        return FleetSnapshot(tuple(out), time_s=time_s, cycle=cycle)

    def _home(self, a: AgvRun) -> int:
        """The cell an AGV is ultimately heading for: its goal (also while giving way, or
        on its way back after moving aside), or its cell when parked."""
        if a.maneuver is not None:
            return a.maneuver_home
        if a.done:
            return a.cell
        return a.yield_goal if a.yield_to is not None else a.route[-1]

    def _maneuver_priority(self) -> float:
        """Above every AGV outside a maneuver: the others make way for it."""
        pol = self.detours
        return pol.priority(pol.wait_cap, 1.0) + 1.0

    def _track_progress(self) -> None:
        """Steps each AGV with a task has come no nearer its own goal (the maneuver trigger);
        for one that had reached it and was pushed out: steps away from it, summed over the
        times it was pushed out until it stays home for as long."""
        dp, E = self.detour_planner, self.config.execute_steps
        for a in self.agvs:
            if a.loop or a.maneuver is not None:
                continue
            home = self._home(a)
            if a.done:
                # Back home: the count starts again only once it has stayed (an AGV pushed out
                # of its goal again and again, by turns, is in a livelock).
                a.home_goal, a.home_best = home, 0.0
                a.parked_steps += E
                if a.parked_steps >= self.detours.maneuver_after_steps:
                    a.stale_steps = 0
                continue
            a.parked_steps = 0
            if home != a.home_goal:
                a.home_goal, a.home_best, a.stale_steps = home, math.inf, 0
            d = dp.distance(a.cell, home)
            if d < a.home_best:
                a.home_best, a.stale_steps = d, 0
            else:
                a.stale_steps += E

    def _ball(self):
        """cell -> cells within the separation (a maneuver's conflict test); one per run."""
        if getattr(self, "_ball_fn", None) is None:
            bptr, bidx = self.cells.balls(self.config.min_separation_cells - 1)
            cache: dict[int, list[int]] = {}

            def ball(c):
                hit = cache.get(c)
                if hit is None:
                    hit = cache[c] = [int(x) for x in bidx[bptr[c] : bptr[c + 1]]]
                return hit

            self._ball_fn = ball
        return self._ball_fn

    def _update_maneuvers(self, time_s: float) -> None:
        """End maneuvers that are done (or overdue), then start one for each knot of AGVs
        that have come no nearer their goals for ``maneuver_after_steps``."""
        pol, agvs = self.detours, self.agvs
        for m in list(self.maneuvers):
            m.steps += self.config.execute_steps
            done = m.finished([agvs[k].index for k in m.agents])
            if done or m.steps > m.info["limit"]:
                self._end_maneuver(m, time_s, done)
        stuck = sorted((i for i, a in enumerate(agvs)
                        if not a.loop and not a.done and a.maneuver is None
                        and a.stale_steps >= pol.maneuver_after_steps),
                       key=lambda i: (-agvs[i].stale_steps, i))
        for i in stuck[:4]:  # a few searches per cycle at most
            if agvs[i].maneuver is None and agvs[i].stale_steps >= pol.maneuver_after_steps:
                self._start_maneuver(i, stuck)

    def _start_maneuver(self, i: int, stuck: list[int]) -> None:
        """Plan a coordinated maneuver for stuck AGV ``i`` and everyone near its way home: in
        the region of ``maneuver_radius`` first, then of twice that (going round a shelf
        block takes room)."""
        pol, agvs = self.detours, self.agvs
        st = self.maneuver_stats
        knot: set[int] = {i}
        reason = "no_plan"
        for radius in (pol.maneuver_radius, 2 * pol.maneuver_radius):
            knot, mask, members = self._maneuver_region(i, stuck, radius)
            if len(members) > pol.maneuver_max_agents:
                reason = "crowded"
                break
            if any(agvs[k].loop or agvs[k].maneuver is not None for k in members):
                reason = "busy"
                break
            dist = RegionDistances(self.detour_planner.successors, mask)
            targets = self._maneuver_targets(members, knot, mask, dist)
            if targets is None:
                break
            t0 = time.perf_counter()
            paths = joint_plan(self.detour_planner.successors, self._ball(), mask,
                               [agvs[k].cell for k in members], targets,
                               t_max=min(400, 2 * int(mask.sum()) + 20),
                               tries=pol.maneuver_tries, seed=self._maneuver_seed,
                               first=[s for s, k in enumerate(members) if k in knot], dist=dist)
            dt = time.perf_counter() - t0
            self._maneuver_seed += 1
            st["search_s_total"] += dt
            st["search_s_max"] = max(st["search_s_max"], dt)
            if paths is not None:
                m = Maneuver.from_plan(members, paths, self._ball())
                if m.deadlock_free():  # else its members would wait for each other
                    self._begin_maneuver(m, dt)
                    return
        st[reason] = st.get(reason, 0) + 1
        for k in knot:  # try again after as long again
            agvs[k].stale_steps = 0

    def _maneuver_region(self, i: int, stuck: list[int], radius: int):
        """(the stuck AGVs in it, the region's cell mask, every AGV in it) around AGV ``i``'s
        way home, grown by the ways home of the other stuck AGVs it takes in."""
        dp, agvs = self.detour_planner, self.agvs
        knot = {i}
        seeds = set(dp.shortest(agvs[i].cell, self._home(agvs[i])))
        mask = region(dp.successors, seeds, radius, self.cells.num_cells)
        for k in stuck:
            if k not in knot and mask[agvs[k].cell] and agvs[k].maneuver is None:
                knot.add(k)
                seeds.update(dp.shortest(agvs[k].cell, self._home(agvs[k])))
        if len(knot) > 1:
            mask = region(dp.successors, seeds, radius, self.cells.num_cells)
        members = [k for k, b in enumerate(agvs) if mask[b.cell]]
        if self.config.min_separation_cells > 1:
            # Separation of more than one cell: cells near an AGV outside the region are not
            # free for the maneuver (the planner would hold a member there).
            ball = self._ball()
            inner = set(members)
            for k, b in enumerate(agvs):
                if k not in inner:
                    for c in ball(int(b.cell)):
                        mask[c] = False
        return knot, mask, members

    def _maneuver_targets(self, members, knot, mask, dist: RegionDistances
                          ) -> list[int] | None:
        """Where each member ends the maneuver: at its goal if it can get there inside the
        region (``dist``: distances in it), else (and if parked) where it is; the stuck ones
        choose first."""
        agvs = self.agvs
        targets = {}
        for k in members:
            b = agvs[k]
            home = self._home(b)
            reach = bool(mask[home]) and b.cell in dist(home)  # within the region
            targets[k] = home if reach and not b.done else b.cell
        taken: dict[int, int] = {}
        for k in sorted(members, key=lambda k: (k not in knot, not agvs[k].done, k)):
            t = targets[k]
            if t in taken:  # a goal shared with another AGV: this one stays where it is
                t = targets[k] = agvs[k].cell
            if t in taken:
                return None
            taken[t] = k
        return [targets[k] for k in members]

    def _begin_maneuver(self, m: Maneuver, search_s: float) -> None:
        agvs, members = self.agvs, m.agents
        m.search_s = search_s
        m.info["limit"] = 2 * m.plan_steps + 4 * self.lookahead
        st = self.maneuver_stats
        st["started"] += 1
        st["agents"] += len(members)
        self.maneuvers.append(m)
        for slot, k in enumerate(members):
            b = agvs[k]
            b.maneuver_home = self._home(b)
            b.yield_to, b.yield_steps, b.pen = None, 0, None
            b.route, b.index = m.routes[slot], 0
            b.maneuver, b.maneuver_slot = m, slot
            b.maneuver_parked, b.maneuver_arrived = b.done, None
            if b.done and len(m.routes[slot]) > 1:
                b.done, b.aside = False, True  # moves off its goal and comes back

    def _end_maneuver(self, m: Maneuver, time_s: float, finished: bool) -> None:
        """Every member heads home again on its own (or is there)."""
        dp = self.detour_planner
        self.maneuvers.remove(m)
        self.maneuver_stats["finished" if finished else "aborted"] += 1
        for k in m.agents:
            a = self.agvs[k]
            home = a.maneuver_home
            a.maneuver, a.maneuver_slot = None, -1
            a.home_goal, a.home_best, a.stale_steps = home, dp.distance(a.cell, home), 0
            if a.done or (a.maneuver_parked and a.index == 0):  # parked and never moved
                a.done, a.aside = True, False
                a.route, a.index = (a.cell,), 0
                continue
            a.route, a.index = dp.shortest(a.cell, home), 0
            if a.cell == home:
                self._arrive(a, a.maneuver_arrived if a.maneuver_arrived is not None
                             else time_s)

    def _waiting(self, a: AgvRun) -> bool:
        """Stands still for ``stuck_steps``, or (``livelock_steps``) gets no nearer its goal."""
        pol = self.detours
        return a.still_steps >= pol.stuck_steps or (
            pol.livelock_steps > 0 and a.no_progress_steps >= pol.livelock_steps)

    def _rank(self, i: int) -> float:
        """Tie-break of AGV i in [0, 1): fixed, or changing every ``rerank_steps`` steps."""
        k = self._step // self.detours.rerank_steps if self.detours.rerank_steps else 0
        return (i * 0.6180339887498949 + k * 0.7548776662466927) % 1.0

    def _resolve_standoffs(self, occ: np.ndarray) -> None:
        """The standoff rule: find cycles of waiting AGVs (a head-on pair is one) and parked
        AGVs in someone's way; the one that gives way drives to the nearest cell off the
        other's route (its refuge), waits there until the other's way no longer crosses its
        own, then resumes its goal."""
        pol, dp = self.detours, self.detour_planner
        look = self.lookahead
        agvs = self.agvs
        n = len(agvs)
        if n == 0:
            return
        # Release those that waited long enough in their refuge.
        for a in agvs:
            if a.yield_to is None:
                continue
            a.yield_steps += self.config.execute_steps
            timeout = a.yield_steps > 4 * look  # never give way for ever
            if a.index < len(a.route) - 1 and not timeout:
                continue
            w = agvs[a.yield_to]
            mine = set(dp.shortest(a.cell, a.yield_goal, limit=look))
            theirs = set(w.path_ahead(look)) if not w.done else set()
            if not (mine & theirs) or timeout:
                a.route, a.index = dp.shortest(a.cell, a.yield_goal), 0
                a.yield_to, a.yield_steps = None, 0
        cur = np.array([a.cell for a in agvs])
        holding = np.array([a.done or (a.yield_to is not None and a.index == len(a.route) - 1)
                            for a in agvs])
        waiting = np.array([not a.loop and not h and self._waiting(a)
                            for a, h in zip(agvs, holding)])
        if not waiting.any():
            return
        paths = [a.path_ahead(look) for a in agvs]
        blocker = waits_for(cur, paths, waiting)
        prio = np.array([self._maneuver_priority() if a.maneuver is not None else
                         pol.priority(a.age_steps if pol.priority_by == "age" else a.still_steps,
                                      self._rank(i)) for i, a in enumerate(agvs)])
        R = self.config.min_separation_cells - 1
        bptr, bidx = self.cells.balls(R)
        keep = {(i, j) for i, a in enumerate(agvs) if a.still_steps < pol.keep_pusher_steps
                for j in a.pushed_by} if pol.keep_pusher_steps else None
        pairs = standoffs(blocker, prio, holding, pol.yield_parked, keep)
        tried = set()
        while pairs:
            y, w = pairs.pop(0)
            tried.add(y)
            ay, aw = agvs[y], agvs[w]
            if ay.yield_to == w or ay.loop or ay.maneuver is not None:
                continue
            route = np.asarray(aw.route[aw.index:], dtype=np.int64)
            avoid = occ.copy()
            avoid[np.concatenate([bidx[bptr[c]:bptr[c + 1]] for c in route])] = True
            impassable = occ.copy()
            impassable[ay.cell] = False
            impassable[cur[holding]] = False  # parked AGVs can be pushed on
            home, w_goal = (ay.yield_goal if ay.yield_to is not None else ay.route[-1],
                            aw.route[-1])
            avoid |= ~np.isfinite(dp.tree(home)[0])  # no refuge it cannot get home from

            def ok(v, home=home, w_goal=w_goal):  # the way home avoids the other's goal
                return w_goal not in dp.shortest(v, home)

            path = refuge_path(dp, ay.cell, avoid, impassable, ok=ok, max_checks=2000)
            if path is None:
                # A parked AGV boxed in by two that wait for it from both sides: a standoff
                # of those two; the lower one gives way to the higher.
                waiters = sorted((int(k) for k in np.flatnonzero(blocker == y)),
                                 key=lambda k: (prio[k], k))
                if holding[y] and len(waiters) >= 2 and waiters[0] not in tried:
                    pairs.append((waiters[0], waiters[-1]))
                continue
            if ay.yield_to is None:
                ay.yield_goal = ay.route[-1]
            if ay.done:
                ay.done, ay.aside = False, True
                ay.pushed_by.add(w)
            ay.route, ay.index = path, 0
            ay.yield_to, ay.yield_steps = w, 0

    def _adopt_detours(self, traj: np.ndarray) -> None:
        """An AGV whose planned cells leave its route follows the offered detour they match."""
        for i, a in enumerate(self.agvs):
            row = traj[i]
            moves = [int(row[0])] + [int(c) for p, c in zip(row, row[1:]) if c != p]
            if len(moves) == 1 or list(a.path_ahead(len(moves))) == moves:
                continue
            for p in self._offered[i]:
                if list(p[: len(moves)]) == moves:
                    a.route, a.index = tuple(p), 0
                    if a.done:
                        a.done, a.aside = False, True
                    break

    def run(self, duration_s: float, progress: Callable[[float], None] | None = None,
            until: Callable[[], bool] | None = None) -> SimResult:
        """Simulate ``duration_s`` (or until ``until()`` is true after a cycle)."""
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
            self._step = step
            snap = self.snapshot(cycle, step * dt)
            plan = self.controller.plan(snap)
            latencies.append(plan.timing_s.get("total", 0.0))
            if plan.fallback:
                fallbacks += 1
            if plan.validation is not None and not plan.validation.ok:
                rejections += 1
            traj = plan.trajectories
            if self.detours is not None:
                self._adopt_detours(traj)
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
                    if a.maneuver is not None:
                        at_end = a.index == len(a.route) - 1 and a.cell == a.maneuver_home
                        if at_end and a.maneuver_arrived is None:
                            a.maneuver_arrived = (step + 1) * dt  # there, and stays
                        continue
                    if not a.loop and not a.done and (
                        a.index == len(a.route) - 1
                        # a detour may pass through its goal: there is there
                        or (self.detours is not None and a.route[a.index] == a.route[-1])
                    ):
                        if a.yield_to is not None:  # in its refuge: waits (standoff rule)
                            continue
                        self._arrive(a, (step + 1) * dt)
                # Continuous distance between prev and new positions.
                c, nr, md = self._check_motion(prev, new, in_contact, in_near)
                collisions += c
                near += nr
                min_d = min(min_d, md)
                step += 1
            cycle += 1
            if progress is not None:
                progress(min(step * dt, duration_s))
            if until is not None and until():
                break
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
