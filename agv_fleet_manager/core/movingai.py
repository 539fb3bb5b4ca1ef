"""MovingAI grid maps (the ``.map`` files of the MovingAI benchmark sets) as plants."""

from __future__ import annotations

from pathlib import Path

import networkx as nx

from .plant_model import NodeId, Plant, PlantFileError, PlantParams

#: Vehicles on a MovingAI grid (1 m cells, one cell per 1 s step): bodies 0.5 m x 0.3 m and a
#: safety distance of 0.7 m between centres in the plane. That is the benchmark's own rule:
#: at most one AGV per cell (cells are 1 m apart), no swaps (head-on, the centres meet
#: mid-step), and an AGV may follow another round a corner in the same step (their centres
#: are 0.71 m apart mid-turn; with 1.0 m that was forbidden and the warehouse's 400-agent
#: one-shot sum of costs went from 71545 to 88474 with greedy). 0.7 m is above what the
#: bodies need (half the sum of their diagonals, 0.58 m).
MOVINGAI_PARAMS = PlantParams(speed_mps=1.0, safety_distance_m=0.7, agv_length_m=0.5,
                              agv_width_m=0.3)


def movingai_node(x: int, y: int) -> NodeId:
    """Node id of grid column ``x``, row ``y`` in a MovingAI map."""
    return f"{x},{y}"


def load_movingai_map(path: str | Path, spacing_m: float = 1.0) -> Plant:
    """Load a MovingAI ``.map``: each free cell a node, 4-connected two-way aisles ``spacing_m``
    apart. Node ids are ``"x,y"`` (x column, y row, (0,0) top-left); coordinates put y upward.
    """
    path = Path(path)
    src = str(path)
    lines = path.read_text().splitlines()
    header: dict[str, str] = {}
    k = 0
    while k < len(lines) and lines[k].strip() != "map":
        parts = lines[k].split()
        if len(parts) == 2:
            header[parts[0]] = parts[1]
        elif lines[k].strip():
            raise PlantFileError(src, f"line {k + 1}", f"unexpected header line {lines[k]!r}")
        k += 1
    if k == len(lines):
        raise PlantFileError(src, "header", "no 'map' line; is this a MovingAI .map file?")
    try:
        h, w = int(header["height"]), int(header["width"])
    except (KeyError, ValueError):
        raise PlantFileError(
            src, "header", f"need integer 'height' and 'width', got {header}"
        ) from None
    rows = lines[k + 1 : k + 1 + h]
    if len(rows) != h:
        raise PlantFileError(src, "map", f"header says {h} rows, file has {len(rows)}")
    g = nx.DiGraph()
    free = set()
    for y, row in enumerate(rows):
        if len(row) < w:
            raise PlantFileError(src, f"map row {y}", f"has {len(row)} columns, expected {w}")
        for x, ch in enumerate(row[:w]):
            if ch in ".GS":
                free.add((x, y))
                g.add_node(movingai_node(x, y), x=x * spacing_m, y=(h - 1 - y) * spacing_m)
    for x, y in free:
        for dx, dy in ((1, 0), (0, 1)):
            if (x + dx, y + dy) in free:
                a, b = movingai_node(x, y), movingai_node(x + dx, y + dy)
                g.add_edge(a, b, length_m=spacing_m)
                g.add_edge(b, a, length_m=spacing_m)
    if g.number_of_edges() == 0:
        raise PlantFileError(src, "map", "no two adjacent free cells")
    return Plant(name=path.stem, graph=g, source=src, description="MovingAI grid map")
