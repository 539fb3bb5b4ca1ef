"""Fleet coordination beyond one cycle's route problem (issue 7, and what dense plants need):
detours, move-aside, waiting priorities, the standoff/refuge rule and coordinated maneuvers.

:class:`Coordinator` works on the fleet manager's :class:`~.vehicle.Vehicle` list: each cycle
:meth:`Coordinator.snapshot` applies the rules that look beyond the horizon (standoffs,
maneuvers; they may give a vehicle a new path) and builds the snapshot with detour
candidates and priorities; after the plan, :meth:`Coordinator.adopt` makes a vehicle whose
planned cells follow an offered detour take it as its route. The rules themselves are in
:mod:`.detours` (alternatives, gains, the wait-for graph, refuges) and :mod:`.maneuver`
(joint plans); the maneuver lifecycle is :class:`~.maneuver_rule.ManeuverRule`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..core.cells import CellGraph
from ..core.clearance import plane_conflicts
from ..core.types import AgvSnapshot, FleetSnapshot, PlanningConfig
from .detours import DetourPolicy, DetourSearch, refuge_path, standoffs, waits_for
from .maneuver_rule import ManeuverRule
from .vehicle import Vehicle


class Coordinator(ManeuverRule):
    """The coordination rules for one fleet (see the module docstring).

    Args:
        cells, config: the discretised plant and the planning parameters.
        policy: which detours to offer and how priorities break standoffs.
        vehicles: the fleet manager's vehicles (shared, in snapshot order).
        arrive: ``arrive(vehicle, time_s)``, called when a maneuver ends with a vehicle at
            its goal (the fleet manager's arrival bookkeeping).
    """

    def __init__(self, cells: CellGraph, config: PlanningConfig, policy: DetourPolicy,
                 vehicles: list[Vehicle], arrive: Callable[[Vehicle, float], None]):
        self.cells, self.config, self.policy = cells, config, policy
        self.vehicles = vehicles
        self.arrive = arrive
        self.dp = DetourSearch(cells)
        self.dp.keep_at_least(2 * len(vehicles) + 16)  # a goal and a home each, and spare
        self.lookahead = max(config.horizon_steps,
                             int(round(config.follower_lookahead_m / config.cell_length_m))) + 1
        self._balls = cells.balls(config.min_separation_cells - 1)
        pc = plane_conflicts(cells, config.safety_distance_m)
        self._near = (pc.near_ptr, pc.near_idx)  # cells closer than the safety distance
        self._offered: list = []
        self._fixed: frozenset[int] = frozenset()
        self._still_sig = b""  # the cells of the AGVs that stand still (_plan_penalised)
        self._pen_chosen: set[int] | None = None  # None: every waiting AGV may compute
        self._step = 0  # steps since the first snapshot (the rules do not depend on the
        self._t0: float | None = None  # plant clock's origin: a manager started late is the same)
        ManeuverRule.__init__(self)

    def snapshot(self, cycle: int, time_s: float, fixed: frozenset[int] = frozenset()
                 ) -> FleetSnapshot:
        """The fleet's snapshot with detours, move-aside paths and waiting priorities, after
        the rules beyond the horizon (standoffs, maneuvers) have had their say. ``fixed``:
        indices of vehicles planned as fixed obstacles (stale or bad data; the host makes
        their entries), which the rules leave alone."""
        self._fixed = fixed
        if self._t0 is None:
            self._t0 = time_s
        self._step = int(round((time_s - self._t0) / self.config.dt_s))
        occ = np.zeros(self.cells.num_cells, dtype=bool)
        occ[[a.cell for a in self.vehicles]] = True
        # Cells of AGVs that stand still (parked, waiting): what a re-route goes around.
        still = np.zeros(self.cells.num_cells, dtype=bool)
        still[[a.cell for i, a in enumerate(self.vehicles)
               if a.done or a.still_steps > 0 or i in fixed]] = True
        self._track_progress()
        if self.policy.maneuver_after_steps:
            self._update_maneuvers(time_s)
        self._resolve_standoffs(occ)
        self._plan_penalised(still)
        self._offered = []
        out = []
        for i, a in enumerate(self.vehicles):
            if i in fixed:
                out.append(AgvSnapshot(a.agv_id, (a.cell,), active=False))
                self._offered.append(())
                continue
            entry, offered = self._entry(i, a, still)
            out.append(entry)
            self._offered.append(offered)
        return FleetSnapshot(tuple(out), time_s=time_s, cycle=cycle)

    def _entry(self, i: int, a: Vehicle, still: np.ndarray):
        """(AGV ``i``'s snapshot entry, the full paths of the detours offered to it)."""
        pol, dp = self.policy, self.dp
        K = self.config.horizon_steps
        c = a.cell
        if a.maneuver is not None:  # follows its part of a coordinated maneuver
            m = a.maneuver
            k = m.allowed(a.maneuver_slot, [self.vehicles[j].index for j in m.agents])
            path = a.path[a.index : min(k, a.index + self.lookahead - 1) + 1]
            return AgvSnapshot(a.agv_id, path, active=len(path) > 1,
                               priority=self._maneuver_priority()), ()
        if a.yield_to is not None and a.index == len(a.path) - 1:
            return AgvSnapshot(a.agv_id, (c,)), ()  # waits in its refuge
        if a.loop:
            return AgvSnapshot(a.agv_id, a.path_ahead(self.lookahead)), ()
        if a.done:
            paths = dp.aside(c) if pol.move_aside else []
            return AgvSnapshot(a.agv_id, (c,), active=bool(paths),
                               priority=pol.parked_priority, detours=tuple(paths),
                               path_gains=((0.0,), *([(0.0, -1.0, 0.0)] * len(paths)))), paths
        goal = a.path[-1]
        ahead = a.path_ahead(self.lookahead)
        togo = dp.distance(c, goal)
        if togo < a.best_togo or goal != a.progress_goal:
            a.best_togo, a.no_progress_steps, a.progress_goal = togo, 0, goal
        else:
            a.no_progress_steps += self.config.execute_steps
        pen = self._penalised(i, a, goal, still)
        # Giving way: committed to the way to its refuge (no detours).
        full = [] if a.yield_to is not None else dp.alternatives(
            c, goal, ahead[1] if len(ahead) > 1 else None, pol, pen, depth=K)
        dets = tuple(p[: K + 1] for p in full)
        a.age_steps += self.config.execute_steps
        waited = a.age_steps if pol.priority_by == "age" else a.still_steps
        prio = (pol.parked_priority if a.aside and pol.returning_parked_priority
                else pol.priority(waited, self._rank(i)))
        # A waiting AGV measures progress in the penalised distance: going round what
        # stands in its way is progress.
        dist = pen[0] if pen is not None else None
        return AgvSnapshot(a.agv_id, ahead, priority=prio, detours=dets,
                           path_gains=(dp.gains(ahead, goal, dist),
                                       *(dp.gains(p, goal, dist) for p in dets))), full

    def _plan_penalised(self, still: np.ndarray) -> None:
        """Which waiting AGVs get a new penalised tree this cycle (``penalised_per_cycle``):
        those whose tree's inputs changed, an AGV without a tree for its goal first, then the
        oldest tree; the rest keep theirs."""
        self._still_sig = np.packbits(still).tobytes()  # one object, shared by the keys
        self._pen_chosen = None
        limit = self.policy.penalised_per_cycle
        if not limit:
            return
        want = []
        for i, a in enumerate(self.vehicles):
            if (i in self._fixed or a.maneuver is not None or a.loop or a.done or not a.path
                    or (a.yield_to is not None and a.index == len(a.path) - 1)
                    or not self._waiting(a)):
                continue
            goal = a.path[-1]
            if a.pen is not None and a.pen_key == self._pen_key(a, goal):
                continue  # unchanged: reused for free
            has = a.pen is not None and a.pen[0] == goal
            want.append((has, a.pen_step if has else -1, i))
        if len(want) > limit:
            want.sort()
            self._pen_chosen = {i for _, _, i in want[:limit]}

    def _pen_key(self, a: Vehicle, goal: int) -> tuple:
        return goal, a.cell, self._still_sig

    def _penalised(self, i: int, a: Vehicle, goal: int, still: np.ndarray):
        """The penalised distance tree a waiting AGV measures its progress in (and keeps for
        ``memory_steps``, so that it does not flip-flop), or None. A tree is reused while
        its inputs are the same; at most ``penalised_per_cycle`` are computed per cycle
        (:meth:`_plan_penalised`)."""
        pol = self.policy
        if self._waiting(a):
            key = self._pen_key(a, goal)
            mine = a.pen is not None and a.pen[0] == goal
            if mine and a.pen_key == key:
                a.pen_left = pol.memory_steps
                return a.pen[1]
            if self._pen_chosen is not None and i not in self._pen_chosen:
                if not mine:  # over the cycle's limit, none yet: next cycle
                    return None
                a.pen_left = pol.memory_steps  # over the limit: keeps the one it has
                return a.pen[1]
            blocked = still.copy()
            blocked[a.cell] = False
            pen = self.dp.penalised_tree(goal, blocked, pol.penalty_cells)
            a.pen, a.pen_left = (goal, pen), pol.memory_steps
            a.pen_key, a.pen_step = key, self._step
            return pen
        if a.pen is not None and a.pen[0] == goal and a.pen_left > 0:
            a.pen_left -= self.config.execute_steps
            return a.pen[1]  # keep going round what blocked it (no flip-flop)
        a.pen = a.pen_key = None
        return None

    def _home(self, a: Vehicle) -> int:
        """The cell an AGV is ultimately heading for: its goal (also while giving way, or
        on its way back after moving aside), or its cell when parked."""
        if a.maneuver is not None:
            return a.maneuver_home
        if a.done:
            return a.cell
        return a.yield_goal if a.yield_to is not None else a.path[-1]

    def _maneuver_priority(self) -> float:
        """Above every AGV outside a maneuver: the others make way for it."""
        pol = self.policy
        return pol.priority(pol.wait_cap, 1.0) + 1.0

    def _track_progress(self) -> None:
        """Steps each AGV with a task has come no nearer its own goal (the maneuver trigger);
        for one that had reached it and was pushed out: steps away from it, summed over the
        times it was pushed out until it stays home for as long."""
        dp, E = self.dp, self.config.execute_steps
        for a in self.vehicles:
            if a.loop or a.maneuver is not None or (a.path is None and not a.done):
                continue  # (no path: no task yet, nothing to come nearer to)
            home = self._home(a)
            if a.done:
                # Back home: the count starts again only once it has stayed (an AGV pushed out
                # of its goal again and again, by turns, is in a livelock).
                a.home_goal, a.home_best = home, 0.0
                a.parked_steps += E
                if a.parked_steps >= self.policy.maneuver_after_steps:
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

    def _waiting(self, a: Vehicle) -> bool:
        """Stands still for ``stuck_steps``, or (``livelock_steps``) gets no nearer its goal."""
        pol = self.policy
        return a.still_steps >= pol.stuck_steps or (
            pol.livelock_steps > 0 and a.no_progress_steps >= pol.livelock_steps)

    def _rank(self, i: int) -> float:
        """Tie-break of AGV i in [0, 1): fixed, or changing every ``rerank_steps`` steps."""
        k = self._step // self.policy.rerank_steps if self.policy.rerank_steps else 0
        return (i * 0.6180339887498949 + k * 0.7548776662466927) % 1.0

    def _resolve_standoffs(self, occ: np.ndarray) -> None:
        """The standoff rule: find cycles of waiting AGVs (a head-on pair is one) and parked
        AGVs in someone's way; the one that gives way drives to the nearest cell off the
        other's route (its refuge), waits there until the other's way no longer crosses its
        own, then resumes its goal."""
        pol = self.policy
        look = self.lookahead
        agvs = self.vehicles
        if not agvs:
            return
        self._release_refuges()
        fixed = self._fixed
        cur = np.array([a.cell for a in agvs])
        holding = np.array([a.done or i in fixed
                            or (a.yield_to is not None and a.index == len(a.path) - 1)
                            for i, a in enumerate(agvs)])
        waiting = np.array([not a.loop and not h and i not in fixed and self._waiting(a)
                            for i, (a, h) in enumerate(zip(agvs, holding))])
        if not waiting.any():
            return
        paths = [a.path_ahead(look) for a in agvs]
        blocker = waits_for(cur, paths, waiting, self._near, holding)
        prio = np.array([self._maneuver_priority() if a.maneuver is not None else
                         pol.priority(a.age_steps if pol.priority_by == "age" else a.still_steps,
                                      self._rank(i)) for i, a in enumerate(agvs)])
        keep = {(i, j) for i, a in enumerate(agvs) if a.still_steps < pol.keep_pusher_steps
                for j in a.pushed_by} if pol.keep_pusher_steps else None
        pairs = standoffs(blocker, prio, holding, pol.yield_parked, keep)
        tried = set()
        while pairs:
            y, w = pairs.pop(0)
            tried.add(y)
            ay = agvs[y]
            if ay.yield_to == w or ay.loop or ay.maneuver is not None or y in fixed:
                continue
            if not self._give_way(y, w, occ, cur, holding):
                # A parked AGV boxed in by two that wait for it from both sides: a standoff
                # of those two; the lower one gives way to the higher.
                waiters = sorted((int(k) for k in np.flatnonzero(blocker == y)),
                                 key=lambda k: (prio[k], k))
                if holding[y] and len(waiters) >= 2 and waiters[0] not in tried:
                    pairs.append((waiters[0], waiters[-1]))
                elif not holding[w] and w not in tried and blocker[w] == y:
                    pairs.append((w, y))  # no refuge for y: the other of a head-on pair

    def _release_refuges(self) -> None:
        """Those that waited long enough in their refuge resume their goal."""
        dp, look, agvs = self.dp, self.lookahead, self.vehicles
        for a in agvs:
            if a.yield_to is None:
                continue
            a.yield_steps += self.config.execute_steps
            timeout = a.yield_steps > 4 * look  # never give way for ever
            if a.index < len(a.path) - 1 and not timeout:
                continue
            w = agvs[a.yield_to]
            mine = set(dp.shortest(a.cell, a.yield_goal, limit=look))
            theirs = set(w.path_ahead(look)) if not w.done else set()
            if not (mine & theirs) or timeout:
                a.follow(dp.shortest(a.cell, a.yield_goal))
                a.yield_to, a.yield_steps = None, 0

    def _give_way(self, y: int, w: int, occ: np.ndarray, cur: np.ndarray,
                  holding: np.ndarray) -> bool:
        """AGV ``y`` drives to a refuge off ``w``'s route; False when it has none."""
        dp, agvs = self.dp, self.vehicles
        ay, aw = agvs[y], agvs[w]
        bptr, bidx = self._balls
        route = np.asarray(aw.path[aw.index:], dtype=np.int64)
        avoid = occ.copy()
        avoid[np.concatenate([bidx[bptr[c]:bptr[c + 1]] for c in route])] = True
        nptr, nidx = self._near  # and off it in the plane: not beside it either
        avoid[np.concatenate([nidx[nptr[c]:nptr[c + 1]] for c in route])] = True
        impassable = occ.copy()
        impassable[ay.cell] = False
        impassable[cur[holding]] = False  # parked AGVs can be pushed on
        home, w_goal = (ay.yield_goal if ay.yield_to is not None else ay.path[-1],
                        aw.path[-1])
        avoid |= ~np.isfinite(dp.tree(home)[0])  # no refuge it cannot get home from

        def ok(v, home=home, w_goal=w_goal):  # the way home avoids the other's goal
            return w_goal not in dp.shortest(v, home)

        path = refuge_path(dp, ay.cell, avoid, impassable, ok=ok, max_checks=2000)
        if path is None:
            return False
        if ay.yield_to is None:
            ay.yield_goal = ay.path[-1]
        if ay.done:
            ay.done, ay.aside = False, True
            ay.pushed_by.add(w)
        ay.follow(path)
        ay.yield_to, ay.yield_steps = w, 0
        return True

    def adopt(self, traj: np.ndarray) -> None:
        """An AGV whose planned cells leave its route follows the offered detour they match."""
        for i, a in enumerate(self.vehicles):
            row = traj[i]
            moves = [int(row[0])] + [int(c) for p, c in zip(row, row[1:]) if c != p]
            if len(moves) == 1 or list(a.path_ahead(len(moves))) == moves:
                continue
            for p in self._offered[i]:
                if list(p[: len(moves)]) == moves:
                    a.follow(tuple(p))
                    if a.done:
                        a.done, a.aside = False, True
                    break
