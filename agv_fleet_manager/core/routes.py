"""Route database: cell paths per task, computed once and cached (DESIGN.md §2)."""

from __future__ import annotations

import networkx as nx

from .cells import CellGraph, CellId
from .plant import NodeId


class NoRouteError(ValueError):
    """No lane path between two plant nodes."""


class RouteDatabase:
    """Shortest cell paths between plant nodes and the cells of named loop routes.

    Paths are computed once per (origin, destination) and reused every cycle.
    """

    def __init__(self, cells: CellGraph):
        self.cells = cells
        self.plant = cells.plant
        self._paths: dict[tuple[NodeId, NodeId], tuple[CellId, ...]] = {}
        self._routes: dict[str, tuple[CellId, ...]] = {}
        self.hits = 0
        self.misses = 0

    def shortest(self, origin: NodeId, destination: NodeId) -> tuple[CellId, ...]:
        """Cells from ``origin`` to ``destination`` along the shortest lane path (m).

        Raises:
            NoRouteError: the lanes do not connect the two nodes in that direction.
        """
        key = (origin, destination)
        hit = self._paths.get(key)
        if hit is not None:
            self.hits += 1
            return hit
        self.misses += 1
        for n in key:
            if n not in self.plant.graph:
                raise NoRouteError(f"unknown plant node {n!r}")
        try:
            nodes = nx.shortest_path(self.plant.graph, origin, destination, weight="length_m")
        except nx.NetworkXNoPath:
            raise NoRouteError(
                f"no lane path from {origin!r} to {destination!r} in plant {self.plant.name!r}"
            ) from None
        path = (
            self.cells.path_cells(nodes) if len(nodes) > 1 else (self.cells.node_cell[origin],)
        )
        self._paths[key] = path
        return path

    def loop(self, route_id: str) -> tuple[CellId, ...]:
        """Cells of a named route (a loop omits the repeated start cell)."""
        hit = self._routes.get(route_id)
        if hit is not None:
            return hit
        try:
            route = self.plant.routes[route_id]
        except KeyError:
            raise NoRouteError(
                f"unknown route {route_id!r}; plant {self.plant.name!r} has "
                f"{sorted(self.plant.routes)}"
            ) from None
        cells = self.cells.path_cells(route.nodes, loop=route.loop)
        self._routes[route_id] = cells
        return cells
