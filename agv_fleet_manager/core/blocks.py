"""Blocks: lane segments on which two AGVs cannot pass each other (DESIGN.md §2).

Industrial fleet managers call them blocks or mutex groups: a resource that an AGV enters only
when it can also leave it. A receding horizon of a few seconds cannot see a head-on meeting in
a 10 m single-lane aisle coming; the block rule (``control/blocks.py``) sees it.

What is a block, on the cell graph of :class:`~.cells.CellGraph`:

* **aisle**: a maximal chain of two-way, single-lane cells between two places where AGVs can
  pass or branch. The chain runs through plant nodes with exactly two physical lanes, both
  two-way; it ends at a **branch node**: a node with three or more physical lanes, or a node
  where the two-way chain meets a one-way lane. A chain that closes on itself with no branch
  at all is a **ring** (``Block.ring``; no entries).
* **spur**: a two-way chain with a dead end (a node with one physical lane), entered and left
  by the same lane. Its cells include the dead-end node (usually a station). A two-way
  corridor with dead ends at both ends is a closed spur: no entries, nothing gets in or out.

**The branch node belongs to no block.** AGVs can pass each other there (that is what makes it
a branch), and two blocks that meet at one node stay two blocks; the node's cell is the block's
*entry cell* at that end (``Block.entries``). An AGV that waits for a block waits
``min_separation_cells`` before the entry cell (``control/blocks.py``), so that AGVs coming
out of the block can pass through the branch node.

One-way lanes are never blocks: all AGVs on them go the same way and car-following handles
them. A two-way lane of a single cell length between two branch nodes has no cell inside, so
it is no block either; :func:`check_blocks` warns when routes drive it both ways.

Positions along a block count cells from ``cells[0]``; a spur's ``cells[0]`` is at its mouth
and ``cells[-1]`` is the dead end. An AGV's *visit* of a block is a maximal run of consecutive
cells of its path inside the block; its direction is ``forward`` (towards ``cells[-1]``),
``backward``, ``turn`` (both: into a spur and out again, or a U-turn at a node inside an aisle)
or ``still`` (its path does not move: parked inside).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .cells import CellGraph, CellId
from .plant import NodeId, Plant
from .types import AgvId, PlanningConfig

BlockId = int
BlockKind = Literal["aisle", "spur"]
Direction = Literal["forward", "backward", "turn", "still"]
Level = Literal["error", "warning"]


@dataclass(frozen=True)
class Block:
    """A lane segment that AGVs cannot pass each other on.

    Attributes:
        block_id: index of the block in :func:`find_blocks`' list.
        name: for messages, e.g. ``"aisle a..b"``, ``"spur n1..s1"`` (entry node .. far end).
        kind: ``"aisle"`` or ``"spur"`` (module docstring).
        cells: the block's cells in order along the lane, from end 0 to end 1; a spur runs
            from its mouth to the dead end (included).
        entries: the cell just outside end 0 and end 1 (a branch node's cell) from which an
            AGV enters; None where that end is closed (a spur's dead end, a ring, a closed
            spur). Both may be the same cell (a loop of two-way lanes hung on one node).
        entry_nodes: the plant nodes of ``entries``.
        nodes: plant nodes whose cells are in the block, in order (pass-through nodes of an
            aisle; a spur's inner nodes and its dead end).
        lanes: physical lanes the block covers, in order along it, each as (from, to) with
            the block's orientation.
        capacity: how many AGVs it holds at once at the safety separation: AGVs
            ``separation_cells`` apart along it, ``(len(cells) - 1) // separation + 1``
            (a ring: ``len(cells) // separation``).
        separation_cells: the separation (cells) the capacity was counted with.
        ring: True for a two-way loop without any branch (no entries).
    """

    block_id: BlockId
    name: str
    kind: BlockKind
    cells: tuple[CellId, ...]
    entries: tuple[CellId | None, CellId | None]
    entry_nodes: tuple[NodeId | None, NodeId | None]
    nodes: tuple[NodeId, ...]
    lanes: tuple[tuple[NodeId, NodeId], ...]
    capacity: int
    separation_cells: int
    ring: bool = False

    @property
    def ends(self) -> tuple[CellId, CellId]:
        """The block's own cells at end 0 and end 1 (next to ``entries``)."""
        return self.cells[0], self.cells[-1]

    @property
    def closed(self) -> bool:
        """No way in or out (a ring or a closed spur): AGVs inside stay inside."""
        return self.entries == (None, None)

    @property
    def length_cells(self) -> int:
        return len(self.cells)

    def end_name(self, end: int) -> str:
        """The plant place at end 0 or 1: its entry node, else the node at that end."""
        node = self.entry_nodes[end]
        if node is not None:
            return str(node)
        if self.nodes:
            return str(self.nodes[0 if end == 0 else -1])
        return "?"

    def heading(self, direction: Direction) -> str:
        """A visit's direction in words: ``"a->b"``, ``"in"``, ``"out"``, ``"in and out"``."""
        if self.kind == "spur" and not self.closed:
            return {"forward": "in", "backward": "out", "turn": "in and out",
                    "still": "parked"}[direction]
        a, b = self.end_name(0), self.end_name(1)
        return {"forward": f"{a}->{b}", "backward": f"{b}->{a}", "turn": "turning back",
                "still": "parked"}[direction]

    def place(self) -> tuple[str, ...]:
        """The block's name and the plant lanes it covers, for :class:`Finding` and logs."""
        return (self.name, *(f"{u}-{v}" for u, v in self.lanes))


@dataclass(frozen=True)
class Visit:
    """One pass of an AGV's path through a block.

    Attributes:
        block_id: the block.
        first, last: indices in the path of the first and last consecutive cell inside it
            (``first == 0``: the AGV is inside now).
        direction: module docstring; a spur: ``forward`` in, ``backward`` out.
        start_pos: position along the block (cells from ``cells[0]``) of ``path[first]``.
        deepest: the largest position the visit reaches (a spur: where the AGV turns).
        leaves: True when the path goes on after the block (``path[last + 1]`` exists).
    """

    block_id: BlockId
    first: int
    last: int
    direction: Direction
    start_pos: int
    deepest: int
    leaves: bool


def merge_visits(visits: Sequence[Visit]) -> Visit:
    """Several visits of one block by one AGV, taken as one (it holds the block throughout):
    a visit that goes forward and one that comes back are a ``turn``."""
    if len(visits) == 1:
        return visits[0]
    moving = {v.direction for v in visits if v.direction != "still"}
    if not moving:
        direction: Direction = "still"
    elif len(moving) == 1:
        direction = next(iter(moving))
    else:
        direction = "turn"
    v0 = visits[0]
    return Visit(v0.block_id, v0.first, visits[-1].last, direction, v0.start_pos,
                 max(v.deepest for v in visits), visits[-1].leaves)


class BlockMap:
    """Which block each cell is in, and an AGV path's visits of blocks.

    Args:
        blocks: as returned by :func:`find_blocks` (``blocks[k].block_id == k``).
        num_cells: ``CellGraph.num_cells``.

    Raises:
        ValueError: a block id that is not its index, or a cell in two blocks.
    """

    def __init__(self, blocks: Sequence[Block], num_cells: int):
        self.blocks: tuple[Block, ...] = tuple(blocks)
        self.block_of = np.full(num_cells, -1, dtype=np.int64)
        self.pos = np.full(num_cells, -1, dtype=np.int64)
        for k, b in enumerate(self.blocks):
            if b.block_id != k:
                raise ValueError(
                    f"block {b.name!r} has block_id {b.block_id}, expected its index {k}; "
                    "pass the list find_blocks returned"
                )
            for p, c in enumerate(b.cells):
                if self.block_of[c] != -1:
                    other = self.blocks[int(self.block_of[c])].name
                    raise ValueError(f"cell {c} is in both {other!r} and {b.name!r}")
                self.block_of[c] = k
                self.pos[c] = p

    def visits(self, path: Sequence[CellId]) -> tuple[Visit, ...]:
        """The visits of blocks along ``path`` (cells, ``path[0]`` the AGV's cell), in order."""
        out: list[Visit] = []
        n = len(path)
        k = 0
        while k < n:
            b = int(self.block_of[path[k]])
            if b < 0:
                k += 1
                continue
            j = k
            while k + 1 < n and self.block_of[path[k + 1]] == b:
                k += 1
            out.append(self._visit(self.blocks[b], path, j, k))
            k += 1
        return tuple(out)

    def _visit(self, block: Block, path: Sequence[CellId], j: int, x: int) -> Visit:
        m = len(block.cells)
        coords = [int(self.pos[c]) for c in path[j : x + 1]]
        if j > 0:
            c = _boundary_coord(block, path[j - 1], coords[0], m)
            if c is not None:
                coords.insert(0, c)
        if x + 1 < len(path):
            c = _boundary_coord(block, path[x + 1], coords[-1], m)
            if c is not None:
                coords.append(c)
        signs = set()
        for a, b in zip(coords, coords[1:]):
            d = b - a
            if block.ring and abs(d) == m - 1:  # across the ring's seam
                d = -d
            if d:
                signs.add(1 if d > 0 else -1)
        direction: Direction
        if not signs:
            direction = "still"
        elif len(signs) == 2:
            direction = "turn"
        else:
            direction = "forward" if 1 in signs else "backward"
        inside = [int(self.pos[c]) for c in path[j : x + 1]]
        return Visit(block.block_id, j, x, direction, inside[0], max(inside), x + 1 < len(path))


def _boundary_coord(block: Block, cell: CellId, inner: int, m: int) -> int | None:
    """Position of an entry cell next to the block cell at position ``inner``: -1 before end 0,
    ``m`` after end 1; None if ``cell`` is not an entry there."""
    if inner == 0 and cell == block.entries[0]:
        return -1
    if inner == m - 1 and cell == block.entries[1]:
        return m
    return None


def visit_conflict(block: Block, visits: Mapping[AgvId, Visit]) -> str | None:
    """Why AGVs with these visits of ``block`` cannot all be in it at once, or None if they can.

    They can when there are at most ``block.capacity`` of them and: in an aisle, all go the
    same way (followers), or there is only one; in a spur, the ones coming out are all nearer
    the mouth than the (at most one) AGV that goes in, turns there or is parked there.
    """
    ids = list(visits)
    if len(ids) > block.capacity:
        return (f"{len(ids)} AGVs ({', '.join(ids)}) in {block.name}, which holds "
                f"{block.capacity} at the safety separation")
    if len(ids) <= 1:
        return None
    if block.kind == "aisle" or block.closed:
        lone = [a for a in ids if visits[a].direction in ("turn", "still")]
        if lone:
            a = lone[0]
            others = ", ".join(o for o in ids if o != a)
            what = "is parked" if visits[a].direction == "still" else "turns back"
            return f"{a} {what} in {block.name} while {others} use it"
        fwd = [a for a in ids if visits[a].direction == "forward"]
        bwd = [a for a in ids if visits[a].direction == "backward"]
        if fwd and bwd:
            return (f"{', '.join(fwd)} ({block.heading('forward')}) and {', '.join(bwd)} "
                    f"({block.heading('backward')}) meet head-on in {block.name}")
        return None
    outs = [a for a in ids if visits[a].direction == "backward"]
    ins = [a for a in ids if visits[a].direction != "backward"]
    if len(ins) > 1:
        return (f"{ins[0]} and {ins[1]} both go into {block.name}: the one behind stands "
                "between the other and the way out")
    if ins:
        a = ins[0]
        where = visits[a].start_pos if visits[a].first == 0 else -1  # -1: not in yet
        deeper = [o for o in outs if visits[o].start_pos > where]
        if deeper:
            return (f"{a} is {block.heading(visits[a].direction)} in {block.name} between "
                    f"the mouth and {deeper[0]}, which is coming out: head-on")
    return None


# ---------------------------------------------------------------------------------------------
# Finding blocks


def separation_cells(plant: Plant, cell_length_m: float) -> int:
    """The plant's safety distance in cells, as ``PlanningConfig.min_separation_cells``."""
    cfg = PlanningConfig(dt_s=cell_length_m / plant.params.speed_mps,
                         speed_mps=plant.params.speed_mps,
                         safety_distance_m=plant.params.safety_distance_m,
                         horizon_s=cell_length_m / plant.params.speed_mps,
                         period_s=cell_length_m / plant.params.speed_mps)
    return cfg.min_separation_cells


@dataclass(frozen=True)
class _Chain:
    nodes: tuple[NodeId, ...]  # along the chain, ends included (a ring repeats its first node)
    ring: bool


class _Topology:
    """The plant's physical lanes as an undirected graph, and its two-way chains."""

    def __init__(self, plant: Plant):
        g = plant.graph
        self.g = g
        self.nbrs: dict[NodeId, list[NodeId]] = {n: [] for n in g.nodes}
        for u, v in plant.physical_lanes():
            self.nbrs[u].append(v)
            self.nbrs[v].append(u)
        self.lanes = plant.physical_lanes()

    def two_way(self, u: NodeId, v: NodeId) -> bool:
        return self.g.has_edge(u, v) and self.g.has_edge(v, u)

    def through(self, n: NodeId) -> bool:
        """A node a two-way chain runs through: two physical lanes, both two-way."""
        nb = self.nbrs[n]
        return len(nb) == 2 and all(self.two_way(n, m) for m in nb)

    def dead_end(self, n: NodeId) -> bool:
        return len(self.nbrs[n]) == 1

    def chains(self) -> list[_Chain]:
        seen: set[frozenset] = set()
        out = []
        for u, v in self.lanes:
            key = frozenset((u, v))
            if key in seen or not self.two_way(u, v):
                continue
            seen.add(key)
            fwd, ring = self._walk(u, v, seen)
            if ring:
                out.append(_Chain((u, *fwd), True))
                continue
            back, _ = self._walk(v, u, seen)
            out.append(_Chain((*reversed(back), *fwd), False))
        return out

    def _walk(self, prev: NodeId, cur: NodeId, seen: set) -> tuple[list[NodeId], bool]:
        """Nodes from ``cur`` on, away from ``prev``, through pass-through nodes; True if the
        walk came back to a lane already taken (a ring)."""
        nodes = [cur]
        while self.through(cur):
            a, b = self.nbrs[cur]
            nxt = b if a == prev else a
            key = frozenset((cur, nxt))
            if key in seen:
                return nodes, True
            seen.add(key)
            nodes.append(nxt)
            prev, cur = cur, nxt
        return nodes, False


def find_blocks(cells: CellGraph, separation: int | None = None) -> list[Block]:
    """Every aisle and spur of the plant (module docstring), sorted by name.

    Args:
        cells: the plant cut into cells.
        separation: the safety separation in cells for the capacities; default the plant's
            safety distance over the cell length (``PlanningConfig.min_separation_cells``).

    Returns:
        The blocks, ``blocks[k].block_id == k``. Empty for a plant of one-way lanes.

    Raises:
        ValueError: ``separation`` is not a positive integer.
    """
    plant = cells.plant
    if separation is None:
        separation = separation_cells(plant, cells.cell_length_m)
    if isinstance(separation, bool) or not isinstance(separation, (int, np.integer)) \
            or separation < 1:
        raise ValueError(f"separation must be a whole number of cells >= 1, got {separation!r}")
    sep = int(separation)
    topo = _Topology(plant)
    raw = [r for chain in topo.chains()
           if (r := _chain_block(cells, topo, chain, sep)) is not None]
    return _numbered_blocks(raw, sep)


#: A block before numbering: (name, kind, cells, entries, entry_nodes, nodes, lanes,
#: capacity, ring), the fields of :class:`Block` less the id and the separation.
_RawBlock = tuple[str, BlockKind, tuple[CellId, ...], tuple[CellId | None, CellId | None],
                  tuple[NodeId | None, NodeId | None], tuple[NodeId, ...],
                  tuple[tuple[NodeId, NodeId], ...], int, bool]


def _orient_chain(topo: _Topology, chain: _Chain) -> tuple[list[NodeId], BlockKind]:
    """The chain's nodes in block order, and its kind: a ring as walked; a spur mouth first;
    a closed corridor and an aisle from the end whose name sorts first."""
    nodes = list(chain.nodes)
    a, b = nodes[0], nodes[-1]
    if chain.ring:
        return nodes, "aisle"
    if topo.dead_end(a) and topo.dead_end(b):  # a closed corridor
        if str(a) > str(b):
            nodes.reverse()
    elif topo.dead_end(a) or topo.dead_end(b):
        if topo.dead_end(a):
            nodes.reverse()  # mouth first
    else:
        if str(a) > str(b):
            nodes.reverse()
        return nodes, "aisle"
    return nodes, "spur"


def _chain_block(cells: CellGraph, topo: _Topology, chain: _Chain,
                 sep: int) -> _RawBlock | None:
    """The block of one two-way chain, or None where it has no cell inside (a two-way lane
    of one cell between two branch nodes)."""
    nodes, kind = _orient_chain(topo, chain)
    ring = chain.ring
    seq: list[CellId] = [cells.node_cell[nodes[0]]]
    for x, y in zip(nodes, nodes[1:]):
        seq.extend(cells.lane_cells[(x, y)][1:])
    a, b = nodes[0], nodes[-1]
    if ring:
        body, inner, entries, enodes = seq[:-1], nodes[:-1], (None, None), (None, None)
        name = f"ring {a}"
    elif kind == "spur" and topo.dead_end(a):
        body, inner, entries, enodes = seq, nodes, (None, None), (None, None)
        name = f"closed spur {a}..{b}"
    elif kind == "spur":
        body, inner = seq[1:], nodes[1:]
        entries, enodes = (cells.node_cell[a], None), (a, None)
        name = f"spur {a}..{b}"
    else:
        body, inner = seq[1:-1], nodes[1:-1]
        entries, enodes = (cells.node_cell[a], cells.node_cell[b]), (a, b)
        name = f"aisle {a}..{b}"
    if not body:
        return None
    cap = len(body) // sep if ring else (len(body) - 1) // sep + 1
    return (name, kind, tuple(body), entries, enodes, tuple(inner),
            tuple(zip(nodes, nodes[1:])), cap, ring)


def _numbered_blocks(raw: list[_RawBlock], sep: int) -> list[Block]:
    """The blocks sorted by (name, cells) and numbered; parallel chains between the same two
    nodes get ``#2``, ``#3``, ... after their name."""
    raw.sort(key=lambda r: (r[0], r[2]))
    names: dict[str, int] = {}
    blocks = []
    for k, (name, kind, body, entries, enodes, inner, lanes, cap, ring) in enumerate(raw):
        names[name] = names.get(name, 0) + 1
        if names[name] > 1:  # parallel chains between the same two nodes
            name = f"{name}#{names[name]}"
        blocks.append(Block(k, name, kind, body, entries, enodes, inner, lanes, cap, sep, ring))
    return blocks


# ---------------------------------------------------------------------------------------------
# Checking a plant file


@dataclass(frozen=True)
class Finding:
    """A problem :func:`check_blocks` found in a plant.

    Attributes:
        level: ``"error"``: the plant cannot run as written; ``"warning"``: it may deadlock or
            wait a lot.
        place: where: the block's name, then the plant lanes, nodes, routes or AGVs involved.
        reason: what is wrong, naming the values.
        fix: what to change.
    """

    level: Level
    place: tuple[str, ...]
    reason: str
    fix: str

    def __str__(self) -> str:
        return f"{self.level.upper()} {', '.join(self.place)}: {self.reason}. Fix: {self.fix}"


def _count(n: int, what: str) -> str:
    return f"{n} {what}" if n == 1 else f"{n} {what}s"


def _loop_path(cells: CellGraph, bmap: BlockMap, nodes: Sequence[NodeId], loop: bool,
               start: NodeId | None = None) -> tuple[CellId, ...]:
    """A route's cells as one path that shows every visit whole: a loop starts at ``start``
    (or at a cell outside every block) and goes once round, back to where it started."""
    path = cells.path_cells(nodes, loop=loop)
    if not loop:
        return path
    if start is not None:
        k = path.index(cells.node_cell[start])
    else:
        outside = [i for i, c in enumerate(path) if bmap.block_of[c] < 0]
        k = outside[0] if outside else 0
    return path[k:] + path[:k] + path[k : k + 1]


def check_blocks(plant: Plant, cells: CellGraph, config: PlanningConfig) -> list[Finding]:
    """Blocks that make the plant unsolvable (errors) or deadlock-prone (warnings).

    Errors: the fleet starts AGVs inside a block beyond its capacity, or so that they meet
    head-on in it (opposite ways in an aisle; going into a spur past one coming out); more than
    one AGV on a closed spur or on a two-way ring driven both ways (they can never pass); a
    route through a block that cannot hold one AGV. Warnings: an aisle that routes drive in
    opposite directions or turn back in; a spur that several AGVs visit (one at a time); a
    station inside an aisle; a one-cell two-way lane between branch nodes driven both ways.

    Args:
        plant: the plant, with its routes and fleet.
        cells: ``plant`` cut into cells of ``config.cell_length_m``.
        config: gives the safety separation (``min_separation_cells``).

    Returns:
        Findings in a fixed order: errors first, then warnings, each by place.
    """
    sep = config.min_separation_cells
    blocks = find_blocks(cells, sep)
    bmap = BlockMap(blocks, cells.num_cells)
    out: list[Finding] = []
    uses = _route_directions(plant, cells, bmap)
    fleet_of: dict[str, list[str]] = {}
    for fe in plant.fleet:
        fleet_of.setdefault(fe.route, []).append(fe.agv_id)
    station_at: dict[NodeId, list[str]] = {}
    for sid, node in plant.stations.items():
        station_at.setdefault(node, []).append(sid)

    for b in blocks:
        routes = uses.get(b.block_id, {})
        agvs = [a for r in sorted(routes) for a in fleet_of.get(r, [])]
        out.extend(_check_unpassable(b, routes, agvs, sep))
        if b.kind == "aisle":
            out.extend(_check_aisle_directions(b, routes, fleet_of))
            out.extend(_check_aisle_stations(b, station_at))
        elif b.kind == "spur" and not b.closed and (len(agvs) > 1 or len(routes) > 1):
            out.append(_shared_spur(b, routes, agvs, station_at))
    out.extend(_check_starts(plant, cells, bmap))
    out.extend(_check_connectors(plant, cells))
    return sorted(out, key=lambda f: (f.level != "error", f.place))


def _route_directions(plant: Plant, cells: CellGraph,
                      bmap: BlockMap) -> dict[BlockId, dict[str, set[Direction]]]:
    """Per block: route id -> the directions the route drives there (blocks it visits)."""
    uses: dict[BlockId, dict[str, set[Direction]]] = {}
    for rid, route in plant.routes.items():
        path = _loop_path(cells, bmap, route.nodes, route.loop)
        by_block: dict[BlockId, list[Visit]] = {}
        for v in bmap.visits(path):
            by_block.setdefault(v.block_id, []).append(v)
        for bid, vs in by_block.items():
            uses.setdefault(bid, {})[rid] = {v.direction for v in vs}
    return uses


def _check_unpassable(b: Block, routes: Mapping[str, set[Direction]], agvs: Sequence[str],
                      sep: int) -> list[Finding]:
    """Errors: routes through a block that cannot hold one AGV; several AGVs on a closed
    corridor."""
    out = []
    if routes and b.capacity < 1:
        out.append(Finding(
            "error", (*b.place(), *sorted(routes)),
            f"routes {', '.join(sorted(routes))} pass through {b.name}, which cannot hold "
            f"one AGV ({b.length_cells} cells, separation {sep} cells)",
            "make the two-way lanes one-way or longer",
        ))
    if b.closed and not b.ring and len(agvs) > 1:
        out.append(Finding(
            "error", (*b.place(), *agvs),
            f"{len(agvs)} AGVs ({', '.join(agvs)}) drive {b.name}, a two-way corridor "
            "with dead ends at both ends and no way past each other",
            "leave one AGV there, or connect the corridor to the rest of the plant",
        ))
    return out


def _check_aisle_directions(b: Block, routes: Mapping[str, set[Direction]],
                            fleet_of: Mapping[str, list[str]]) -> list[Finding]:
    """An aisle driven both ways (an error on a ring with AGVs both ways, else a warning),
    and routes turning back inside it (a warning)."""
    out = []
    fwd = sorted(r for r, d in routes.items() if "forward" in d)
    bwd = sorted(r for r, d in routes.items() if "backward" in d)
    turn = sorted(r for r, d in routes.items() if "turn" in d)
    if b.ring and fwd and bwd and any(fleet_of.get(r) for r in fwd) \
            and any(fleet_of.get(r) for r in bwd):
        out.append(Finding(
            "error", (*b.place(), *sorted({*fwd, *bwd})),
            f"routes {', '.join(fwd)} and {', '.join(bwd)} drive {b.name}, a two-way "
            "ring without branches, in opposite directions: their AGVs can never "
            "pass each other",
            "make the ring one-way, or add a branch where AGVs can pass",
        ))
    elif fwd and bwd:
        out.append(Finding(
            "warning", (*b.place(), *sorted({*fwd, *bwd})),
            f"routes {', '.join(fwd)} ({b.heading('forward')}) and {', '.join(bwd)} "
            f"({b.heading('backward')}) drive {b.name} ({b.length_cells} cells, one "
            "lane) in opposite directions: AGVs meet head-on there unless the block "
            f"rule lets one direction in at a time (up to {b.capacity} AGVs)",
            "give each direction its own lane (a one-way pair) or route one loop round "
            "the aisle; else expect waiting at its ends (the planner's block rule "
            "lets one direction in at a time)",
        ))
    if turn:
        out.append(Finding(
            "warning", (*b.place(), *turn),
            f"routes {', '.join(turn)} turn back inside {b.name}: an AGV doing so "
            "needs the aisle to itself",
            "turn at a branch node or at the end of a spur instead",
        ))
    return out


def _check_aisle_stations(b: Block, station_at: Mapping[NodeId, list[str]]) -> list[Finding]:
    """Warnings: stations at nodes inside an aisle."""
    docks = [(s, n) for n in b.nodes for s in station_at.get(n, [])]
    return [Finding(
        "warning", (*b.place(), f"station {s}", n),
        f"station {s} at {n} is inside {b.name}: an AGV stopped there blocks the "
        "aisle in both directions",
        "put the station on a spur or a one-way lane",
    ) for s, n in docks]


def _shared_spur(b: Block, routes: Mapping[str, set[Direction]], agvs: Sequence[str],
                 station_at: Mapping[NodeId, list[str]]) -> Finding:
    """The warning for a spur (not closed) that several routes or AGVs visit."""
    docks = [s for n in b.nodes for s in station_at.get(n, [])]
    where = f" (station {', '.join(docks)})" if docks else ""
    return Finding(
        "warning", (*b.place(), *sorted(routes)),
        f"routes {', '.join(sorted(routes))} ({_count(len(agvs), 'AGV')} of the "
        f"fleet) visit {b.name}"
        f"{where}, a dead end entered and left by one lane: one AGV at a time, the "
        f"others wait before {b.end_name(0)}; an AGV following another in would "
        "stand between it and the way out",
        "make the station a drive-through (a one-way loop past it); else expect "
        "waiting at its mouth (the planner's block rule lets one AGV in at a time)",
    )


def _check_starts(plant: Plant, cells: CellGraph, bmap: BlockMap) -> list[Finding]:
    """Fleet AGVs that start inside blocks: too many, or meeting head-on."""
    inside: dict[BlockId, dict[AgvId, Visit]] = {}
    for fe in plant.fleet:
        route = plant.routes[fe.route]
        path = _loop_path(cells, bmap, route.nodes, route.loop, start=fe.start)
        vs = bmap.visits(path)
        if vs and vs[0].first == 0:
            inside.setdefault(vs[0].block_id, {})[fe.agv_id] = vs[0]
    out = []
    for bid, visits in sorted(inside.items()):
        b = bmap.blocks[bid]
        why = visit_conflict(b, visits)
        if why is None:
            continue
        out.append(Finding(
            "error", (*b.place(), *visits),
            f"the fleet starts {why}",
            f"start at most {b.capacity} AGVs inside {b.name}, all going the same way "
            "(in a spur: one going in, or only AGVs coming out), or start them outside it",
        ))
    return out


def _check_connectors(plant: Plant, cells: CellGraph) -> list[Finding]:
    """Two-way lanes of one cell between branch nodes (no block: no cell inside) that routes
    drive both ways."""
    topo = _Topology(plant)
    dirs: dict[frozenset, set[tuple[NodeId, NodeId]]] = {}
    for route in plant.routes.values():
        hops = zip(route.nodes, route.nodes[1:] + (route.nodes[:1] if route.loop else ()))
        for u, v in hops:
            if topo.two_way(u, v) and len(cells.lane_cells[(u, v)]) == 2 \
                    and not topo.through(u) and not topo.through(v) \
                    and not topo.dead_end(u) and not topo.dead_end(v):
                dirs.setdefault(frozenset((u, v)), set()).add((u, v))
    out = []
    for key, used in sorted(dirs.items(), key=lambda kv: sorted(kv[0])):
        if len(used) == 2:
            u, v = sorted(key)
            out.append(Finding(
                "warning", (f"lane {u}-{v}",),
                f"two-way lane {u}-{v} is one cell ({cells.cell_length_m} m) long and routes "
                "drive it both ways: no AGV can wait inside it, so AGVs meeting at its ends "
                "cannot be sorted out by a block",
                "make it one-way, or longer than the safety distance",
            ))
    return out
