"""Generated plants, in one place: warehouses of shelf blocks between one-way aisles.

Warehouse layout (issue 7): ``aisles_y`` horizontal aisles and ``aisles_x`` vertical
cross-aisles on a grid of nodes ``spacing_m`` apart; between them lie shelf blocks
``block_w`` x ``block_h`` nodes that AGVs cannot enter. Aisles are one-way and alternate in
direction (east/west by row, north/south by column), the usual Manhattan pattern that makes the
lane graph strongly connected and has no head-on traffic. Stations sit on the west and east
edge aisles; every aisle node beside a shelf is a pick location.

Plants from files are loaded by :mod:`.plant` (YAML) and :mod:`.movingai` (grid maps).
"""

from __future__ import annotations

from .plant import plant_from_dict
from .plant_model import Plant


def warehouse_plant(aisles_x: int = 6, aisles_y: int = 6, block_w: int = 8, block_h: int = 3,
                    spacing_m: float = 1.0, name: str | None = None) -> Plant:
    """A warehouse of (aisles_x − 1) x (aisles_y − 1) shelf blocks.

    Args:
        aisles_x, aisles_y: vertical / horizontal aisles (even, at least 2 each).
        block_w, block_h: shelf block size in nodes between aisles (at least 1).
        spacing_m: distance between neighbouring nodes (m).

    Returns:
        A :class:`Plant` with stations ``in<k>``/``out<k>`` on the edge aisles and the
        attribute ``pick`` (``True``) on aisle nodes next to shelves.
    """
    for label, v, lo in (("aisles_x", aisles_x, 2), ("aisles_y", aisles_y, 2),
                         ("block_w", block_w, 1), ("block_h", block_h, 1)):
        if not isinstance(v, int) or v < lo:
            raise ValueError(f"{label} must be an integer >= {lo}, got {v!r}")
    for label, v in (("aisles_x", aisles_x), ("aisles_y", aisles_y)):
        if v % 2:
            raise ValueError(
                f"{label} must be even (got {v}): alternating one-way aisles only connect "
                f"every node to every other with an even number of them; use {v + 1}"
            )
    W = (aisles_x - 1) * (block_w + 1) + 1
    H = (aisles_y - 1) * (block_h + 1) + 1
    col_aisle = {k * (block_w + 1): k for k in range(aisles_x)}
    row_aisle = {k * (block_h + 1): k for k in range(aisles_y)}
    free = {(x, y) for x in range(W) for y in range(H) if x in col_aisle or y in row_aisle}

    def nid(x, y):
        return f"{x},{y}"

    nodes = [{"id": nid(x, y), "x": x * spacing_m, "y": y * spacing_m} for x, y in sorted(free)]
    lanes = []
    for x, y in sorted(free):
        if y in row_aisle and (x + 1, y) in free:
            east = row_aisle[y] % 2 == 0
            a, b = ((x, y), (x + 1, y)) if east else ((x + 1, y), (x, y))
            lanes.append({"from": nid(*a), "to": nid(*b)})
        if x in col_aisle and (x, y + 1) in free:
            north = col_aisle[x] % 2 == 1
            a, b = ((x, y), (x, y + 1)) if north else ((x, y + 1), (x, y))
            lanes.append({"from": nid(*a), "to": nid(*b)})
    stations = []
    for k, y in enumerate(sorted(row_aisle)):
        stations.append({"id": f"in{k}", "node": nid(0, y)})
        stations.append({"id": f"out{k}", "node": nid(W - 1, y)})
    plant = plant_from_dict(
        {"name": name or f"warehouse_{aisles_x}x{aisles_y}_{block_w}x{block_h}",
         "description": "generated warehouse (agv_fleet_manager.core.warehouse)",
         "nodes": nodes, "lanes": lanes, "stations": stations},
        source="<warehouse generator>",
    )
    for x, y in free:
        beside_shelf = any((x + dx, y + dy) not in free and 0 <= x + dx < W and 0 <= y + dy < H
                           for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)))
        plant.graph.nodes[nid(x, y)]["pick"] = beside_shelf
    return plant
