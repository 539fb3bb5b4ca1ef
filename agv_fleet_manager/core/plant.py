"""Plant model: the lane graph of a site, loaded from YAML or from a MovingAI grid map.

A plant is a directed graph whose nodes carry (x, y) in metres and whose edges are lanes with a
length in metres. A two-way aisle is two directed lanes between the same nodes; they share one
physical lane (DESIGN.md §2). Loading validates everything and fails with a
:class:`PlantFileError` that names the file, the field and the bad value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import networkx as nx

NodeId = str


class PlantFileError(ValueError):
    """A plant file (YAML or MovingAI map) is malformed; the message names file, field, value."""

    def __init__(self, source: str, where: str, problem: str):
        self.source = source
        self.where = where
        self.problem = problem
        super().__init__(f"{source}: {where}: {problem}")


@dataclass(frozen=True)
class Route:
    """A named route through plant nodes; ``loop`` routes return from the last to the first."""

    route_id: str
    nodes: tuple[NodeId, ...]
    loop: bool = True
    priority: bool = False  # the conventional controller gives these routes right of way


@dataclass(frozen=True)
class FleetEntry:
    """An AGV of the plant's default fleet: which route it runs and where it starts."""

    agv_id: str
    route: str
    start: NodeId


@dataclass(frozen=True)
class PlantParams:
    """Vehicle parameters a plant file may set (defaults follow the paper)."""

    speed_mps: float = 0.5
    safety_distance_m: float = 1.5
    agv_length_m: float = 1.0


@dataclass(frozen=True)
class Plant:
    """A site: lane graph, stations, routes and default fleet.

    ``graph`` is a :class:`networkx.DiGraph`; node attributes ``x``, ``y`` (m); edge attribute
    ``length_m`` (m). Treat it as read-only.
    """

    name: str
    graph: nx.DiGraph
    stations: Mapping[str, NodeId] = field(default_factory=dict)
    routes: Mapping[str, Route] = field(default_factory=dict)
    fleet: tuple[FleetEntry, ...] = ()
    params: PlantParams = PlantParams()
    description: str = ""
    source: str = "<memory>"

    def xy(self, node: NodeId) -> tuple[float, float]:
        d = self.graph.nodes[node]
        return float(d["x"]), float(d["y"])

    def physical_lanes(self) -> list[tuple[NodeId, NodeId]]:
        """Undirected physical lanes, each once, as (u, v) with u < v in node order."""
        seen: set[frozenset] = set()
        out = []
        for u, v in self.graph.edges:
            key = frozenset((u, v))
            if key not in seen:
                seen.add(key)
                out.append((u, v) if str(u) <= str(v) else (v, u))
        return out

    def intersections(self) -> set[NodeId]:
        """Nodes where three or more physical lanes meet (crossings, merges, splits)."""
        und = self.graph.to_undirected(as_view=True)
        return {n for n in self.graph.nodes if und.degree(n) >= 3}


# ---------------------------------------------------------------------------------------------
# YAML loading


def _num(source: str, where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PlantFileError(source, where, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        raise PlantFileError(source, where, f"expected a finite number, got {value!r}")
    return float(value)


def _ident(source: str, where: str, value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (str, int)) or str(value).strip() == "":
        raise PlantFileError(source, where, f"expected a non-empty id (string), got {value!r}")
    return str(value)


def _list(source: str, where: str, value: Any, required: bool = True) -> list:
    if value is None and not required:
        return []
    if not isinstance(value, list):
        raise PlantFileError(source, where, f"expected a list, got {type(value).__name__}")
    return value


def _mapping(source: str, where: str, value: Any) -> Mapping:
    if not isinstance(value, Mapping):
        raise PlantFileError(source, where, f"expected a mapping, got {value!r}")
    return value


_TOP_KEYS = {"name", "description", "nodes", "lanes", "stations", "routes", "fleet", "params"}


def plant_from_dict(data: Any, source: str = "<memory>") -> Plant:
    """Build and validate a :class:`Plant` from the parsed YAML document ``data``.

    Raises:
        PlantFileError: with the file, the field (``lanes[3].to``) and the bad value.
    """
    data = _mapping(source, "top level", data)
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise PlantFileError(
            source, "top level", f"unknown key(s) {sorted(unknown)}; known: {sorted(_TOP_KEYS)}"
        )
    name = str(data.get("name") or Path(source).stem)
    g = nx.DiGraph()

    for i, nd in enumerate(_list(source, "nodes", data.get("nodes"))):
        where = f"nodes[{i}]"
        nd = _mapping(source, where, nd)
        nid = _ident(source, f"{where}.id", nd.get("id"))
        if nid in g:
            raise PlantFileError(source, f"{where}.id", f"duplicate node id {nid!r}")
        x = _num(source, f"{where}.x", nd.get("x"))
        y = _num(source, f"{where}.y", nd.get("y"))
        g.add_node(nid, x=x, y=y)
    if g.number_of_nodes() == 0:
        raise PlantFileError(source, "nodes", "the plant has no nodes")

    for i, ln in enumerate(_list(source, "lanes", data.get("lanes"))):
        where = f"lanes[{i}]"
        ln = _mapping(source, where, ln)
        u = _ident(source, f"{where}.from", ln.get("from"))
        v = _ident(source, f"{where}.to", ln.get("to"))
        for key, n in (("from", u), ("to", v)):
            if n not in g:
                raise PlantFileError(
                    source, f"{where}.{key}", f"unknown node {n!r}; declare it under 'nodes'"
                )
        if u == v:
            raise PlantFileError(source, where, f"lane from {u!r} to itself")
        (ux, uy), (vx, vy) = (g.nodes[u]["x"], g.nodes[u]["y"]), (g.nodes[v]["x"], g.nodes[v]["y"])
        euclid = math.hypot(vx - ux, vy - uy)
        length = ln.get("length_m", euclid)
        length = _num(source, f"{where}.length_m", length)
        if length <= 1e-9:
            raise PlantFileError(
                source, where, f"zero-length lane {u!r} -> {v!r} (nodes at the same position?)"
            )
        if length + 1e-6 < euclid:
            raise PlantFileError(
                source,
                f"{where}.length_m",
                f"{length} m is shorter than the straight distance {euclid:.3f} m between "
                f"{u!r} and {v!r}",
            )
        two_way = ln.get("two_way", False)
        if not isinstance(two_way, bool):
            raise PlantFileError(
                source, f"{where}.two_way", f"expected true/false, got {two_way!r}"
            )
        pairs = [(u, v), (v, u)] if two_way else [(u, v)]
        for a, b in pairs:
            if g.has_edge(a, b):
                raise PlantFileError(source, where, f"duplicate lane {a!r} -> {b!r}")
            g.add_edge(a, b, length_m=length)
    if g.number_of_edges() == 0:
        raise PlantFileError(source, "lanes", "the plant has no lanes")
    for u, v in g.edges:
        if g.has_edge(v, u) and abs(g.edges[u, v]["length_m"] - g.edges[v, u]["length_m"]) > 1e-6:
            raise PlantFileError(
                source, "lanes", f"the two directions of aisle {u!r} <-> {v!r} differ in length"
            )

    stations: dict[str, NodeId] = {}
    for i, st in enumerate(_list(source, "stations", data.get("stations"), required=False)):
        where = f"stations[{i}]"
        st = _mapping(source, where, st)
        sid = _ident(source, f"{where}.id", st.get("id"))
        node = _ident(source, f"{where}.node", st.get("node"))
        if sid in stations:
            raise PlantFileError(source, f"{where}.id", f"duplicate station id {sid!r}")
        if node not in g:
            raise PlantFileError(source, f"{where}.node", f"unknown node {node!r}")
        stations[sid] = node
    _check_stations_reachable(source, g, stations)

    routes: dict[str, Route] = {}
    for i, rt in enumerate(_list(source, "routes", data.get("routes"), required=False)):
        where = f"routes[{i}]"
        rt = _mapping(source, where, rt)
        rid = _ident(source, f"{where}.id", rt.get("id"))
        if rid in routes:
            raise PlantFileError(source, f"{where}.id", f"duplicate route id {rid!r}")
        nodes = tuple(
            _ident(source, f"{where}.nodes[{j}]", n)
            for j, n in enumerate(_list(source, f"{where}.nodes", rt.get("nodes")))
        )
        loop = rt.get("loop", True)
        priority = rt.get("priority", False)
        if not isinstance(loop, bool) or not isinstance(priority, bool):
            raise PlantFileError(source, where, "'loop' and 'priority' must be true/false")
        if len(nodes) < 2:
            raise PlantFileError(source, f"{where}.nodes", "a route needs at least two nodes")
        for j, n in enumerate(nodes):
            if n not in g:
                raise PlantFileError(source, f"{where}.nodes[{j}]", f"unknown node {n!r}")
        hops = list(zip(nodes, nodes[1:] + (nodes[:1] if loop else ())))
        for j, (a, b) in enumerate(hops):
            if not g.has_edge(a, b):
                raise PlantFileError(
                    source, f"{where}.nodes[{j}]", f"no lane from {a!r} to {b!r} on route {rid!r}"
                )
        routes[rid] = Route(rid, nodes, loop, priority)

    fleet = []
    seen_agv: set[str] = set()
    for i, fe in enumerate(_list(source, "fleet", data.get("fleet"), required=False)):
        where = f"fleet[{i}]"
        fe = _mapping(source, where, fe)
        aid = _ident(source, f"{where}.id", fe.get("id"))
        if aid in seen_agv:
            raise PlantFileError(source, f"{where}.id", f"duplicate AGV id {aid!r}")
        seen_agv.add(aid)
        rid = _ident(source, f"{where}.route", fe.get("route"))
        if rid not in routes:
            raise PlantFileError(
                source, f"{where}.route", f"unknown route {rid!r}; known: {sorted(routes)}"
            )
        start = _ident(source, f"{where}.start", fe.get("start"))
        if start not in routes[rid].nodes:
            raise PlantFileError(
                source, f"{where}.start", f"node {start!r} is not on route {rid!r}"
            )
        fleet.append(FleetEntry(aid, rid, start))

    params = PlantParams()
    if data.get("params") is not None:
        p = _mapping(source, "params", data["params"])
        kw = {}
        for key in ("speed_mps", "safety_distance_m", "agv_length_m"):
            if key in p:
                val = _num(source, f"params.{key}", p[key])
                if val <= 0:
                    raise PlantFileError(source, f"params.{key}", f"must be > 0, got {val}")
                kw[key] = val
        extra = set(p) - {"speed_mps", "safety_distance_m", "agv_length_m"}
        if extra:
            raise PlantFileError(source, "params", f"unknown key(s) {sorted(extra)}")
        params = PlantParams(**kw)

    plant = Plant(
        name=name,
        graph=g,
        stations=stations,
        routes=routes,
        fleet=tuple(fleet),
        params=params,
        description=str(data.get("description") or ""),
        source=source,
    )
    _check_no_hidden_crossings(plant)
    return plant


def _check_stations_reachable(source: str, g: nx.DiGraph, stations: Mapping[str, NodeId]) -> None:
    if len(stations) < 2:
        return
    comp_of = {}
    for k, comp in enumerate(nx.strongly_connected_components(g)):
        for n in comp:
            comp_of[n] = k
    items = list(stations.items())
    ref_id, ref_node = items[0]
    for sid, node in items[1:]:
        if comp_of[node] != comp_of[ref_node]:
            a_to_b = nx.has_path(g, ref_node, node)
            dirn = f"{sid!r} from {ref_id!r}" if not a_to_b else f"{ref_id!r} from {sid!r}"
            raise PlantFileError(
                source,
                "stations",
                f"unreachable station: cannot reach {dirn} along the lanes; "
                "add lanes so every station can reach every other",
            )


def _segments_cross(p1, p2, p3, p4) -> bool:
    """True if open segments p1p2 and p3p4 properly intersect (not at an endpoint)."""

    def orient(a, b, c):
        v = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        return 0 if abs(v) < 1e-9 else (1 if v > 0 else -1)

    o1, o2 = orient(p1, p2, p3), orient(p1, p2, p4)
    o3, o4 = orient(p3, p4, p1), orient(p3, p4, p2)
    return o1 * o2 < 0 and o3 * o4 < 0


def _check_no_hidden_crossings(plant: Plant) -> None:
    """Two lanes that cross geometrically must meet at a node, or AGVs could collide unseen."""
    lanes = plant.physical_lanes()
    if len(lanes) > 4000:  # grid maps: lanes are axis-aligned unit segments and cannot cross
        return
    pts = [(plant.xy(u), plant.xy(v)) for u, v in lanes]
    # Bucket lanes by bounding box on a coarse grid to avoid comparing every pair.
    cell = 10.0
    buckets: dict[tuple[int, int], list[int]] = {}
    for k, ((x1, y1), (x2, y2)) in enumerate(pts):
        gx0, gx1 = int(math.floor(min(x1, x2) / cell)), int(math.floor(max(x1, x2) / cell))
        gy0, gy1 = int(math.floor(min(y1, y2) / cell)), int(math.floor(max(y1, y2) / cell))
        for gx in range(gx0, gx1 + 1):
            for gy in range(gy0, gy1 + 1):
                buckets.setdefault((gx, gy), []).append(k)
    checked: set[tuple[int, int]] = set()
    for members in buckets.values():
        for i in range(len(members)):
            for j in range(i + 1, len(members)):
                a, b = members[i], members[j]
                if (a, b) in checked:
                    continue
                checked.add((a, b))
                if set(lanes[a]) & set(lanes[b]):
                    continue
                if _segments_cross(*pts[a], *pts[b]):
                    raise PlantFileError(
                        plant.source,
                        "lanes",
                        f"lanes {lanes[a][0]!r}-{lanes[a][1]!r} and {lanes[b][0]!r}-"
                        f"{lanes[b][1]!r} cross without a shared node; add an intersection node",
                    )


def load_plant(path: str | Path) -> Plant:
    """Load a plant from a YAML file (``*.yaml``/``*.yml``) or a MovingAI grid map (``*.map``)."""
    path = Path(path)
    if not path.exists():
        raise PlantFileError(str(path), "file", "does not exist")
    if path.suffix == ".map":
        return load_movingai_map(path)
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise PlantFileError(str(path), "YAML", f"cannot parse: {exc}") from None
    return plant_from_dict(data, source=str(path))


# ---------------------------------------------------------------------------------------------
# MovingAI grid maps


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
