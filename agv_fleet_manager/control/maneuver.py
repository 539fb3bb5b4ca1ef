"""Coordinated maneuvers (issue 7, part 3): a joint plan for a few AGVs that block each other.

The planner sees K steps and the standoff rule of :mod:`.detours` settles one pair at a time.
Some knots need more: two AGVs whose goals lie in the same one-lane aisle, a third one parked
between them, each way in held by someone who has to get out first. No choice of one AGV's
next few steps helps; what helps is a plan of several AGVs over tens of steps ("you back out
to the junction, I go in to the far end, then you come back").

This module finds such a plan and turns it into something the receding-horizon planner can
execute safely:

* :func:`region` — the cells around the stuck AGVs' ways to their goals (a breadth-first
  ball), in which the maneuver may move; every AGV standing in it takes part, every other cell
  is a wall for the search.
* :func:`joint_plan` — prioritized planning (space-time A* per AGV, in turn, each avoiding the
  ones planned before it and their goals once they arrive), with restarts in other orders and
  start delays; if no order works (an AGV has to back out of a dead end first), A* over the
  joint positions of the AGVs that have to move. The knots that stop the receding-horizon rule
  are small: milliseconds to a second or two.
* :class:`Maneuver` — execution as an action dependency graph (Hönig et al. 2019): each AGV
  gets the cells of its plan as its route, and may enter its k-th cell only once every AGV
  that the plan has there (or within the separation) earlier has moved on. Delays (the planner
  holds an AGV for a step because of a third AGV) then change the timing but never the order,
  so the plan cannot deadlock in itself. Safety stays with the planner and its validator: the
  maneuver only chooses which cells each AGV is offered.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.cells import CellId


def region(successors, seeds, radius: int, num_cells: int) -> np.ndarray:
    """Cells within ``radius`` moves (either way) of any cell in ``seeds``, as a bool mask.

    ``successors(c)`` gives the cells one legal move from ``c``; the ball follows them in both
    directions only where the move exists (the search only uses legal moves anyway).
    """
    mask = np.zeros(num_cells, dtype=bool)
    frontier = sorted({int(c) for c in seeds})
    mask[frontier] = True
    for _ in range(radius):
        nxt = []
        for u in frontier:
            for v in successors(u):
                v = int(v)
                if not mask[v]:
                    mask[v] = True
                    nxt.append(v)
        if not nxt:
            break
        frontier = nxt
    return mask


class _Reservations:
    """Space-time cells of the AGVs planned so far (each stays at its last cell for ever)."""

    def __init__(self, ball):
        self.ball = ball  # cell -> cells within the separation (including itself)
        self.at: dict[int, set[int]] = {}  # time -> cells blocked then
        self.moves: set[tuple[int, int, int]] = set()  # (t, u, v): someone moves u -> v at t
        self.forever: dict[int, int] = {}  # cell -> blocked from this time on

    def add(self, path: list[int]) -> None:
        for t, c in enumerate(path):
            self.at.setdefault(t, set()).update(self.ball(c))
            if t:
                self.moves.add((t - 1, path[t - 1], c))
        end = len(path) - 1
        for c in self.ball(path[-1]):
            self.forever[c] = min(self.forever.get(c, end), end)

    def free(self, t: int, u: int, v: int) -> bool:
        """May an AGV move ``u -> v`` between ``t`` and ``t + 1`` (``u == v``: wait)?

        Not into a cell near one taken then, and not out of a cell that one planned before
        enters (or comes near) in that same step: executed as a dependency graph, each of
        the two would wait for the other to move first (a ring of AGVs moving up one place
        at once, or two crossing diagonally at a separation of more than one cell)."""
        if v in self.at.get(t + 1, ()):
            return False
        f = self.forever.get(v)
        if f is not None and t + 1 >= f:
            return False
        if u == v:
            return True
        return u not in self.at.get(t + 1, ()) and (t, v, u) not in self.moves  # no swap

    @property
    def horizon(self) -> int:
        """Last time anything is reserved: after it, time no longer matters."""
        return max(self.at, default=0)

    def last_use(self, c: int) -> int:
        """Last time ``c`` is blocked by a path (−1 if never): an AGV may stop there only
        after that."""
        last = -1
        for t, cells in self.at.items():
            if c in cells and t > last:
                last = t
        return last


class RegionDistances:
    """Distance to a goal inside the region, per goal (backwards breadth-first search)."""

    def __init__(self, successors, inside: np.ndarray):
        self.successors, self.inside = successors, inside
        self.pred: dict[int, list[int]] = {}
        for u in np.flatnonzero(inside):
            for v in successors(int(u)):
                if inside[int(v)]:
                    self.pred.setdefault(int(v), []).append(int(u))
        self._h: dict[int, dict[int, int]] = {}

    def __call__(self, goal: int) -> dict[int, int]:
        h = self._h.get(goal)
        if h is None:
            h = {goal: 0}
            frontier = [goal]
            while frontier:
                nxt = []
                for v in frontier:
                    for u in self.pred.get(v, ()):
                        if u not in h:
                            h[u] = h[v] + 1
                            nxt.append(u)
                frontier = nxt
            self._h[goal] = h
        return h


def _space_time_astar(successors, dist: RegionDistances, start: int, goal: int,
                      rules: _Reservations, t_max: int, delay: int = 0,
                      max_pops: int = 100_000) -> list[int] | None:
    """Shortest timed path (one cell per step, waiting allowed) from ``start`` to ``goal`` that
    stays inside the region and keeps ``rules``, ending at ``goal`` after every use of it,
    and waiting at ``start`` for the first ``delay`` steps. Past the last reservation, time
    no longer matters: states there are one per cell (so an unreachable goal costs cells x
    that time, not cells x ``t_max``); at most ``max_pops`` states are expanded."""
    inside = dist.inside
    h = dist(goal)
    if start not in h or rules.forever.get(goal) is not None:
        return None  # unreachable, or someone planned before ends on (or next to) this goal
    earliest = rules.last_use(goal) + 1
    cap = max(rules.horizon, delay, earliest) + 1  # times from here on are all alike
    heap = [(h[start], 0, start)]
    parent: dict[tuple[int, int], tuple[int, int] | None] = {(start, 0): None}
    for _ in range(max_pops):
        if not heap:
            return None
        _, t, u = heapq.heappop(heap)
        if u == goal and t >= earliest:
            out = []
            key: tuple[int, int] | None = (u, min(t, cap))
            while key is not None:
                out.append(key[0])
                key = parent[key]
            return out[::-1]
        if t >= t_max:
            continue
        here, nxt = (u, min(t, cap)), min(t + 1, cap)
        for v in (u, *(int(x) for x in successors(u))) if t >= delay else (u,):
            if not inside[v] or v not in h or (v, nxt) in parent:
                continue
            if not rules.free(t, u, v):
                continue
            parent[(v, nxt)] = here
            heapq.heappush(heap, (t + 1 + h[v], t + 1, v))
    return None


def _joint_astar(successors, dist: RegionDistances, ball, starts, goals, moving: list[int],
                 max_expansions: int, deadline: float, weight: float = 1.5
                 ) -> list[list[int]] | None:
    """Weighted A* over the joint positions of the AGVs in ``moving`` (the others stand
    still), one AGV's move at a time (operator decomposition, Standley 2010): complete within
    the region, so it also finds the maneuvers prioritized planning cannot (an AGV backing out
    of a dead end so that another can come out). An AGV may enter a cell left earlier in the
    same step, not one that an AGV still to move this step is in. Cost: one per step of each
    AGV not at its goal; heuristic: the sum of distances to the goals."""
    static = {c for i, s in enumerate(starts) if i not in moving for c in ball(s)}
    H = [dist(goals[i]) for i in moving]
    if any(starts[i] not in h for i, h in zip(moving, H)):
        return None
    k = len(moving)
    goal = tuple(goals[i] for i in moving)
    inside = dist.inside
    start = tuple(starts[i] for i in moving)
    key0 = (start, 0, ())
    parent: dict = {key0: None}
    g_of = {key0: 0}
    heap = [(weight * sum(h[c] for h, c in zip(H, start)), 0, key0)]
    tick = 0
    for _ in range(max_expansions):
        if not heap or time.perf_counter() > deadline:
            return None
        _, _, key = heapq.heappop(heap)
        pos, j, old = key
        if j == 0 and pos == goal:
            return _joint_paths(parent, key, starts, moving)
        g = g_of[key]
        u = pos[j]
        for v in (u, *(int(x) for x in successors(u))):
            if v != u:
                if not inside[v] or v not in H[j] or v in static:
                    continue
                near = ball(v)
                if any(pos[m] in near for m in range(k) if m != j):
                    continue  # moved ones where they are now, the others where they still are
                if any(pos[m] == u and old[m] == v for m in range(j)):
                    continue  # swap
            new_pos = pos[:j] + (v,) + pos[j + 1 :]
            nj = (j + 1) % k
            new_key = (new_pos, nj, old + (u,) if nj else ())
            ng = g + (0 if u == goal[j] and v == u else 1)
            if ng < g_of.get(new_key, 1 << 30):
                g_of[new_key] = ng
                parent[new_key] = key
                tick += 1
                hh = sum(h[c] for h, c in zip(H, new_pos))
                heapq.heappush(heap, (ng + weight * hh, tick, new_key))
    return None


def _joint_paths(parent: dict, key, starts, moving: list[int]) -> list[list[int]]:
    """Every AGV's timed path from the joint search's ``parent`` links, back from ``key``:
    the joint positions between whole steps (all of ``moving`` moved once), the others
    standing at their starts."""
    steps = []
    while key is not None:
        if key[1] == 0:
            steps.append(key[0])
        key = parent[key]
    steps.reverse()
    out = [[s] * len(steps) for s in starts]
    for t, joint in enumerate(steps):
        for slot, i in enumerate(moving):
            out[i][t] = joint[slot]
    return out


def joint_plan(successors, ball, inside: np.ndarray, starts: list[int], goals: list[int],
               t_max: int, tries: int = 30, joint_expansions: int = 20_000, budget_s: float = 10.0,
               seed: int = 0, first: list[int] | None = None,
               info: dict | None = None, dist: RegionDistances | None = None
               ) -> list[list[int]] | None:
    """Timed paths (equal length, one cell per step) taking each AGV from ``starts[i]`` to
    ``goals[i]`` inside the region without two AGVs within the separation (``ball``) at the
    same time and without swaps; None if none was found.

    First prioritized planning, up to ``tries`` orders: ``first`` (indices, for instance the
    AGVs that are stuck) are planned first in the first order; later tries draw the order at
    random (``seed``) and make some AGVs wait a few steps before they set off (the AGVs
    planned first do not see the later ones: in a head-on pair the one planned first, rushing
    off, leaves the other no time to reach the siding between them; waiting first, it does).
    Then, for knots where every order fails (an AGV has to back out of a dead end before
    another can come out), A* over the joint positions of the AGVs that have to move (at most
    ``joint_expansions`` expansions), and if that fails of all of them. The counts bound the
    work (so that a run gives the same plans on any machine); ``budget_s`` seconds of wall
    time is only a backstop. ``info`` gets the method that found it; ``dist`` may pass the
    region's :class:`RegionDistances` if the caller has them already.
    """
    n = len(starts)
    if len(set(goals)) != n or len(set(starts)) != n:
        raise ValueError("joint_plan needs distinct starts and distinct goals")
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    head = [i for i in (first or []) if 0 <= i < n]
    first_order = head + [i for i in range(n) if i not in head]
    dist = dist if dist is not None else RegionDistances(successors, inside)
    info = {} if info is None else info
    found = _prioritized(successors, ball, dist, starts, goals, t_max, tries, first_order,
                         rng, t0, budget_s)
    if found is not None:
        paths, used = found
        info.update(method="prioritized", tries=used)
        return paths
    if joint_expansions > 0:
        joint = _joint_fallback(successors, ball, dist, starts, goals, joint_expansions,
                                t0 + budget_s)
        if joint is not None:
            paths, size = joint
            info.update(method="joint", tries=tries, moving=size)
            return paths
    info.update(method=None, tries=tries)
    return None


def _prioritized(successors, ball, dist: RegionDistances, starts: list[int], goals: list[int],
                 t_max: int, tries: int, first_order: list[int], rng: np.random.Generator,
                 t0: float, budget_s: float) -> tuple[list[list[int]], int] | None:
    """Prioritized planning in up to ``tries`` orders (:func:`joint_plan`): ``first_order``
    without delays first, then random delays, every second try also a random order (drawn
    from ``rng`` in that order: permutation, then delays); no new try after ``budget_s``
    seconds from ``t0``.

    Returns:
        (the padded paths, the number of tries used), or None if no order worked.
    """
    n = len(starts)
    for attempt in range(max(1, tries)):
        if attempt and time.perf_counter() - t0 > budget_s:
            break
        order, delays = first_order, [0] * n
        if attempt:
            if attempt % 2 == 0:
                order = [int(i) for i in rng.permutation(n)]
            delays = [int(d) for d in rng.choice((0, 0, 2, 4, 8, 16), size=n)]
        paths = _plan_in_order(successors, ball, dist, starts, goals, t_max, order, delays)
        if paths is not None:
            return _padded(paths), attempt + 1
    return None


def _plan_in_order(successors, ball, dist: RegionDistances, starts: list[int],
                   goals: list[int], t_max: int, order: list[int],
                   delays: list[int]) -> list[list[int]] | None:
    """One try of prioritized planning: space-time A* for each AGV in ``order``, each
    waiting ``delays[i]`` steps first and avoiding the ones planned before it. None as soon
    as one AGV finds no path; else the (unpadded) paths, by AGV index."""
    res = _Reservations(ball)
    paths: list[list[int]] = [[] for _ in starts]
    for i in order:
        p = _space_time_astar(successors, dist, starts[i], goals[i], res, t_max, delays[i])
        if p is None:
            return None
        paths[i] = p
        res.add(p)
    return paths


def _must_move(successors, dist: RegionDistances, starts: list[int],
               goals: list[int]) -> set[int]:
    """The AGVs that have to move: those whose start is not their goal, and those standing
    on the shortest way of one of these (the way taking the lowest next cell at each step)."""
    n = len(starts)
    moving = {i for i in range(n) if starts[i] != goals[i]}
    for i in list(moving):
        h, c = dist(goals[i]), starts[i]
        while c in h and h[c] > 0:
            c = min(int(v) for v in successors(c) if int(v) in h and h[int(v)] < h[c])
            moving.update(m for m in range(n) if starts[m] == c)
    return moving


def _joint_fallback(successors, ball, dist: RegionDistances, starts: list[int],
                    goals: list[int], joint_expansions: int,
                    deadline: float) -> tuple[list[list[int]], int] | None:
    """Joint A* over the AGVs that have to move (:func:`_must_move`), and if that fails over
    all of them; each search at most ``joint_expansions`` expansions, none past
    ``deadline`` (``time.perf_counter()``).

    Returns:
        (the paths, how many AGVs moved in the search), or None.
    """
    n = len(starts)
    moving = _must_move(successors, dist, starts, goals)
    tried = []
    for group in (sorted(moving), list(range(n))):
        if group in tried or not group:
            continue
        tried.append(group)
        paths = _joint_astar(successors, dist, ball, starts, goals, group,
                             joint_expansions, deadline)
        if paths is not None:
            return paths, len(group)
    return None


def _padded(paths):
    T = max(len(p) for p in paths)
    return [list(p) + [p[-1]] * (T - len(p)) for p in paths]


def plan_is_valid(paths, ball, successors=None) -> bool:
    """Independent check of a joint plan: at every time no two AGVs within the separation
    (``ball``), no two swapping cells, and (with ``successors``) every step a wait or a legal
    move. Paths of unequal length wait at their end."""
    T = max(len(p) for p in paths)
    full = [list(p) + [p[-1]] * (T - len(p)) for p in paths]
    if successors is not None:
        for p in full:
            for u, v in zip(p, p[1:]):
                if u != v and v not in {int(x) for x in successors(u)}:
                    return False
    for t in range(T):
        seen: dict[int, int] = {}
        for i, p in enumerate(full):
            if any(seen.get(c, i) != i for c in ball(p[t])):
                return False
            seen[p[t]] = i
        if t:
            mv = {(p[t - 1], p[t]) for p in full if p[t - 1] != p[t]}
            if any((v, u) in mv for u, v in mv):
                return False
    return True


@dataclass
class Maneuver:
    """A joint plan under execution: per AGV its route (cells of its plan without the waits)
    and, per cell of it, the AGVs that must have moved on before it may enter."""

    agents: list[int]  # simulator indices of the AGVs taking part
    routes: list[tuple[CellId, ...]]
    deps: list[list[list[tuple[int, int]]]]  # deps[i][k]: (member j, route index l): idx_j > l
    plan_steps: int
    steps: int = 0
    search_s: float = 0.0
    info: dict = field(default_factory=dict)

    @classmethod
    def from_plan(cls, agents: list[int], paths: list[list[int]], ball) -> Maneuver:
        routes, times = [], []
        for p in paths:
            r, tau = [p[0]], [0]
            for t, c in enumerate(p[1:], start=1):
                if c != r[-1]:
                    r.append(c)
                    tau.append(t)
            routes.append(tuple(int(c) for c in r))
            times.append(tau)
        n = len(paths)
        deps: list[list[list[tuple[int, int]]]] = []
        for i in range(n):
            di = [[]]
            for k in range(1, len(routes[i])):
                near = set(ball(routes[i][k]))
                need = []
                for j in range(n):
                    if j == i:
                        continue
                    last = -1
                    for pos, (c, t) in enumerate(zip(routes[j], times[j])):
                        if t >= times[i][k]:
                            break
                        if c in near:
                            last = pos
                    if last >= 0:
                        need.append((j, last))
                di.append(need)
            deps.append(di)
        return cls(list(agents), routes, deps, plan_steps=len(paths[0]) - 1)

    def allowed(self, i: int, idx: list[int]) -> int:
        """Furthest route index member ``i`` may drive to now, given every member's index."""
        k = idx[i]
        r = self.deps[i]
        while k + 1 < len(self.routes[i]) and all(idx[j] > pos for j, pos in r[k + 1]):
            k += 1
        return k

    def finished(self, idx: list[int]) -> bool:
        return all(idx[i] == len(r) - 1 for i, r in enumerate(self.routes))

    def deadlock_free(self) -> bool:
        """True if the dependencies have no cycle: then whatever the delays, some member can
        always move until all are done. Checked by executing it with every member moving
        whenever it may (a member in a cycle could never move)."""
        idx = [0] * len(self.routes)
        while not self.finished(idx):
            step = [self.allowed(i, idx) > idx[i] for i in range(len(idx))]
            if not any(step):
                return False
            idx = [k + 1 if s else k for k, s in zip(idx, step)]
        return True
