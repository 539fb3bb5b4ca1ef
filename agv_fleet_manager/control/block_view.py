"""The block table's view of the fleet (:mod:`.blocks`): each AGV's route as far ahead as
the rule must see it to judge its visit to a run of blocks (a pass, or a visit that turns
back inside), from where the snapshot starts it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

from ..core.types import AgvSnapshot, FleetSnapshot
from .blocks import BlockTable
from .vehicle import Vehicle


def block_view(snap: FleetSnapshot, vehicles: Mapping[str, Vehicle], n: int,
               table: BlockTable | None = None) -> list[AgvSnapshot]:
    """Each AGV as the block table sees it: its route ``n`` cells ahead from where the
    snapshot's path starts it (also a lagging AGV's, predicted further along it), and on
    (``table``: at most one more lap) until the run of blocks it is in or about to enter
    has ended: its route then goes ``run_gap_cells`` + the separation + 1 cells outside
    every block. A run of several blocks, or one the route turns back in (a tour to a
    station at the far end of an aisle and back), is longer than ``n``: seen only in
    part, the AGV's visit looked like a pass, a follower was granted the aisle behind
    it, and the two met head-on there for good (soak seed 173879092). An inactive AGV (a
    fault flagged it: an obstacle where it stands) is seen along its route too, from its cell
    when that is its route's, so that the table keeps the grants of the run it stands in
    (it is still parked to the table: it asks for nothing and blocks what it is near). Seen
    as its cell only, it lost the grant of the aisle beyond the one it stood in, an AGV
    behind it was granted that aisle, and the two waited for each other for good (soak seed
    1418186270, grid5x4 tours)."""
    tail = table.tail_cells if table is not None else 0
    block_of = table.map.block_of if table is not None else None
    seen = []
    for a in snap.agvs:
        v = vehicles.get(a.agv_id)
        k = len(a.path_ahead)
        j = (route_offset(v, a.path_ahead) if v is not None and (k > 1 or not a.active)
             else None)
        if j is not None:
            ahead: list[int] = []
            want = max(n, k)
            limit = want + (v.segments_ahead() + 1 if tail else 0)
            free = 0  # cells in a row outside every block at the end of ``ahead``
            for m in range(limit):
                if len(ahead) >= want and free >= tail:
                    break
                c = v.cell_at(v.index + j + m)
                if c is None:
                    break
                ahead.append(c)
                free = free + 1 if block_of is None or block_of[c] < 0 else 0
            seen.append(replace(a, path_ahead=tuple(ahead), detours=(), path_gains=()))
        else:
            seen.append(replace(a, detours=(), path_gains=()))
    return seen

def route_offset(v: Vehicle, path: Sequence[int]) -> int | None:
    """How many cells ahead of ``v``'s route index ``path`` starts along its route (0:
    the snapshot starts it where the tracker has it; more: a lagging AGV predicted along
    its command, planned from a cell further on), or None when ``path`` is not its
    route's. Soak seed 173879092: a lagging AGV's entry was judged on the snapshot's 21
    cells only, which did not show it turning back at the end of the aisle it was in,
    and a follower was granted the aisle behind it: a head-on conflict for good."""
    if v.path is None:
        return None
    path = tuple(int(c) for c in path)
    for j in range(v.segments_ahead() + 1):
        if v.cell_at(v.index + j) != path[0]:
            continue
        if all(v.cell_at(v.index + j + m) == c for m, c in enumerate(path)):
            return j
    return None
