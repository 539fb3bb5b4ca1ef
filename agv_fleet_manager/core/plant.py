"""Plant files: a plant loaded from YAML (or a MovingAI grid map) and validated.

A plant is a directed graph whose nodes carry (x, y) in metres and whose edges are lanes with a
length in metres (the model: :mod:`.plant_model`; MovingAI maps: :mod:`.movingai`). Loading
validates everything and fails with a :class:`PlantFileError` that names the file, the field
and the bad value. The model's names and the MovingAI loader are importable from here too.
"""

from __future__ import annotations

import math
import reprlib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import networkx as nx

from .movingai import load_movingai_map, movingai_node
from .plant_model import (
    FleetEntry,
    Footprint,
    NodeId,
    Plant,
    PlantFileError,
    PlantParams,
    Route,
    required_centre_distance,
)

__all__ = ["FleetEntry", "Footprint", "NodeId", "Plant", "PlantFileError", "PlantParams",
           "Route", "check_fleet_starts", "load_movingai_map", "load_plant", "movingai_node",
           "plant_from_dict"]


class _Shown(reprlib.Repr):
    """Values of a file in messages, shortened: a file may hold huge or deeply nested values
    (or YAML aliases that repeat one value a billion times), and integers too long for
    ``str`` (hexadecimal ones in YAML)."""

    def __init__(self):
        super().__init__()
        self.maxstring = self.maxother = 80
        self.maxlong = 40
        self.maxlist = self.maxtuple = self.maxdict = self.maxset = self.maxfrozenset = 6
        self.maxlevel = 3

    def repr_int(self, x, level):
        try:
            return super().repr_int(x, level)
        except ValueError:  # over sys.get_int_max_str_digits() digits
            return f"<an integer of {x.bit_length()} bits>"


_show = _Shown().repr


def _names(keys: Iterable[Any]) -> str:
    """Keys of a mapping, sorted, as a list in a message (keys of any types)."""
    return f"[{', '.join(sorted(_show(k) for k in keys))}]"


def _num(source: str, where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PlantFileError(source, where, f"expected a number, got {_show(value)}")
    try:
        f = float(value)
    except OverflowError:  # an integer beyond the float range
        f = math.inf
    if not math.isfinite(f):
        raise PlantFileError(source, where, f"expected a finite number, got {_show(value)}")
    return f


def _ident(source: str, where: str, value: Any) -> str:
    text = ""
    if not isinstance(value, bool) and isinstance(value, (str, int)):
        try:
            text = str(value)
        except ValueError:  # an integer too long to write out
            pass
    if text.strip() == "":
        raise PlantFileError(source, where, f"expected a non-empty id (string), got "
                             f"{_show(value)}")
    return text


def _text(source: str, where: str, value: Any, default: str) -> str:
    """A free-text field (``name``, ``description``): any scalar; empty: ``default``."""
    if not value:
        return default
    if not isinstance(value, (list, Mapping)):
        try:
            return str(value)
        except ValueError:  # an integer too long to write out
            pass
    raise PlantFileError(source, where, f"expected text, got {_show(value)}")


def _list(source: str, where: str, value: Any, required: bool = True) -> list:
    if value is None and not required:
        return []
    if not isinstance(value, list):
        raise PlantFileError(source, where, f"expected a list, got {type(value).__name__}")
    return value


def _mapping(source: str, where: str, value: Any) -> Mapping:
    if not isinstance(value, Mapping):
        raise PlantFileError(source, where, f"expected a mapping, got {_show(value)}")
    return value


_LONG_LANE_BUCKETS = 256  # see _check_no_hidden_crossings
_TOP_KEYS = {"name", "description", "nodes", "lanes", "stations", "routes", "fleet", "params"}
_PARAM_KEYS = ("speed_mps", "safety_distance_m", "agv_length_m", "agv_width_m")
_FLEET_KEYS = {"id", "route", "start", "start_offset_m", "agv_length_m", "agv_width_m"}


def plant_from_dict(data: Any, source: str = "<memory>") -> Plant:
    """Build and validate a :class:`Plant` from the parsed YAML document ``data``.

    Raises:
        PlantFileError: with the file, the field (``lanes[3].to``) and the bad value.
    """
    data = _mapping(source, "top level", data)
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise PlantFileError(
            source, "top level", f"unknown key(s) {_names(unknown)}; known: {sorted(_TOP_KEYS)}"
        )
    name = _text(source, "name", data.get("name"), Path(source).stem)
    g = _nodes(source, data.get("nodes"))
    via = _lanes(source, data.get("lanes"), g)
    stations = _stations(source, data.get("stations"), g)
    routes = _routes(source, data.get("routes"), g, via)
    fleet = _fleet(source, data.get("fleet"), routes)
    params = _params(source, data.get("params"))
    plant = Plant(
        name=name,
        graph=g,
        stations=stations,
        routes=routes,
        fleet=fleet,
        params=params,
        description=_text(source, "description", data.get("description"), ""),
        source=source,
    )
    _check_no_hidden_crossings(plant)
    _check_bodies_fit(plant)
    _check_start_offsets(plant)
    return plant


def _nodes(source: str, items: Any) -> nx.DiGraph:
    """The ``nodes`` section: a graph of the nodes with their ``x``, ``y`` (m)."""
    g = nx.DiGraph()
    for i, nd in enumerate(_list(source, "nodes", items)):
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
    return g


def _lanes(source: str, items: Any, g: nx.DiGraph) -> dict[tuple[NodeId, NodeId], tuple]:
    """The ``lanes`` section: adds each lane (both directions if ``two_way``) to ``g``.

    A one-way lane with ``offset_m`` runs that far to the right of the straight line from its
    ``from`` node to its ``to`` node (negative: to the left): two opposite lanes between the
    same nodes with offsets make a double lane. It is built as a lane change out of the node
    (a lane of ``|offset_m|`` at right angles), the parallel lane between two nodes of its
    own, ``'<from>~<to>#1'`` and ``'<from>~<to>#2'``, and a lane change back; routes that
    name the lane go through them.

    Returns:
        ``(from, to)`` -> the two nodes of its own, for every lane with an offset.
    """
    via: dict[tuple[NodeId, NodeId], tuple] = {}
    for i, ln in enumerate(_list(source, "lanes", items)):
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
        length = _lane_length(source, where, ln, g, u, v)
        two_way = ln.get("two_way", False)
        if not isinstance(two_way, bool):
            raise PlantFileError(
                source, f"{where}.two_way", f"expected true/false, got {_show(two_way)}"
            )
        offset = _num(source, f"{where}.offset_m", ln.get("offset_m", 0.0))
        if offset and two_way:
            raise PlantFileError(
                source, f"{where}.offset_m", f"{offset} m on a two-way lane (one track for "
                "both directions); give each direction a one-way lane of its own with an offset")
        pairs = [(u, v), (v, u)] if two_way else [(u, v)]
        for a, b in pairs:
            if g.has_edge(a, b) or (a, b) in via:
                raise PlantFileError(source, where, f"duplicate lane {a!r} -> {b!r}")
            if offset:
                via[(a, b)] = _offset_lane(source, where, g, a, b, offset, length)
            else:
                g.add_edge(a, b, length_m=length)
    if g.number_of_edges() == 0:
        raise PlantFileError(source, "lanes", "the plant has no lanes")
    for u, v in g.edges:
        if g.has_edge(v, u) and abs(g.edges[u, v]["length_m"] - g.edges[v, u]["length_m"]) > 1e-6:
            raise PlantFileError(
                source, "lanes", f"the two directions of aisle {u!r} <-> {v!r} differ in length"
            )
    return via


def _offset_lane(source: str, where: str, g: nx.DiGraph, u: NodeId, v: NodeId, offset: float,
                 length: float) -> tuple[NodeId, NodeId]:
    """Nodes and lanes of lane ``u -> v`` run ``offset`` m to its right (see :func:`_lanes`)."""
    (ux, uy), (vx, vy) = (g.nodes[u]["x"], g.nodes[u]["y"]), (g.nodes[v]["x"], g.nodes[v]["y"])
    d = math.hypot(vx - ux, vy - uy)
    if not 1e-9 < d < math.inf:
        raise PlantFileError(source, f"{where}.offset_m", f"lane {u!r} -> {v!r} has no "
                             f"direction to offset it from ({u!r} and {v!r} are {d} m apart); "
                             "move its nodes apart, or drop offset_m")
    nx_, ny_ = (vy - uy) / d * offset, -(vx - ux) / d * offset  # right of u -> v, scaled
    if not all(math.isfinite(c) for c in (ux + nx_, uy + ny_, vx + nx_, vy + ny_)):
        raise PlantFileError(source, f"{where}.offset_m", f"{offset} m puts the lane beyond "
                             "the range of coordinates; give a smaller offset")
    a, b = f"{u}~{v}#1", f"{u}~{v}#2"
    for n in (a, b):
        if n in g:
            raise PlantFileError(source, f"{where}.offset_m", f"node id {n!r} (the offset "
                                 "lane's own) is taken; rename that node")
    g.add_node(a, x=ux + nx_, y=uy + ny_)
    g.add_node(b, x=vx + nx_, y=vy + ny_)
    g.add_edge(u, a, length_m=abs(offset))
    g.add_edge(a, b, length_m=length)
    g.add_edge(b, v, length_m=abs(offset))
    return a, b


def _lane_length(source: str, where: str, ln: Mapping, g: nx.DiGraph, u: NodeId, v: NodeId
                 ) -> float:
    """A lane's ``length_m`` (default: the straight distance), at least that distance."""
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
    return length


def _stations(source: str, items: Any, g: nx.DiGraph) -> dict[str, NodeId]:
    """The ``stations`` section: station id → node, every station reachable from every other."""
    stations: dict[str, NodeId] = {}
    for i, st in enumerate(_list(source, "stations", items, required=False)):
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
    return stations


def _routes(source: str, items: Any, g: nx.DiGraph,
            via: Mapping[tuple[NodeId, NodeId], tuple] | None = None) -> dict[str, Route]:
    """The ``routes`` section: route id → :class:`Route`, every hop along a lane (a lane with
    an offset: through its own nodes, which the route's ``nodes`` then include)."""
    via = via or {}
    routes: dict[str, Route] = {}
    for i, rt in enumerate(_list(source, "routes", items, required=False)):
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
            if not g.has_edge(a, b) and (a, b) not in via:
                raise PlantFileError(
                    source, f"{where}.nodes[{j}]", f"no lane from {a!r} to {b!r} on route {rid!r}"
                )
        full = [nodes[0]]
        for a, b in hops:
            full += [*via.get((a, b), ()), b]
        routes[rid] = Route(rid, tuple(full[:-1] if loop else full), loop, priority)
    return routes


def _fleet(source: str, items: Any, routes: Mapping[str, Route]) -> tuple[FleetEntry, ...]:
    """The ``fleet`` section: each AGV on a known route, starting at a node of it."""
    fleet = []
    seen_agv: set[str] = set()
    for i, fe in enumerate(_list(source, "fleet", items, required=False)):
        where = f"fleet[{i}]"
        fe = _mapping(source, where, fe)
        extra = set(fe) - _FLEET_KEYS
        if extra:
            raise PlantFileError(source, where,
                                 f"unknown key(s) {_names(extra)}; known: {sorted(_FLEET_KEYS)}")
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
        size = {}
        for key in ("agv_length_m", "agv_width_m"):
            if key in fe:
                size[key] = _num(source, f"{where}.{key}", fe[key])
                if size[key] <= 0:
                    raise PlantFileError(source, f"{where}.{key}", f"must be > 0, got {fe[key]}")
        offset = _num(source, f"{where}.start_offset_m", fe.get("start_offset_m", 0.0))
        if offset < 0:
            raise PlantFileError(source, f"{where}.start_offset_m", f"must be >= 0, got {offset}")
        fleet.append(FleetEntry(aid, rid, start, **size, start_offset_m=offset))
    return tuple(fleet)


def _params(source: str, section: Any) -> PlantParams:
    """The ``params`` section (optional): vehicle parameters, each > 0."""
    if section is None:
        return PlantParams()
    p = _mapping(source, "params", section)
    kw = {}
    for key in _PARAM_KEYS:
        if key in p:
            val = _num(source, f"params.{key}", p[key])
            if val <= 0:
                raise PlantFileError(source, f"params.{key}", f"must be > 0, got {val}")
            kw[key] = val
    extra = set(p) - set(_PARAM_KEYS)
    if extra:
        raise PlantFileError(source, "params", f"unknown key(s) {_names(extra)}; known: "
                             f"{list(_PARAM_KEYS)}")
    return PlantParams(**kw)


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
    # Bucket lanes by bounding box on a coarse grid to avoid comparing every pair. A lane over
    # more than _LONG_LANE_BUCKETS buckets (far-flung coordinates) is compared with every lane:
    # walking its buckets could take forever.
    cell, long_lanes = 10.0, []
    buckets: dict[tuple[int, int], list[int]] = {}
    for k, ((x1, y1), (x2, y2)) in enumerate(pts):
        gx0, gx1 = int(math.floor(min(x1, x2) / cell)), int(math.floor(max(x1, x2) / cell))
        gy0, gy1 = int(math.floor(min(y1, y2) / cell)), int(math.floor(max(y1, y2) / cell))
        if (gx1 - gx0 + 1) * (gy1 - gy0 + 1) > _LONG_LANE_BUCKETS:
            long_lanes.append(k)
            continue
        for gx in range(gx0, gx1 + 1):
            for gy in range(gy0, gy1 + 1):
                buckets.setdefault((gx, gy), []).append(k)

    def pairs():  # lane indexes (a < b) that may cross: in one bucket, or one of them long
        for members in buckets.values():  # each in lane order
            for i in range(len(members)):
                for j in range(i + 1, len(members)):
                    yield members[i], members[j]
        for a in long_lanes:
            for b in range(len(lanes)):
                if b != a:
                    yield min(a, b), max(a, b)

    checked: set[tuple[int, int]] = set()
    for a, b in pairs():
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


def _check_bodies_fit(plant: Plant) -> None:
    """Refuse a safety distance below what the bodies need
    (:func:`~.plant_model.required_centre_distance`, for the two largest bodies; the
    ``params`` body counts twice, since AGVs outside the fleet section have it)."""
    src, d = plant.source, plant.params.safety_distance_m
    bodies = [("params", plant.params.footprint)] * 2 + [
        (f"fleet[{i}]", plant.footprint(fe.agv_id)) for i, fe in enumerate(plant.fleet)
        if fe.agv_length_m is not None or fe.agv_width_m is not None]
    bodies.sort(key=lambda b: -b[1].diagonal_m)
    (where_a, a), (where_b, b) = bodies[0], bodies[1]
    need = required_centre_distance(a, b)
    if d < need - 1e-9:
        raise PlantFileError(
            src, "params.safety_distance_m",
            f"{d} m is below the {need:.3f} m between centres that the bodies need: a "
            f"{_size(a)} body ({where_a}) and a {_size(b)} body ({where_b}) can touch at a "
            f"centre distance under half the sum of their diagonals ({a.diagonal_m:.3f} m, "
            f"{b.diagonal_m:.3f} m) when they turn towards each other; raise "
            f"safety_distance_m to at least {need:.3f} m or make the AGVs smaller")


def _check_start_offsets(plant: Plant) -> None:
    """A mid-lane start must lie on the AGV's route: before its end (a loop: within one lap)."""
    for i, fe in enumerate(plant.fleet):
        if fe.start_offset_m <= 0:
            continue
        total = sum(plant.graph.edges[u, v]["length_m"]
                    for u, v in plant.route_hops(fe.route, fe.start))
        if fe.start_offset_m >= total - 1e-9:
            raise PlantFileError(
                plant.source, f"fleet[{i}].start_offset_m",
                f"{fe.start_offset_m} m is not on route {fe.route!r} after node {fe.start!r} "
                f"({total:g} m {'round' if plant.routes[fe.route].loop else 'to its end'}); "
                "give a smaller offset")


def check_fleet_starts(plant: Plant) -> list[PlantFileError]:
    """Why the plant's fleet cannot start safely (empty when it can): two AGVs on one start
    node, or two starts closer than the safety distance in the plane (the planner would
    only ever hold). ``agv-fleet plants check`` reports each as an error; the simulator
    refuses such a fleet."""
    src, d = plant.source, plant.params.safety_distance_m
    out = []
    if len(plant.fleet) < 2:
        return out
    from scipy.spatial import cKDTree

    def where(fe: FleetEntry) -> str:
        return f"node {fe.start!r}" + (f" + {fe.start_offset_m:g} m" if fe.start_offset_m
                                       else "")

    pts = [plant.start_xy(fe) for fe in plant.fleet]
    for j, i in sorted(cKDTree(pts).query_pairs(d)):  # j < i
        gap = math.dist(pts[i], pts[j])
        a, b = plant.fleet[j], plant.fleet[i]
        if gap <= 1e-9:
            out.append(PlantFileError(
                src, f"fleet[{i}].start",
                f"AGV {b.agv_id!r} starts on {where(b)}, where AGV {a.agv_id!r} (fleet[{j}]) "
                "starts; give each AGV its own start"))
        elif gap < d - 1e-9:
            out.append(PlantFileError(
                src, f"fleet[{i}].start",
                f"AGV {b.agv_id!r} starts on {where(b)}, {gap:.3f} m in the plane from the "
                f"start ({where(a)}) of AGV {a.agv_id!r} (fleet[{j}]), below the safety "
                f"distance of {d} m between centres; start it elsewhere"))
    return out


def _size(f: Footprint) -> str:
    return f"{f.length_m:g} x {f.width_m:g} m"


def load_plant(path: str | Path) -> Plant:
    """Load a plant from a YAML file (``*.yaml``/``*.yml``) or a MovingAI grid map (``*.map``).

    Raises:
        PlantFileError: the file does not exist, is not text, does not parse, or fails
            validation (naming the file, the field and the bad value).
        OSError: the file exists but cannot be read (a folder, no permission).
    """
    path = Path(path)
    if not path.exists():
        raise PlantFileError(str(path), "file", "does not exist")
    try:
        if path.suffix == ".map":
            return load_movingai_map(path)
        text = path.read_text()
    except UnicodeDecodeError as exc:
        raise PlantFileError(str(path), "file", f"is not a text file ({exc.reason} at byte "
                             f"{exc.start}); give a plant YAML file or a MovingAI .map") \
            from None
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise PlantFileError(str(path), "YAML", f"cannot parse: {exc}") from None
    except RecursionError:
        raise PlantFileError(str(path), "YAML", "cannot parse: nested too deeply") from None
    except ValueError as exc:  # a scalar YAML resolves but cannot build (2024-13-45, 0x...)
        raise PlantFileError(str(path), "YAML", f"cannot parse: a value YAML cannot build "
                             f"({exc}); quote it to make it a string, or fix it") from None
    return plant_from_dict(data, source=str(path))
