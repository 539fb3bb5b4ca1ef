"""Detours and deadlock resolution (issue 7, part 3): alternative paths and priorities.

With one fixed path per AGV, an AGV parked at its goal on another's only path, or two AGVs
head-on in a two-way aisle, block each other for ever: every candidate of either runs into
the other. This module gives the planner more to choose from, and a rule that makes the choice
break the standoff:

* **Detours** (alternative paths, each from the AGV's cell to its goal): one per other legal
  next cell ("step there first, then the shortest path", which includes backing off in a
  two-way aisle and turning into a siding), and, for an AGV that has been waiting, the
  shortest path on which cells held by other AGVs cost ``penalty_cells`` more (a way around a
  parked or stuck AGV), and *escapes*: for a waiting AGV, a path to each end of the tree of
  cells it can reach within the horizon (a siding, a side aisle, a step back), then on to its
  goal, so that it can pull out of the way and wait there. Their prefixes become candidates of
  the route problem.
* **Gains** are remaining distance saved, ``D(start) − D(cell after k steps)`` in cells (D the
  lane distance to the goal), so a step away from the goal has a negative gain, and the
  primary path of a fresh shortest route gains exactly k, as without detours. An AGV that
  has waited ``stuck_steps`` measures D with the penalties above, for ``memory_steps`` more
  (so that going round is progress, and it does not turn back as soon as it has moved).
* **Move aside**: an AGV parked at its goal stays in the problem (active) with the candidates
  "step to a neighbouring cell and come back"; it costs ``parked_priority`` per cell.
* **Priorities**: an AGV's weight factor is ``1 + wait_gain · min(age, wait_cap)`` plus a
  small tie-break, ``age`` the steps since it last came to rest at a goal (PIBT's rule; or
  the steps waited, ``priority_by="wait"``). In a head-on pair the gains of the two sides are
  equal and opposite, so without priorities resolving it gains nothing; with them the older
  AGV goes and the other backs off or turns aside, because that increases the objective. The
  tie-break order changes every ``rerank_steps`` steps, so that no repeating pattern of who
  gives way lasts for ever.
* **Standoff rule** (beyond the horizon): the planner only sees K steps, and a standoff in a
  long one-lane aisle needs one side to back out much further. :func:`waits_for` builds the
  wait-for graph (each waiting AGV → the first AGV on its path ahead); in every cycle of it
  (a head-on pair is a cycle of two) the member of lowest priority gives way, and a parked
  AGV that someone runs into gives way to it (:func:`standoffs`), except to an AGV it once
  made leave its goal (that one goes round instead: else two AGVs whose goals share a
  one-lane aisle can push each other out of it for ever). Giving way means driving to
  the nearest cell off the other's route (:func:`refuge_path`), preferring one from which the
  way home does not cross the other's goal, waiting there until the other's path no longer
  crosses its own (or a timeout), then resuming. The simulator applies it
  (``Simulator(detours=...)``).
* **Coordinated maneuvers** (:mod:`.maneuver`, last resort): knots that the pairwise rule
  keeps undoing (several AGVs whose goals share a one-lane aisle, pushing each other out by
  turns) end when an AGV has come no nearer its goal for ``maneuver_after_steps``: the AGVs
  around it get one joint plan, which the planner then executes.

All of it is opt-in: without detours the snapshots carry none and the route problem is the
paper's (bit-identical).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..core.cells import CellGraph, CellId

#: the shortest-path trees to goals kept (MB; a tree is 16 bytes a cell), or more where the
#: fleet needs more at once (:meth:`DetourSearch.keep_at_least`): beyond it the tree of the
#: goal not asked for longest is dropped (and computed again if it is). Goals (stations,
#: refuges, move-aside cells) can be any cell: unbounded, the cache grew by 400 kB per new
#: goal on a plant of 25 000 cells for as long as the planner ran.
TREE_CACHE_MB = 256


@dataclass(frozen=True)
class DetourPolicy:
    """Which detours to offer and how priorities break standoffs.

    Attributes:
        neighbours: offer "first to each other legal next cell, then the shortest path".
        escapes: offer a waiting AGV paths to the ends of its reachable tree (within the
            horizon), then on to its goal; at most ``escape_limit``, deepest first.
        penalised: offer, to an AGV that has waited ``stuck_steps``, the shortest path with
            cells held by other AGVs costing ``penalty_cells`` extra cells each.
        penalty_cells: extra cost (cells) of entering a cell held by another AGV that stands
            still (parked, or waiting).
        stuck_steps: steps without moving after which the penalised re-route is offered.
        memory_steps: for this many steps after that, the AGV keeps measuring progress in
            that penalised distance (so it does not turn back as soon as it has moved).
        livelock_steps: if > 0, an AGV whose distance to its goal has not improved for this
            many steps counts as waiting too, although it moves (back and forth).
        move_aside: an AGV parked at its goal may step to a neighbour cell and come back.
        parked_priority: weight factor of a parked AGV (and of one on its way back).
        wait_gain: priority added per step of age (or waited, see ``priority_by``); 0 turns
            priorities off.
        wait_cap: steps counted at most.
        priority_by: "wait" counts the steps since the AGV last moved; "age" the steps since
            it last came to rest at a goal (PIBT's rule: the longer on its way, the higher).
        yield_parked: a parked AGV that a waiting one runs into drives to a refuge (else it
            only has its move-aside candidates).
        returning_parked_priority: an AGV on its way back to its goal after moving aside
            keeps ``parked_priority`` (else it gets the priority of any AGV with a task).
        rerank_steps: if > 0, the tie-break order changes every this many steps (so that a
            repeating pattern of who gives way cannot last).
        tie_break: spread of the fixed per-AGV tie-break added to the priority.
        keep_pusher_steps: an AGV that had to leave its goal for another may not, on its
            way back, make that one leave its goal in turn (it goes round it: its re-route
            charges for cells of standing AGVs) until it has waited this many steps; 0
            turns the rule off.
        maneuver_after_steps: an AGV with a task that has come no nearer its goal (its own
            goal, also while giving way) for this many steps starts a coordinated maneuver
            (:mod:`.maneuver`) with the AGVs around it; for an AGV pushed out of its goal
            the steps away count, summed over the times it is pushed out until it stays home
            as long. 0 turns it off.
        maneuver_radius: the maneuver's region: cells within this many moves of the stuck
            AGVs' shortest ways home (if no plan is found there, twice as many).
        maneuver_max_agents: at most this many AGVs in one maneuver.
        maneuver_tries: orders of prioritized planning tried before giving up for now.
        penalised_per_cycle: at most this many penalised re-routes are computed per cycle
            (one shortest-path tree over the whole plant each, a few ms on a plant of 25 000
            cells); a waiting AGV beyond that keeps the one it has (an AGV with none first,
            then the oldest). 0: no limit. A tree whose inputs have not changed (its goal, its
            cell and the cells of the AGVs that stand still) is reused without counting.
            Without a limit a fleet of a thousand that stands still (every AGV waiting)
            costs seconds per cycle, and standing makes the plans late: it never drives again.
    """

    neighbours: bool = True
    escapes: bool = True
    escape_limit: int = 12
    penalised: bool = True
    penalty_cells: float = 20.0
    stuck_steps: int = 2
    memory_steps: int = 10
    livelock_steps: int = 0
    move_aside: bool = True
    parked_priority: float = 0.5
    wait_gain: float = 0.05
    wait_cap: int = 400
    tie_break: float = 0.01
    priority_by: str = "age"
    yield_parked: bool = True
    rerank_steps: int = 50
    returning_parked_priority: bool = True
    keep_pusher_steps: int = 30
    maneuver_after_steps: int = 120
    maneuver_radius: int = 6
    maneuver_max_agents: int = 24
    maneuver_tries: int = 30
    penalised_per_cycle: int = 32

    def __post_init__(self):
        for name in ("penalty_cells", "parked_priority", "wait_gain", "tie_break"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        for name in ("stuck_steps", "wait_cap", "escape_limit", "memory_steps", "rerank_steps",
                     "livelock_steps", "keep_pusher_steps", "maneuver_after_steps",
                     "maneuver_radius", "maneuver_max_agents", "maneuver_tries",
                     "penalised_per_cycle"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
        if self.priority_by not in ("wait", "age"):
            raise ValueError(f"priority_by must be 'wait' or 'age', got {self.priority_by!r}")
        if self.tie_break >= 0.5:
            raise ValueError(f"tie_break must be < 0.5 (a small spread), got {self.tie_break}")

    def priority(self, waited_steps: int, rank: float) -> float:
        """Weight factor of an AGV with a task: ``rank`` in [0, 1) orders ties."""
        return 1.0 + self.wait_gain * min(waited_steps, self.wait_cap) + self.tie_break * rank


class DetourSearch:
    """Cell-level shortest paths to goals and alternative paths around blocked cells.

    Per goal cell one shortest-path tree over the directed one-cell moves (cached), so the
    distance to the goal of every cell is one array lookup.
    """

    def __init__(self, cells: CellGraph):
        from scipy.sparse import csr_matrix

        self.cells = cells
        n = cells.num_cells
        moves = np.array(sorted(cells.directed_moves), dtype=np.int64).reshape(-1, 2)
        self._u, self._v = moves[:, 0], moves[:, 1]
        self._fwd = csr_matrix((np.ones(len(moves)), (self._u, self._v)), shape=(n, n))
        self._fwd.sort_indices()
        self._rev = self._fwd.T.tocsr()
        self._rev.sort_indices()
        # row of each entry of the reversed graph: the cell a move enters
        self._rev_rows = np.repeat(np.arange(n), np.diff(self._rev.indptr))
        # goal -> tree, the least recently used first; at most TREE_CACHE_MB of them
        self._trees: OrderedDict[CellId, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._tree_limit = max(8, int(TREE_CACHE_MB * 2**20 // (16 * max(1, n))))

    def keep_at_least(self, trees: int) -> None:
        """Keep at least this many goal trees (the fleet's goals of a cycle: fewer, and
        every cycle would compute them all again)."""
        self._tree_limit = max(self._tree_limit, int(trees))

    def successors(self, c: CellId) -> np.ndarray:
        """Cells one legal move from ``c``."""
        f = self._fwd
        return f.indices[f.indptr[c] : f.indptr[c + 1]]

    def tree(self, goal: CellId) -> tuple[np.ndarray, np.ndarray]:
        """(distance to ``goal`` in cells (inf where unreachable), next cell toward it)."""
        hit = self._trees.get(goal)
        if hit is None:
            from scipy.sparse.csgraph import dijkstra

            dist, pred = dijkstra(self._rev, indices=goal, return_predecessors=True,
                                  unweighted=True)
            hit = (dist, pred.astype(np.int64))
            self._trees[goal] = hit
            while len(self._trees) > self._tree_limit:  # a goal not asked for longest
                self._trees.popitem(last=False)
        else:
            self._trees.move_to_end(goal)
        return hit

    def distance(self, c: CellId, goal: CellId) -> float:
        return float(self.tree(goal)[0][c])

    def shortest(self, c: CellId, goal: CellId, limit: int | None = None) -> tuple[CellId, ...]:
        """Cells of a shortest path from ``c`` to ``goal`` (at most ``limit`` cells).

        Raises:
            ValueError: ``goal`` cannot be reached from ``c``.
        """
        dist, nxt = self.tree(goal)
        if not np.isfinite(dist[c]):
            raise ValueError(f"cell {goal} cannot be reached from cell {c}")
        return _walk(nxt, int(c), int(goal), limit)

    def gains(self, path, goal: CellId, dist: np.ndarray | None = None) -> tuple[float, ...]:
        """Remaining distance saved after k cells of ``path``, k = 0..len−1 (distance to
        ``goal``, or the field ``dist``, e.g. a penalised one)."""
        if dist is None:
            dist = self.tree(goal)[0]
        d = dist[np.asarray(path, dtype=np.int64)]
        return tuple(float(x) for x in d[0] - d)

    def penalised_tree(self, goal: CellId, blocked: np.ndarray, penalty_cells: float
                       ) -> tuple[np.ndarray, np.ndarray]:
        """(distance to ``goal``, next cell toward it) when entering a ``blocked`` cell (bool
        mask) costs ``penalty_cells`` more."""
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra

        r = self._rev  # edge v -> u of the reversed graph is the move u -> v
        g = csr_matrix((1.0 + penalty_cells * blocked[self._rev_rows], r.indices, r.indptr),
                       shape=r.shape, copy=False)
        dist, pred = dijkstra(g, indices=goal, return_predecessors=True)
        return dist, pred.astype(np.int64)

    def around(self, c: CellId, goal: CellId, tree: tuple[np.ndarray, np.ndarray]
               ) -> tuple[CellId, ...] | None:
        """The path from ``c`` to ``goal`` along a (penalised) tree; None if unreachable."""
        dist, nxt = tree
        if not np.isfinite(dist[c]):
            return None
        return _walk(nxt, int(c), int(goal), None)

    def escapes(self, c: CellId, goal: CellId, depth: int, limit: int
                ) -> list[tuple[CellId, ...]]:
        """Paths from ``c`` to each leaf of its breadth-first tree of depth ``depth`` (cells
        reachable in that many moves), deepest first, then on to ``goal`` by a shortest path."""
        dist = self.tree(goal)[0]
        parent = {int(c): -1}
        level = {int(c): 0}
        frontier = [int(c)]
        for d in range(1, depth + 1):
            nxt = []
            for u in frontier:
                for v in self.successors(u):
                    v = int(v)
                    if v not in parent:
                        parent[v], level[v] = u, d
                        nxt.append(v)
            frontier = nxt
        inner = set(parent.values())
        leaves = [v for v in parent if v not in inner and v != c and np.isfinite(dist[v])]
        leaves.sort(key=lambda v: (-level[v], -dist[v], v))
        out = []
        for leaf in leaves[:limit]:
            back = [leaf]
            while back[-1] != c:
                back.append(parent[back[-1]])
            out.append((*reversed(back), *self.shortest(leaf, goal)[1:]))
        return out

    def alternatives(self, c: CellId, goal: CellId, primary_next: CellId | None,
                     policy: DetourPolicy, penalised: tuple | None,
                     depth: int = 0) -> list[tuple[CellId, ...]]:
        """Detours for an AGV at ``c`` heading to ``goal`` (full paths, each from ``c``).

        ``primary_next`` is the next cell of the AGV's own path (not repeated as a detour);
        ``penalised`` (a :meth:`penalised_tree` to the goal) marks the AGV as waiting: it asks
        for the penalised re-route and, with ``depth`` (the horizon in steps), the escapes.
        """
        out: list[tuple[CellId, ...]] = []
        dist = self.tree(goal)[0]
        if policy.neighbours:
            for n in self.successors(c):
                n = int(n)
                if n != primary_next and np.isfinite(dist[n]):
                    out.append((int(c), *self.shortest(n, goal)))
        if penalised is not None and policy.penalised:
            p = self.around(c, goal, penalised)
            if p is not None and len(p) > 1 and p[1] != primary_next and p not in out:
                # A re-route that leaves by the same first cell as a neighbour detour
                # replaces it (it is the better way on from there).
                out = [q for q in out if q[1] != p[1]]
                out.append(p)
            elif p is not None and len(p) > 1 and p[1] == primary_next:
                out.append(p)
        if penalised is not None and policy.escapes and depth > 0:
            out.extend(p for p in self.escapes(c, goal, depth, policy.escape_limit)
                       if p not in out)
        return out

    def aside(self, c: CellId) -> list[tuple[CellId, ...]]:
        """Move-aside paths for an AGV parked at ``c``: to a neighbour and back."""
        return [(int(c), int(n), int(c)) for n in self.successors(c)
                if (int(n), int(c)) in self.cells.directed_moves]


def _walk(nxt: np.ndarray, c: int, goal: int, limit: int | None) -> tuple[int, ...]:
    """The cells from ``c`` along the tree's next cells ``nxt`` to ``goal`` (at most
    ``limit``). A memoryview hands out plain ints: a third of the time of ``int(nxt[x])``
    (every AGV's detours walk their trees every cycle)."""
    step = memoryview(nxt)
    out = [c]
    if limit is None:
        while c != goal:
            c = step[c]
            out.append(c)
    else:
        while c != goal and len(out) < limit:
            c = step[c]
            out.append(c)
    return tuple(out)


def waits_for(cells_now: np.ndarray, paths: list, waiting: np.ndarray,
              near: tuple[np.ndarray, np.ndarray] | None = None,
              parked: np.ndarray | None = None) -> np.ndarray:
    """The wait-for graph as an array: ``blocker[i]`` is the first other AGV in the way of
    AGV i's path ahead, for the waiting AGVs (``waiting[i]``), else −1. In the way: its cell
    lies on the path or, with ``near`` (CSR per cell: the cells whose centres are closer than
    the safety distance, :class:`~agv_fleet_manager.core.clearance.PlaneConflicts`) for the
    ``parked`` AGVs, closer to a cell of the path than the safety distance (an AGV parked
    beside an aisle blocks it as much as one in it; one that waits beside it is left to the
    route problem).

    ``cells_now[i]`` is AGV i's cell, ``paths[i]`` its cells ahead (``paths[i][0]`` its cell).
    One dict lookup per path cell (and near cell); no comparison of all pairs.
    """
    at = {int(c): i for i, c in enumerate(cells_now)}
    out = np.full(len(cells_now), -1, dtype=np.int64)
    for i in np.flatnonzero(waiting):
        mine = int(cells_now[i])
        for c in paths[i][1:]:
            c = int(c)
            j = at.get(c)
            if j is None and near is not None:  # nearest along the path first: on it
                ptr, idx = near
                for n in idx[ptr[c]:ptr[c + 1]]:
                    k = at.get(int(n))
                    if (k is not None and k != i and int(n) != mine
                            and (parked is None or parked[k])):
                        j = k
                        break
            if j is not None and j != i:
                out[i] = j
                break
    return out


def standoffs(blocker: np.ndarray, priority: np.ndarray, parked: np.ndarray,
              yield_parked: bool = True, keep: set | None = None) -> list[tuple[int, int]]:
    """Who gives way to whom: ``(yielder, winner)`` pairs from the wait-for graph.

    * a parked AGV that a waiting AGV runs into gives way to it, unless ``(waiting, parked)``
      is in ``keep`` (the parked one once made the waiting one leave its goal: pushing it
      out in turn is how two AGVs whose goals share a one-lane aisle push each other out of
      it for ever, one from each end);
    * in a cycle of waits (a head-on pair is a cycle of two) the member of lowest priority
      gives way to the one waiting for it.
    Every AGV yields at most once.
    """
    n = len(blocker)
    out: list[tuple[int, int]] = []
    taken = np.zeros(n, dtype=bool)
    keep = keep or set()
    for i in np.flatnonzero(blocker >= 0):
        j = int(blocker[i])
        if yield_parked and parked[j] and not taken[j] and (int(i), j) not in keep:
            taken[j] = True
            out.append((j, int(i)))
    state = np.zeros(n, dtype=np.int8)  # 0 new, 1 on the current walk, 2 done
    for s in range(n):
        walk = []
        v = s
        while v >= 0 and state[v] == 0:
            state[v] = 1
            walk.append(v)
            v = int(blocker[v])
        if v >= 0 and state[v] == 1:  # closed a cycle: walk[k:] from v
            cyc = walk[walk.index(v):]
            y = min(cyc, key=lambda a: (priority[a], a))
            pred = cyc[cyc.index(y) - 1]  # waits for y
            if not taken[y]:
                taken[y] = True
                out.append((int(y), int(pred)))
        for w in walk:
            state[w] = 2
    return out


def refuge_path(planner: DetourSearch, c: CellId, avoid: np.ndarray, impassable: np.ndarray,
                ok=None, max_depth: int = 200, max_checks: int = 64
                ) -> tuple[CellId, ...] | None:
    """Shortest path from ``c`` to the nearest cell not in ``avoid`` (bool mask), moving only
    through cells not ``impassable``; None if there is none within ``max_depth`` moves.

    ``ok(cell)``, if given, must also hold for the refuge (for instance: the way home from
    there does not cross the other AGV's goal); after ``max_checks`` refused cells the
    nearest cell not in ``avoid`` is taken."""
    parent = {int(c): -1}
    frontier = [int(c)]
    first = None
    checks = 0

    def path_to(v):
        back = [v]
        while back[-1] != c:
            back.append(parent[back[-1]])
        return tuple(reversed(back))

    for _ in range(max_depth):
        nxt = []
        for u in frontier:
            for v in planner.successors(u):
                v = int(v)
                if v in parent or impassable[v]:
                    continue
                parent[v] = u
                nxt.append(v)
                if avoid[v]:
                    continue
                if first is None:
                    first = v
                if ok is None or ok(v):
                    return path_to(v)
                checks += 1
                if checks >= max_checks:
                    return path_to(first)
        if not nxt:
            break
        frontier = nxt
    return path_to(first) if first is not None else None
