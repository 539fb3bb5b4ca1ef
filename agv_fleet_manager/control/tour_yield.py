"""Tour yields: a looping station tour gets out of the way of AGVs that wait for a run of
blocks (:mod:`.blocks`), where the block rule alone would keep them waiting for good.

The block rule grants a run of blocks whole and holds the grant until the AGV has left the
run; the coordination rules (:mod:`.coordination`) never re-route a loop. On station tours
two situations are then deadlocks, and both end the same way: the tour that is in the way
leaves by another way out, drives round, and rejoins its tour at the station it was heading
for, entering the run again through a mouth, where it asks like any AGV (after the older
requests of those that waited: :class:`.blocks.BlockTable` serves the oldest first).

* **A tour that stays.** A tour whose stations are at the ends of a corridor of blocks (a
  run) shuttles between them inside it and never leaves it: the AGVs waiting at the run's
  mouths wait for good (soak seed 173879092, grid3x3: agv01's tour g0_0 <-> g0_2 held the
  run aisle g0_0..g0_1 + aisle g0_1..g0_2 while agv00 and agv02 waited at g0_0's mouth).
  A holder whose route does not leave its run within a lap, while another tour waits for a
  block of the run, *yields*: at the nearest exit ahead (a plant node with a lane out of the
  run that is no block), it leaves. It gives nothing up that it needs: the cells up to the
  exit are those of its route, and the run's blocks stay granted until it is out.
* **A waiter in the way.** A tour that waits for a run past its stop line (a motion fault
  drove it there, or its grant was taken back while it stood on the branch node between two
  blocks of its run) stands where a holder of the run must come out, and neither can move
  (soak seed 642313784, grid4x3: agv03, 0.5 m before g1_1, where agv04, holding aisle
  g0_1..g1_1, was to turn back at its station; soak seed 173879092: agv01 on g0_1 after
  agv02 was found in aisle g0_0..g0_1). The waiter yields: it drives on through the branch
  node into a way out that no other AGV holds; a block on that way is asked for as usual
  (the table still decides who enters it: nothing here grants anything).

What is never done: a fixed loop route (the plant's) is not changed; a route is changed
only beyond every cell the AGV may already have been commanded (its allowed cells of this
cycle's and the last cycle's allocation, at most a horizon: the plan in force agrees with
the new route); no station of the tour is skipped (it rejoins at the first one after the
exit); and an AGV does not yield again for ``cooldown_cycles`` (nor looks for a way out
again for as long when it found none: a run with no exit but its mouths).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from ..core.cells import CellGraph, CellId
from ..core.routes import NoRouteError, RouteDatabase
from ..core.types import AgvSnapshot, PlanningConfig
from .block_view import route_offset
from .blocks import BlockAllocation, BlockTable
from .vehicle import Vehicle

YieldKind = Literal["stays", "in_the_way"]


@dataclass(frozen=True)
class TourShape:
    """A tour AGV's route with its station stops: ``path`` and ``loop_start`` as the
    :class:`~.vehicle.Vehicle` has them; ``stops`` the indices of station stops (in the
    loop part one lap's, from ``loop_start``). A re-route must know them: rejoining the
    tour past a stop would skip a station."""

    path: tuple[CellId, ...]
    loop_start: int
    stops: frozenset[int]

    @property
    def lap(self) -> int:
        return len(self.path) - self.loop_start

    def _fold(self, i: int) -> int:
        return i if i < self.loop_start else self.loop_start + (i - self.loop_start) % self.lap

    def cell_at(self, i: int) -> CellId:
        return self.path[self._fold(i)]

    def is_stop(self, i: int) -> bool:
        return self._fold(i) in self.stops

    def next_stop(self, i: int) -> int | None:
        """The first stop after index ``i``."""
        for k in range(i + 1, max(i, self.loop_start) + self.lap + 1):
            if self.is_stop(k):
                return k
        return None


def tour_shape(v: Vehicle, cells: CellGraph, routes: RouteDatabase) -> TourShape | None:
    """The shape of ``v``'s route as the tracker builds a looping station tour (the way to
    the first station, then the legs between stations by their shortest paths), or None when
    ``v`` is on no such tour or its route is not built that way."""
    task = v.task
    if (task is None or not task.stations or not task.loop or v.path is None
            or v.loop_start is None):
        return None
    try:
        nodes = [cells.plant.stations[s] for s in task.stations]
        tour = [cells.node_cell[nodes[0]]]
        stops = [0]
        for a, b in zip(nodes, nodes[1:] + nodes[:1]):
            tour.extend(routes.shortest(a, b)[1:])
            stops.append(len(tour) - 1)
    except (KeyError, NoRouteError):
        return None
    tour.pop()  # back at the first station: the loop repeats from there
    stops.pop()
    if tuple(v.path[v.loop_start:]) != tuple(tour):
        return None
    return TourShape(v.path, v.loop_start, frozenset(v.loop_start + s for s in stops))


@dataclass(frozen=True)
class TourYield:
    """One AGV's way out (:class:`TourYields`).

    Attributes:
        agv_id: the AGV that yields.
        kind: ``stays`` (it holds a run it does not leave) or ``in_the_way`` (it waits past
            the stop line where a holder must come out).
        waiters: the AGVs it gets out of the way of.
        exit_node: the plant node where it leaves its route.
        via: the plant nodes of its way out after ``exit_node``.
        rejoin: the station node where it is back on its tour.
        path, loop_start, index, stops: its new route (``Vehicle.follow``) and its stops.
        reason: in words.
    """

    agv_id: str
    kind: YieldKind
    waiters: tuple[str, ...]
    exit_node: str
    via: tuple[str, ...]
    rejoin: str
    path: tuple[CellId, ...]
    loop_start: int
    index: int
    stops: frozenset[int]
    reason: str


class _Runs(dict):
    """Each AGV's runs of blocks along its path as the table groups them, worked out when
    first asked for (a fleet of a thousand has few waiters)."""

    def __init__(self, table: BlockTable, paths: Mapping[str, Sequence[CellId]]):
        super().__init__()
        self.table, self.paths = table, paths

    def __missing__(self, agv_id: str):
        runs = self[agv_id] = self.table.runs(self.paths[agv_id])
        return runs


class TourYields:
    """Decides, each cycle after the block table's update, which station tours yield, and
    re-routes them (module docstring).

    Args:
        cells, routes: the plant's cells and route database (the tracker's).
        table: the fleet manager's block table.
        config: gives the horizon (at most that many cells of a route may be commanded).
        exit_hops: lanes of a way out tried from the exit node before the shortest way back
            to the tour (1: straight back, which may turn round at once; more: round a
            block).
        cooldown_cycles: cycles after a yield before the same AGV yields again.
    """

    def __init__(self, cells: CellGraph, routes: RouteDatabase, table: BlockTable,
                 config: PlanningConfig, exit_hops: int = 3, cooldown_cycles: int = 10):
        if exit_hops < 1 or cooldown_cycles < 0:
            raise ValueError(f"exit_hops must be >= 1 and cooldown_cycles >= 0, got "
                             f"{exit_hops!r} and {cooldown_cycles!r}")
        self.cells, self.routes, self.table = cells, routes, table
        self.horizon = config.horizon_steps
        self.exit_hops, self.cooldown = exit_hops, cooldown_cycles
        self._node_of = {c: n for n, c in cells.node_cell.items()}
        self._shapes: dict[str, TourShape] = {}
        self._allowed_before: dict[str, int] = {}
        self._yielded: dict[str, int] = {}  # AGV -> cycle of its last yield, or of its
        # last search for a way out that found none

    # -- deciding ------------------------------------------------------------------------

    def decide(self, vehicles: Mapping[str, Vehicle], entries: Sequence[AgvSnapshot],
               seen: Sequence[AgvSnapshot], alloc: BlockAllocation,
               ruled: frozenset[str] | set[str]) -> list[TourYield]:
        """This cycle's yields (no vehicle is changed; :meth:`apply` re-routes them).

        Args:
            vehicles: the fleet manager's vehicles by id.
            entries: the snapshot's entries the cycle plans from (where each AGV is planned).
            seen: the same AGVs as the block table saw them (:func:`.block_view.block_view`).
            alloc: the table's allocation of this cycle.
            ruled: the AGVs the block rule binds (the others' waits are not kept).
        """
        before, self._allowed_before = self._allowed_before, dict(alloc.allowed_cells)
        if not alloc.waits:
            return []
        paths = {s.agv_id: s.path_ahead for s in seen}
        runs = _Runs(self.table, paths)  # (only those of waiters and their holders)
        wanted: dict[str, tuple[YieldKind, list[str]]] = {}
        for w_id, wait in alloc.waits.items():
            if w_id not in ruled or wait.kind not in ("busy", "yield", "conflict"):
                continue
            in_way_of = sorted({h for b in wait.block_ids for h in alloc.holders.get(b, ())
                                if h != w_id})
            for h in in_way_of:
                if h in ruled and self._stays(vehicles.get(h), paths[h], runs[h]):
                    wanted.setdefault(h, ("stays", []))[1].append(w_id)
            if self._in_the_way(w_id, wait.block_ids, paths, runs, in_way_of):
                wanted.setdefault(w_id, ("in_the_way", []))[1].extend(in_way_of)
        by_id = {e.agv_id: e for e in entries}
        out = []
        for aid in sorted(wanted):
            kind, waiters = wanted[aid]
            v, entry = vehicles.get(aid), by_id.get(aid)
            if (v is None or entry is None or not entry.active
                    or alloc.cycle - self._yielded.get(aid, -10**9) < self.cooldown):
                continue
            allowed = max(alloc.allowed_cells.get(aid, 1), before.get(aid, self.horizon + 1))
            if kind == "stays":
                ok_before, ok_after = frozenset(alloc.held.get(aid, ())), frozenset()
            else:
                ok_before = frozenset()
                ok_after = frozenset(b for b in range(len(self.table.blocks))
                                     if set(alloc.holders.get(b, ())) <= {aid})
            y = self._way_out(v, entry, kind, tuple(dict.fromkeys(waiters)), allowed,
                              ok_before, ok_after)
            if y is not None:
                out.append(y)
            else:  # no way out now (none within a lap, or none free): look again later
                self._yielded[aid] = alloc.cycle
        return out

    def _stays(self, v: Vehicle | None, path: Sequence[CellId], runs) -> bool:
        """``v`` is on a station tour and its route, seen a lap ahead, does not leave the run
        it is in (block_view shows a run's end: ``tail_cells`` outside every block)."""
        shape = self._shape(v) if v is not None else None
        if shape is None or not runs or len(runs) > 1 or len(path) < shape.lap:
            return False
        return len(path) - 1 - runs[0][-1].last < self.table.tail_cells

    def _in_the_way(self, w_id: str, block_ids, paths, runs, holders: Sequence[str]) -> bool:
        """``w_id`` waits past its stop line for ``block_ids``, within the separation of the
        way of one of their ``holders`` through its run and out of it."""
        mine = runs[w_id]
        if not mine or mine[0][0].first == 0:
            return False
        firsts = [vis.first for vis in mine[0] if vis.block_id in block_ids]
        if not firsts or min(firsts) - 1 - self.table.stop >= 0:
            return False
        c = paths[w_id][0]
        near = set(int(x) for x in self.table.near(c)) | {c}
        for h in holders:
            hp, hr = paths[h], runs[h]
            end = min(len(hp), (hr[0][-1].last if hr else 0) + 1 + self.table.sep + 1)
            if any(x in near for x in hp[:end]):
                return True
        return False

    def _shape(self, v: Vehicle) -> TourShape | None:
        rec = self._shapes.get(v.agv_id)
        if rec is not None and (rec.path is v.path or rec.path == v.path) \
                and rec.loop_start == v.loop_start:
            return rec
        rec = tour_shape(v, self.cells, self.routes)
        if rec is None:
            self._shapes.pop(v.agv_id, None)
        else:
            self._shapes[v.agv_id] = rec
        return rec

    # -- the way out ---------------------------------------------------------------------

    def _way_out(self, v: Vehicle, entry: AgvSnapshot, kind: YieldKind,
                 waiters: tuple[str, ...], allowed: int, ok_before: frozenset,
                 ok_after: frozenset) -> TourYield | None:
        """The nearest exit ahead on ``v``'s route, within a lap, and the shortest way out of
        it that the run rule accepts (:meth:`_leaves`), or None."""
        shape = self._shape(v)
        j = route_offset(v, entry.path_ahead) if shape is not None else None
        if j is None:
            return None
        first = j + min(self.horizon, allowed - 1) + (1 if allowed > 1 else 0)
        start = v.index - 1 if v.index > 0 else v.index
        g = self.cells.plant.graph
        block_of = self.table.map.block_of
        p0 = v.index - start + j  # where it is planned, in the new path
        gap = self.table.run_gap_cells + 2
        pre: list[CellId] = [shape.cell_at(k) for k in range(start, v.index + first)]
        for e in range(first, first + shape.lap + 1):
            i = v.index + e
            c = shape.cell_at(i)
            pre.append(c)  # its route up to and with the exit node
            node = self._node_of.get(c)
            s_i = shape.next_stop(i)
            if node is None or block_of[c] >= 0 or s_i is None:
                continue
            nxt = shape.cell_at(i + 1)
            rejoin = self._node_of[shape.cell_at(s_i)]
            n_idx = len(pre) - 1 - p0
            best = None
            for hops in self._hops(g, node):
                lane = self.cells.lane_cells[(hops[0], hops[1])]
                if lane[1] == nxt:
                    continue  # that is its route
                out = list(self.cells.path_cells(hops)[1:])
                if kind == "stays" and any(block_of[x] >= 0 for x in out):
                    continue  # leaves by lanes that are no block (nothing to ask for)
                try:
                    back = self.routes.shortest(hops[-1], rejoin)
                except NoRouteError:
                    continue
                det = (out + list(back[1:]))[:-1]
                if best is not None and len(det) >= len(best[1]):
                    continue
                x_idx = n_idx + len(out)
                # (a run that begins by x_idx and merges with a later visit shows in gap cells)
                window = (pre + det + [shape.cell_at(s_i + m) for m in range(gap)])[
                    p0 : p0 + x_idx + gap]
                if self._leaves(window, n_idx, x_idx, kind, ok_before, ok_after):
                    best = (hops, det)
            if best is None:
                continue
            hops, det = best
            path = pre + det + [shape.cell_at(s_i + m) for m in range(shape.lap)]
            loop_start = len(pre) + len(det)
            stops = frozenset({k - start for k in range(start, i + 1) if shape.is_stop(k)}
                              | {loop_start + m for m in range(shape.lap)
                                 if shape.is_stop(s_i + m)})
            why = ("its tour does not leave the run it holds" if kind == "stays" else
                   "it waits past its stop line where they must come out")
            reason = (f"{v.agv_id} gives way to {', '.join(waiters)}: {why}; it leaves its "
                      f"route at {node} by {' -> '.join(map(str, hops))} and rejoins its tour "
                      f"at {rejoin}")
            return TourYield(v.agv_id, kind, waiters, str(node), tuple(map(str, hops[1:])),
                             str(rejoin), tuple(path), loop_start, v.index - start, stops,
                             reason)
        return None

    def _hops(self, g, node) -> list[tuple]:
        """Ways out of ``node``: 1 to ``exit_hops`` lanes, never straight back."""
        out: list[tuple] = []
        level = [(node,)]
        for _ in range(self.exit_hops):
            nxt = []
            for seq in level:
                for u in g.successors(seq[-1]):
                    if len(seq) > 1 and u == seq[-2]:
                        continue
                    nxt.append(seq + (u,))
            out.extend(nxt)
            level = nxt
        return out

    def _leaves(self, path: Sequence[CellId], n_idx: int, x_idx: int, kind: YieldKind,
                ok_before: frozenset, ok_after: frozenset) -> bool:
        """``path`` (from where the AGV is planned) leaves at the exit node (index
        ``n_idx``) by a way out that ends at ``x_idx``: every run of blocks that begins by
        then ends before ``x_idx``; those that begin by the exit node are of ``ok_before``
        (the run it holds) and end before it; the others of ``ok_after``."""
        for run in self.table.runs(path):
            if run[0].first > x_idx:
                break
            ids = {vis.block_id for vis in run}
            if run[0].first <= n_idx:
                if not ids <= ok_before or run[-1].last >= n_idx:
                    return False
            elif not ids <= ok_after or run[-1].last >= x_idx:
                return False
        return True

    # -- applying ------------------------------------------------------------------------

    def apply(self, vehicles: Mapping[str, Vehicle], yields: Sequence[TourYield],
              cycle: int) -> None:
        """Give each yielding AGV its new route (call with the tracker's lock held)."""
        for y in yields:
            v = vehicles[y.agv_id]
            v.follow(y.path, y.loop_start, y.index)
            self._shapes[y.agv_id] = TourShape(v.path, v.loop_start, y.stops)
            self._yielded[y.agv_id] = cycle
