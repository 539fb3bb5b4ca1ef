"""The lifecycle of coordinated maneuvers (the last-resort deadlock rule): when to start one,
its region and members, where each member ends, and how it ends. The search is
:func:`.maneuver.joint_plan`; execution is the maneuver's action dependency graph
(:meth:`.maneuver.Maneuver.allowed`), through the planner and its validator.

:class:`ManeuverRule` is the maneuver part of :class:`.coordination.Coordinator` (it uses the
coordinator's vehicles, policy, distances and ``arrive``).
"""

from __future__ import annotations

import time

from .maneuver import Maneuver, RegionDistances, joint_plan, region


class ManeuverRule:
    """Maneuvers under way and what they did (``maneuver_stats``)."""

    def __init__(self):
        self.maneuvers: list[Maneuver] = []  # under way
        self.maneuver_stats = {"started": 0, "finished": 0, "aborted": 0, "no_plan": 0,
                               "agents": 0, "search_s_total": 0.0, "search_s_max": 0.0}
        self._maneuver_seed = 0
        self._ball_fn = None

    def _ball(self):
        """cell -> cells within the separation (a maneuver's conflict test); one per run."""
        if self._ball_fn is None:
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
        pol, agvs = self.policy, self.vehicles
        for m in list(self.maneuvers):
            m.steps += self.config.execute_steps
            done = m.finished([agvs[k].index for k in m.agents])
            if done or m.steps > m.info["limit"]:
                self._end_maneuver(m, time_s, done)
        stuck = sorted((i for i, a in enumerate(agvs)
                        if not a.loop and not a.done and a.maneuver is None
                        and i not in self._fixed and a.stale_steps >= pol.maneuver_after_steps),
                       key=lambda i: (-agvs[i].stale_steps, i))
        for i in stuck[:4]:  # a few searches per cycle at most
            if agvs[i].maneuver is None and agvs[i].stale_steps >= pol.maneuver_after_steps:
                self._start_maneuver(i, stuck)

    def _start_maneuver(self, i: int, stuck: list[int]) -> None:
        """Plan a coordinated maneuver for stuck AGV ``i`` and everyone near its way home: in
        the region of ``maneuver_radius`` first, then of twice that (going round a shelf
        block takes room)."""
        pol, agvs = self.policy, self.vehicles
        st = self.maneuver_stats
        knot: set[int] = {i}
        reason = "no_plan"
        for radius in (pol.maneuver_radius, 2 * pol.maneuver_radius):
            knot, mask, members = self._maneuver_region(i, stuck, radius)
            if len(members) > pol.maneuver_max_agents:
                reason = "crowded"
                break
            if any(agvs[k].loop or agvs[k].maneuver is not None or k in self._fixed
                   for k in members):
                reason = "busy"
                break
            dist = RegionDistances(self.dp.successors, mask)
            targets = self._maneuver_targets(members, knot, mask, dist)
            if targets is None:
                break
            t0 = time.perf_counter()
            paths = joint_plan(self.dp.successors, self._ball(), mask,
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
        dp, agvs = self.dp, self.vehicles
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
        agvs = self.vehicles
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
        agvs, members = self.vehicles, m.agents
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
            b.follow(m.routes[slot])
            b.maneuver, b.maneuver_slot = m, slot
            b.maneuver_parked, b.maneuver_arrived = b.done, None
            if b.done and len(m.routes[slot]) > 1:
                b.done, b.aside = False, True  # moves off its goal and comes back

    def _end_maneuver(self, m: Maneuver, time_s: float, finished: bool) -> None:
        """Every member heads home again on its own (or is there)."""
        dp = self.dp
        self.maneuvers.remove(m)
        self.maneuver_stats["finished" if finished else "aborted"] += 1
        for k in m.agents:
            a = self.vehicles[k]
            home = a.maneuver_home
            a.maneuver, a.maneuver_slot = None, -1
            a.home_goal, a.home_best, a.stale_steps = home, dp.distance(a.cell, home), 0
            if a.done or (a.maneuver_parked and a.index == 0):  # parked and never moved
                a.done, a.aside = True, False
                a.follow((a.cell,))
                continue
            a.follow(dp.shortest(a.cell, home))
            if a.cell == home:
                self.arrive(a, a.maneuver_arrived if a.maneuver_arrived is not None
                             else time_s)

