"""Plant model: the lane graph of a site, its stations, routes and default fleet.

A plant is a directed graph whose nodes carry (x, y) in metres and whose edges are lanes with a
length in metres. A two-way aisle is two directed lanes between the same nodes; they share one
physical lane (DESIGN.md §2). Plants are loaded and validated by :mod:`.plant` (YAML) and
:mod:`.movingai` (MovingAI grid maps), or generated (:mod:`.generators`).
"""

from __future__ import annotations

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
