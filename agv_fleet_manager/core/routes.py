"""Route database: cell paths per task, computed once and cached (DESIGN.md §2)."""

from __future__ import annotations

import numpy as np

from .cells import CellGraph, CellId
from .plant_model import NodeId


class NoRouteError(ValueError):
    """No lane path between two plant nodes."""


class RouteDatabase:
    """Shortest cell paths between plant nodes and the cells of named loop routes.

    Paths are computed once per (origin, destination) and reused every cycle. Per destination
    one shortest-path tree (Dijkstra on the reversed lane graph, scipy) serves every origin,
    so a large fleet heading to a few hundred stations costs a few hundred tree builds.
    """

    def __init__(self, cells: CellGraph):
        self.cells = cells
        self.plant = cells.plant
        self._paths: dict[tuple[NodeId, NodeId], tuple[CellId, ...]] = {}
        self._routes: dict[str, tuple[CellId, ...]] = {}
        self._trees: dict[NodeId, np.ndarray] = {}
        self._nodes = list(self.plant.graph.nodes)
        self._index = {n: i for i, n in enumerate(self._nodes)}
        self._reverse = None
        self.hits = 0
        self.misses = 0

    def _tree(self, destination: NodeId) -> np.ndarray:
        """next_hop[v]: the node after v on a shortest path from v to ``destination``
        (-9999 where unreachable)."""
        tree = self._trees.get(destination)
        if tree is None:
            from scipy.sparse import csr_matrix
            from scipy.sparse.csgraph import dijkstra

            if self._reverse is None:
                g = self.plant.graph
                u = np.array([self._index[a] for a, _ in g.edges], dtype=np.int64)
                v = np.array([self._index[b] for _, b in g.edges], dtype=np.int64)
                w = np.array([d["length_m"] for _, _, d in g.edges(data=True)])
                n = len(self._nodes)
                self._reverse = csr_matrix((w, (v, u)), shape=(n, n))
            _, pred = dijkstra(self._reverse, indices=self._index[destination],
                               return_predecessors=True)
            tree = pred
            self._trees[destination] = tree
        return tree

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
        nxt = self._tree(destination)
        k = self._index[origin]
        idx = [k]
        dest = self._index[destination]
        while k != dest:
            k = int(nxt[k])
            if k < 0:
                raise NoRouteError(
                    f"no lane path from {origin!r} to {destination!r} in plant "
                    f"{self.plant.name!r}"
                )
            idx.append(k)
        nodes = [self._nodes[i] for i in idx]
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
