"""Block allocation: an AGV enters a block only when it can also leave it (DESIGN.md §2).

Blocks are the two-way single-lane aisles and dead-end spurs of :mod:`..core.blocks`. Every
cycle :meth:`BlockTable.update` takes each AGV's path ahead and says how many cells of it the
AGV may be offered (:attr:`BlockAllocation.allowed_cells`); the planner then plans only within
that prefix. The rules:

* **Grant.** An AGV outside a block whose path enters it is offered its path only up to the
  block's *stop line*, ``stop_cells`` (default ``min_separation_cells``) before the block's
  entry cell (the branch node), until it is granted the block. Waiting there it leaves the
  branch node free for AGVs coming out of the block. It asks for the grant once the stop line
  is within ``request_cells`` of it (default the horizon: a granted AGV never slows down for
  the block).
* **When.** An aisle is granted when no AGV inside or granted goes the other way (or turns
  back, or is parked in it) and, counting those, it holds no more than its capacity:
  same-direction followers share it. A spur is granted to one AGV at a time: an AGV that
  followed another in would stand between it and the way out (its capacity, how many it
  holds, is not how many can come out again). In both, nothing parked (an inactive AGV, or one
  without a path) may stand within the safety distance of the cells from the AGV to the
  block and on to ``min_separation_cells`` past its exit: the AGV must be able to reach the
  block and to leave it; and another AGV ahead of it on the same way into the block goes
  first. (Otherwise a grant to the one behind, which asked first while the one ahead was
  parked by a fault, holds the block against the one ahead, and the one behind cannot pass
  it: soak seed 813429542, a spur on tour routes.)
* **Runs.** Blocks with no room between them to wait clear of both (less than
  ``BlockTable.run_gap_cells`` from one's last cell to the next one's first) are one *run*,
  granted whole or not at all, so no AGV ever holds one block while waiting for the next.
  A path that turns into a spur off an aisle is one run: aisle, spur, aisle again.
* **Hold.** A grant is held until the AGV has left the block: until the block is no longer in
  the first run of the AGV's path. A grant to an AGV that has not entered yet is dropped if
  its path no longer reaches the block's stop line within ``request_cells`` (re-routed, or no
  path at all). An AGV that goes inactive keeps its grants (it may still be moving on its
  last command; the others wait, and ``waits`` names it).
* **Order.** Requests are served oldest first (the cycle in which the AGV first asked for the
  same blocks), then in the given priority order, then by index in the snapshot. A request
  refused because of the AGVs in the block makes later requests that conflict with it wait
  too, so that a steady stream of followers cannot starve the other direction; except that a
  follower may still join AGVs going its way through an aisle while the oldest such waiter
  has waited fewer than ``patience_cycles`` (default 10, 30 s at the default period):
  platoons pass a 10 m aisle in little more time than one AGV. With ``patience_cycles=0``
  the directions alternate strictly (measured on ``config/plants/two_way_aisle.yaml``, HiGHS,
  1000 s: 56.6 % working with 0, 97.6 % with 10).

**Starting with AGVs already inside (a restart, or the first cycle).** A new table knows of no
grants. Every AGV found inside a block becomes its holder as if granted (listed in
:attr:`BlockAllocation.found_inside`). If those inside cannot all finish (opposite ways in an
aisle, more than its capacity, one going into a spur past one coming out), the block is
reported in :attr:`BlockAllocation.conflicts` and granted to nobody new until enough of them
have left. The same holds when an AGV is found inside a block later (a vehicle that drove
past its stop line on its own: a motion fault, an uncontrolled AGV, one put back by hand).
A grant to an AGV that has not entered its run yet is then taken back
(:attr:`BlockAllocation.withdrawn`): it waits at the stop line like any new request, instead
of following into a block whose holders cannot all finish (soak seed 872745308: an AGV that
ignored its hold drove into a spur granted to another, which then followed it in and met it
head-on there for good). The table never takes back the grant of an AGV inside its run and
never offers an AGV cells of a block it does not hold: it does not make a standoff worse, and
it does not resolve one either (that is the job of a coordinated maneuver).

Paths should reach ``BlockTable.lookahead_cells`` ahead: enough to see a block from where the
AGV asks for it to ``BlockTable.run_gap_cells`` past its exit. A grant whose path
ends before that is given on what the path shows and listed in
:attr:`BlockAllocation.unchecked_exits`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..core.blocks import Block, BlockId, BlockMap, Visit, merge_visits, visit_conflict
from ..core.cells import CellGraph, CellId
from ..core.types import AgvId, AgvSnapshot, FleetSnapshot, PlanningConfig

WaitKind = Literal["busy", "yield", "blocked", "conflict"]


@dataclass(frozen=True)
class BlockWait:
    """Why an AGV that asked for blocks this cycle was refused.

    Attributes:
        agv_id: the AGV.
        block_ids: the blocks it asked for (one run).
        reason: in words, naming the AGVs in the way.
        kind: ``busy`` (AGVs inside or granted go the other way, or it is full), ``yield``
            (an AGV that asked earlier for a conflicting direction goes first), ``blocked``
            (something parked is in the way to it, through or out, or another AGV is ahead
            of it on the way into it), ``conflict`` (the block is in conflict: since a
            restart, or an AGV was found inside without a grant).
        since_cycle: the cycle in which it first asked for these blocks.
    """

    agv_id: AgvId
    block_ids: tuple[BlockId, ...]
    reason: str
    kind: WaitKind
    since_cycle: int


@dataclass(frozen=True)
class BlockConflict:
    """AGVs inside one block that cannot all finish their visits (after a restart)."""

    block_id: BlockId
    name: str
    agv_ids: tuple[AgvId, ...]
    reason: str


@dataclass(frozen=True)
class BlockAllocation:
    """One cycle's decision of :meth:`BlockTable.update`.

    Attributes:
        cycle: the table's cycle counter (1 for its first update).
        allowed_cells: per AGV, how many cells of its path it may use: ``path[:n]``, n >= 1.
        held: per AGV, the blocks it holds after this cycle (granted or found inside).
        holders: per block with holders, the AGVs holding it.
        granted: (AGV, block) granted this cycle.
        released: (AGV, block) released this cycle (left, re-routed, gone from the fleet, or
            withdrawn).
        found_inside: (AGV, block) found inside without a grant and entered as holders.
        waits: AGVs refused this cycle, and why.
        conflicts: blocks whose holders cannot all finish; nobody new is granted them.
        unchecked_exits: AGVs granted this cycle whose path ends before the cells past the
            block's exit could be checked (the path is shorter than ``lookahead_cells``).
        withdrawn: (AGV, block) grants taken back this cycle (also in ``released``) from AGVs
            that had not entered their run yet, because a block of it is in conflict (module
            docstring, Starting with AGVs already inside).
    """

    cycle: int
    allowed_cells: Mapping[AgvId, int]
    held: Mapping[AgvId, tuple[BlockId, ...]]
    holders: Mapping[BlockId, tuple[AgvId, ...]]
    granted: tuple[tuple[AgvId, BlockId], ...]
    released: tuple[tuple[AgvId, BlockId], ...]
    found_inside: tuple[tuple[AgvId, BlockId], ...]
    waits: Mapping[AgvId, BlockWait]
    conflicts: tuple[BlockConflict, ...]
    unchecked_exits: tuple[AgvId, ...]
    withdrawn: tuple[tuple[AgvId, BlockId], ...] = ()

    def prefix(self, agv_id: AgvId, path: Sequence[CellId]) -> tuple[CellId, ...]:
        """The part of ``path`` that ``agv_id`` may be offered."""
        return tuple(path[: self.allowed_cells[agv_id]])


@dataclass
class _View:
    """One AGV as the table sees it this cycle."""

    index: int
    agv_id: AgvId
    path: tuple[CellId, ...]
    parked: bool
    runs: list[list[Visit]]
    first: dict[BlockId, Visit]  # the first run's visits, merged per block

    @property
    def inside(self) -> bool:
        return bool(self.runs) and self.runs[0][0].first == 0


class BlockTable:
    """Grants blocks to AGVs, cycle by cycle (module docstring).

    Args:
        blocks: from :func:`..core.blocks.find_blocks` with ``config.min_separation_cells``.
        cells: the plant's cells.
        config: gives the separation (cells) and the horizon.
        request_cells: how far ahead (cells from the AGV to the stop line) it asks for a
            block; default ``config.horizon_steps``.
        stop_cells: how far (cells) before a block's entry cell its stop line is; default and
            least ``config.min_separation_cells``. A controller that reserves the cells round
            a branch node (the conventional one: its intersection zones) needs the stop line
            outside them: its zone radius in cells + 1.
        patience_cycles: how many cycles a waiter for the other direction lets followers
            join a stream through an aisle (module docstring, Order).

    Raises:
        ValueError: blocks counted with another separation than ``config``'s, a negative
            ``request_cells`` or ``patience_cycles``, or ``stop_cells`` below the separation.
    """

    def __init__(self, blocks: Sequence[Block], cells: CellGraph, config: PlanningConfig,
                 request_cells: int | None = None, stop_cells: int | None = None,
                 patience_cycles: int = 10):
        self.sep = config.min_separation_cells
        for b in blocks:
            if b.separation_cells != self.sep:
                raise ValueError(
                    f"{b.name}: capacity counted at a separation of {b.separation_cells} "
                    f"cells, but the config's safety distance is {self.sep} cells; call "
                    "find_blocks(cells, config.min_separation_cells)"
                )
        if request_cells is None:
            request_cells = config.horizon_steps
        if isinstance(request_cells, bool) or not isinstance(request_cells, int) \
                or request_cells < 0:
            raise ValueError(f"request_cells must be an integer >= 0, got {request_cells!r}")
        if stop_cells is None:
            stop_cells = self.sep
        if isinstance(stop_cells, bool) or not isinstance(stop_cells, int) \
                or stop_cells < self.sep:
            raise ValueError(
                f"stop_cells must be an integer >= the separation ({self.sep} cells), got "
                f"{stop_cells!r}: a nearer stop line blocks AGVs coming out of the block"
            )
        self.stop = stop_cells
        if isinstance(patience_cycles, bool) or not isinstance(patience_cycles, int) \
                or patience_cycles < 0:
            raise ValueError(f"patience_cycles must be an integer >= 0, got {patience_cycles!r}")
        self.patience = patience_cycles
        self.blocks: tuple[Block, ...] = tuple(blocks)
        self.map = BlockMap(self.blocks, cells.num_cells)
        self.cells = cells
        self.request_cells = request_cells
        self._near = cells.balls(self.sep - 1)  # cells closer than the separation
        self._held: dict[AgvId, set[BlockId]] = {}
        self._asked: dict[AgvId, tuple[frozenset, int]] = {}  # blocks asked for, since cycle
        self.cycle = 0

    @property
    def run_gap_cells(self) -> int:
        """Blocks closer than this along a path (last cell of one to first of the next) are
        one run: there is no place between them to wait clear of both (``sep`` cells past the
        exit node, ``stop_cells`` before the next entry node)."""
        return self.stop + self.sep + 2

    @property
    def lookahead_cells(self) -> int:
        """How many cells of path ahead the table needs to see a block whole, from where the
        AGV asks for it to where the next run could begin (a spur: in and out)."""
        longest = max((2 * len(b.cells) - 1 if b.kind == "spur" else len(b.cells)
                       for b in self.blocks), default=0)
        return self.request_cells + self.stop + 2 + longest + self.run_gap_cells

    @property
    def tail_cells(self) -> int:
        """Cells in a row outside every block after a run that show the run has ended: the
        gap to the next run and the separation past it (:func:`.block_view.block_view`)."""
        return self.run_gap_cells + self.sep + 1

    def held(self, agv_id: AgvId) -> frozenset[BlockId]:
        return frozenset(self._held.get(agv_id, ()))

    def runs(self, path: Sequence[CellId]) -> list[list[Visit]]:
        """The runs of blocks along ``path`` as the table groups them (module docstring,
        Runs): the rules that re-route an AGV judge its new path with the table's eyes."""
        return self._view(0, AgvSnapshot("", tuple(path))).runs

    def near(self, cell: CellId) -> np.ndarray:
        """The cells closer to ``cell`` than the separation."""
        ptr, idx = self._near
        return idx[ptr[cell] : ptr[cell + 1]]

    # -- one cycle ----------------------------------------------------------------------------

    def update(self, agvs: Sequence[AgvSnapshot],
               priority: Sequence[AgvId] = ()) -> BlockAllocation:
        """Decide this cycle's grants and how far each AGV may go.

        Args:
            agvs: every AGV (``snapshot.agvs``): ``path_ahead[0]`` is its cell, the rest its
                planned route from now; an inactive AGV, or one whose path is its cell only,
                is parked (an obstacle that does not move).
            priority: AGV ids, most important first, for requests of the same age; the rest
                follow in snapshot order.

        Returns:
            The allocation; the table keeps the grants for the next cycle.

        Raises:
            ValueError: duplicate AGV ids, or an empty path.
        """
        self.cycle += 1
        views = [self._view(i, a) for i, a in enumerate(agvs)]
        ids = [v.agv_id for v in views]
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise ValueError(f"duplicate AGV id(s) in the block table's input: {dup}")
        released = self._release(views)
        found = self._find_inside(views)
        holders: dict[BlockId, dict[AgvId, Visit]] = {}
        for v in views:
            for b in sorted(self._held[v.agv_id]):
                holders.setdefault(b, {})[v.agv_id] = v.first[b]
        conflicts = self._conflicts(holders)
        withdrawn = self._withdraw(views, holders, conflicts)
        if withdrawn:
            released.extend(withdrawn)
            conflicts = self._conflicts(holders)
        conflicted = {c.block_id: c.reason for c in conflicts}
        granted, waits, unchecked = self._serve(views, holders, conflicted, priority)
        allowed = {v.agv_id: self._allowed(v) for v in views}
        return BlockAllocation(
            cycle=self.cycle,
            allowed_cells=allowed,
            held={v.agv_id: tuple(sorted(self._held[v.agv_id])) for v in views},
            holders={b: tuple(h) for b, h in sorted(holders.items()) if h},
            granted=tuple(granted),
            released=tuple(released),
            found_inside=tuple(found),
            waits=waits,
            conflicts=tuple(conflicts),
            unchecked_exits=tuple(unchecked),
            withdrawn=tuple(withdrawn),
        )

    def _release(self, views: list[_View]) -> list[tuple[AgvId, BlockId]]:
        """Drop the grants of AGVs gone from the fleet; then each AGV's grants of blocks no
        longer in its path's first run, or all of them when it is outside that run and its
        stop line is beyond ``request_cells`` (module docstring, Hold).

        Returns:
            The (AGV, block) grants dropped.
        """
        ids = {v.agv_id for v in views}
        released: list[tuple[AgvId, BlockId]] = []
        for aid in sorted(set(self._held) - ids):  # gone from the fleet
            released.extend((aid, b) for b in sorted(self._held.pop(aid)))
            self._asked.pop(aid, None)
        for v in views:
            held = self._held.setdefault(v.agv_id, set())
            near = v.inside or (bool(v.runs)
                                and v.runs[0][0].first - 1 - self.stop <= self.request_cells)
            for b in sorted(held):
                if b not in v.first or not near:
                    held.discard(b)
                    released.append((v.agv_id, b))
        return released

    def _find_inside(self, views: list[_View]) -> list[tuple[AgvId, BlockId]]:
        """Grant each AGV the block it already stands in (a restart, the first cycle).

        Returns:
            The (AGV, block) grants added.
        """
        found: list[tuple[AgvId, BlockId]] = []
        for v in views:
            if v.inside and v.runs[0][0].block_id not in self._held[v.agv_id]:
                self._held[v.agv_id].add(v.runs[0][0].block_id)
                found.append((v.agv_id, v.runs[0][0].block_id))
        return found

    def _withdraw(self, views: list[_View], holders: dict[BlockId, dict[AgvId, Visit]],
                  conflicts: list[BlockConflict]) -> list[tuple[AgvId, BlockId]]:
        """Take back every grant of each holder of a block in conflict that is not inside its
        run yet (module docstring, Starting with AGVs already inside): it asks again, and waits.

        Returns:
            The (AGV, block) grants taken back; ``holders`` is updated.
        """
        by_id = {v.agv_id: v for v in views}
        out: list[tuple[AgvId, BlockId]] = []
        for c in conflicts:
            for aid in c.agv_ids:
                v = by_id[aid]
                if v.inside or not self._held[aid]:
                    continue
                for b in sorted(self._held[aid]):
                    holders.get(b, {}).pop(aid, None)
                    out.append((aid, b))
                self._held[aid].clear()
        return out

    def _conflicts(self, holders: dict[BlockId, dict[AgvId, Visit]]) -> list[BlockConflict]:
        """Blocks whose holders' visits conflict (too many, or meeting head-on), by block."""
        conflicts = []
        for b in sorted(holders):
            why = visit_conflict(self.blocks[b], holders[b])
            if why is not None:
                conflicts.append(BlockConflict(b, self.blocks[b].name, tuple(holders[b]), why))
        return conflicts

    def _view(self, index: int, a: AgvSnapshot) -> _View:
        path = tuple(int(c) for c in a.path_ahead)
        if not path:
            raise ValueError(f"AGV {a.agv_id!r} has an empty path_ahead")
        parked = (not a.active) or len(path) == 1
        runs: list[list[Visit]] = []
        for vis in self.map.visits(path):
            if runs and vis.first - runs[-1][-1].last < self.run_gap_cells:
                runs[-1].append(vis)
            else:
                runs.append([vis])
        first: dict[BlockId, Visit] = {}
        if runs:
            per: dict[BlockId, list[Visit]] = {}
            for vis in runs[0]:
                per.setdefault(vis.block_id, []).append(vis)
            first = {b: merge_visits(vs) for b, vs in per.items()}
        return _View(index, a.agv_id, path, parked, runs, first)

    def _serve(self, views: list[_View], holders: dict[BlockId, dict[AgvId, Visit]],
               conflicted: dict[BlockId, str], priority: Sequence[AgvId]):
        rank = {aid: k for k, aid in enumerate(priority)}
        blocked_by = np.full(self.cells.num_cells, -1, dtype=np.int64)
        ptr, idx = self._near
        standing = np.full(self.cells.num_cells, -1, dtype=np.int64)
        for v in reversed(views):  # the first (parked) AGV in snapshot order names a cell
            c = v.path[0]
            standing[c] = v.index
            if v.parked:
                blocked_by[idx[ptr[c] : ptr[c + 1]]] = v.index
        requests = []
        for v in views:
            held = self._held[v.agv_id]
            missing = sorted((m for m in v.first.values() if m.block_id not in held),
                             key=lambda m: m.first)
            stop = missing[0].first - 1 - self.stop if missing else 0
            if v.parked or not missing or (not v.inside and stop > self.request_cells):
                self._asked.pop(v.agv_id, None)
                continue
            key = frozenset(m.block_id for m in missing)
            prev = self._asked.get(v.agv_id)
            since = prev[1] if prev is not None and prev[0] == key else self.cycle
            self._asked[v.agv_id] = (key, since)
            requests.append((since, rank.get(v.agv_id, len(rank)), v.index, v, missing, stop))
        requests.sort(key=lambda r: r[:3])
        pending: dict[BlockId, list[tuple[AgvId, Visit, int]]] = {}
        granted: list[tuple[AgvId, BlockId]] = []
        waits: dict[AgvId, BlockWait] = {}
        unchecked: list[AgvId] = []
        for since, _, _, v, missing, stop in requests:
            refusal = self._refusal(v, missing, holders, conflicted, pending, blocked_by,
                                    standing, views)
            if refusal is None:
                for m in missing:
                    self._held[v.agv_id].add(m.block_id)
                    holders.setdefault(m.block_id, {})[v.agv_id] = m
                    granted.append((v.agv_id, m.block_id))
                self._asked.pop(v.agv_id, None)
                if v.runs[0][-1].last + 1 + self.sep >= len(v.path):
                    unchecked.append(v.agv_id)
                continue
            reason, kind = refusal
            if stop < 0 and not v.inside:
                reason += (f"; it is {-stop} cell(s) past the stop line and waits where it is, "
                           "in the way of AGVs coming out")
            bids = tuple(m.block_id for m in missing)
            waits[v.agv_id] = BlockWait(v.agv_id, bids, reason, kind, since)
            if kind in ("busy", "yield"):
                for m in missing:
                    pending.setdefault(m.block_id, []).append((v.agv_id, m, since))
        return granted, waits, unchecked

    def _refusal(self, v: _View, missing: list[Visit],
                 holders: dict[BlockId, dict[AgvId, Visit]], conflicted: dict[BlockId, str],
                 pending: dict[BlockId, list[tuple[AgvId, Visit, int]]],
                 blocked_by: np.ndarray, standing: np.ndarray,
                 views: list[_View]) -> tuple[str, WaitKind] | None:
        """Why ``v`` cannot have the blocks ``missing`` now, or None."""
        for m in missing:
            b = self.blocks[m.block_id]
            if m.block_id in conflicted:
                return (f"{b.name} is in conflict ({conflicted[m.block_id]}): nobody new "
                        "enters until it clears", "conflict")
        for m in missing:
            b = self.blocks[m.block_id]
            inside = dict(holders.get(m.block_id, {}))
            inside[v.agv_id] = m
            why = visit_conflict(b, inside)
            joins = len(inside) > 1 and why is None  # follows AGVs already going its way
            for w, wm, wsince in pending.get(m.block_id, ()):
                if joins and self.cycle - wsince < self.patience:
                    continue
                if visit_conflict(b, {w: wm, v.agv_id: m}) is not None:
                    return (f"gives way to {w}, waiting for {b.name} since cycle {wsince}",
                            "yield")
            if why is not None:
                return f"{b.name} is busy: {why}", "busy"
        lo = missing[0].first
        names = ", ".join(self.blocks[m.block_id].name for m in missing)
        for k in range(1, lo):  # an AGV ahead on the same way into the same block
            who = int(standing[v.path[k]])
            if who < 0 or who == v.index or views[who].parked:  # parked: below
                continue
            w = views[who]
            if any(m.block_id in w.first and w.first[m.block_id].first == m.first - k
                   and w.agv_id not in holders.get(m.block_id, {}) for m in missing):
                return (f"{w.agv_id}, at cell {w.path[0]}, is ahead of it on the way into "
                        f"{names} and goes first", "blocked")
        hi = min(len(v.path) - 1, v.runs[0][-1].last + 1 + self.sep)
        for k in range(1, hi + 1):
            who = int(blocked_by[v.path[k]])
            if who >= 0 and who != v.index:
                way = "to" if k < lo else "through and out of"
                return (f"{views[who].agv_id}, parked at cell {views[who].path[0]}, is within "
                        f"the safety distance of cell {v.path[k]} on the way {way} {names}",
                        "blocked")
        return None

    def _allowed(self, v: _View) -> int:
        """Cells of ``v.path`` it may use: up to the stop line of the first visit it does not
        hold (every run after the first is not held yet)."""
        held = self._held[v.agv_id]
        for ri, run in enumerate(v.runs):
            for vis in run:
                if ri > 0 or vis.block_id not in held:
                    return max(1, vis.first - self.stop)
        return len(v.path)

    # -- applying it --------------------------------------------------------------------------

    def restrict(self, snapshot: FleetSnapshot, allocation: BlockAllocation) -> FleetSnapshot:
        """``snapshot`` with each AGV's path cut to its allowed prefix. Detours (if any) are
        cut at the stop line of the first block they enter from outside, and to the AGV's
        cell if they leave a block it is inside in another direction than its path."""
        agvs = []
        for a in snapshot.agvs:
            n = allocation.allowed_cells.get(a.agv_id, len(a.path_ahead))
            path = tuple(a.path_ahead[:n])
            detours = tuple(self._cut_detour(a, d) for d in a.detours)
            agvs.append(AgvSnapshot(a.agv_id, path, a.active, a.priority, detours,
                                    a.path_gains))
        return FleetSnapshot(tuple(agvs), snapshot.time_s, snapshot.cycle)

    def _cut_detour(self, a: AgvSnapshot, detour: Sequence[CellId]) -> tuple[CellId, ...]:
        mine = self.map.visits(a.path_ahead)
        for vis in self.map.visits(detour):
            if vis.first > 0:
                return tuple(detour[: max(1, vis.first - self.stop)])
            if not mine or mine[0].first != 0 or mine[0].direction != vis.direction:
                return tuple(detour[:1])
        return tuple(detour)
