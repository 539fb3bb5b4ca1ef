"""Plant model: the lane graph of a site, its stations, routes and default fleet.

A plant is a directed graph whose nodes carry (x, y) in metres and whose edges are lanes with a
length in metres. A two-way aisle is two directed lanes between the same nodes; they share one
physical lane (DESIGN.md §2). Plants are loaded and validated by :mod:`.plant` (YAML) and
:mod:`.movingai` (MovingAI grid maps), or generated (:mod:`.generators`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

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


#: An AGV's width when the plant file gives only its length: 0.6 x the length (the paper's
#: 1.0 m AGVs are then 0.6 m wide, a common size for small tugger and unit-load AGVs).
DEFAULT_WIDTH_RATIO = 0.6


@dataclass(frozen=True)
class Footprint:
    """An AGV's body in the plane: a rectangle ``length_m`` long (along its heading) and
    ``width_m`` wide, centred on its position."""

    length_m: float
    width_m: float

    @property
    def diagonal_m(self) -> float:
        """The body's diagonal (m): twice the distance from its centre to a corner."""
        return math.hypot(self.length_m, self.width_m)


def required_centre_distance(a: Footprint, b: Footprint) -> float:
    """The smallest centre distance (m) at which bodies ``a`` and ``b`` cannot touch in any
    headings: half the sum of their diagonals (each body lies in the disc of half its
    diagonal round its centre, and two corners can point at each other)."""
    return 0.5 * (a.diagonal_m + b.diagonal_m)


@dataclass(frozen=True)
class FleetEntry:
    """An AGV of the plant's default fleet: which route it runs and where it starts
    (``start_offset_m`` metres along its route after node ``start``: mid-lane), and
    optionally its own body size (else the plant's ``params``)."""

    agv_id: str
    route: str
    start: NodeId
    agv_length_m: float | None = None
    agv_width_m: float | None = None
    start_offset_m: float = 0.0


@dataclass(frozen=True)
class PlantParams:
    """Vehicle parameters a plant file may set (defaults follow the paper).

    Attributes:
        speed_mps: cruise speed (m/s); cells are ``speed · dt`` long.
        safety_distance_m: the **smallest allowed distance between the centres of two AGVs
            in the plane**, at every instant (AGVs move in straight lines between cell
            centres). Closer is a near miss; bodies overlapping is a collision. A plant file
            is refused when it is below what the bodies need,
            :func:`required_centre_distance` (half the sum of the two diagonals), so that
            AGVs that keep it can never touch whatever their headings; the body clearance
            it guarantees is that margin (``agv-fleet plants check`` prints it). On a
            straight lane it is the old distance along the lane (1.5 m: 3 cells of 0.5 m).
        agv_length_m, agv_width_m: the body (m) of every AGV without its own size in the
            fleet section; the width defaults to ``DEFAULT_WIDTH_RATIO`` x the length.
    """

    speed_mps: float = 0.5
    safety_distance_m: float = 1.5
    agv_length_m: float = 1.0
    agv_width_m: float | None = None

    def __post_init__(self):
        if self.agv_width_m is None:  # frozen: set the documented default once
            object.__setattr__(self, "agv_width_m", DEFAULT_WIDTH_RATIO * self.agv_length_m)

    @property
    def footprint(self) -> Footprint:
        return Footprint(self.agv_length_m, self.agv_width_m)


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

    def footprint(self, agv_id: str) -> Footprint:
        """The body of AGV ``agv_id``: its own size from the fleet section where it has one,
        else the plant's ``params`` (also for AGVs not in the fleet section)."""
        fp = self.params.footprint
        for fe in self.fleet:
            if fe.agv_id == agv_id:
                length = fe.agv_length_m if fe.agv_length_m is not None else fp.length_m
                width = fe.agv_width_m if fe.agv_width_m is not None else (
                    fp.width_m if fe.agv_length_m is None else DEFAULT_WIDTH_RATIO * length)
                return Footprint(length, width)
        return fp

    def route_hops(self, route: str, start: NodeId) -> list[tuple[NodeId, NodeId]]:
        """The lanes of route ``route`` from node ``start`` on (a loop once round)."""
        r = self.routes[route]
        k = r.nodes.index(start)
        nodes = r.nodes[k:] + (r.nodes[:k + 1] if r.loop else ())
        return list(zip(nodes, nodes[1:]))

    def start_xy(self, entry: FleetEntry) -> tuple[float, float]:
        """Where AGV ``entry`` starts (m): ``start_offset_m`` along its route after its start
        node (lanes taken as straight between their nodes)."""
        left = entry.start_offset_m
        for u, v in self.route_hops(entry.route, entry.start):
            length = self.graph.edges[u, v]["length_m"]
            if left < length - 1e-9 or left <= 1e-9:
                (ux, uy), (vx, vy) = self.xy(u), self.xy(v)
                f = left / length
                return ux + f * (vx - ux), uy + f * (vy - uy)
            left -= length
        return self.xy(entry.start)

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
