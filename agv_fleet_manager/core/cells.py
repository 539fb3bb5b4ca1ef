"""Discretisation of a plant into cells of ``v·dt`` metres (DESIGN.md §2).

Every plant node is a cell; every physical lane of length L is cut into ``n = L / cell`` steps,
giving ``n - 1`` interior cells shared by both directions of a two-way aisle. An AGV occupies
one cell per time step and moves at most one cell per step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .plant_model import NodeId, Plant, PlantFileError

#: nearest_cell's hint: the cells within this (m) of the hinted cell are measured first
NEAR_HINT_M = 1.5

CellId = int


@dataclass(frozen=True)
class CellLocation:
    """Where a cell is on the plant: on physical lane ``u``-``v`` at ``offset_m`` from ``u``.

    Node cells have ``v is None`` and ``offset_m == 0``.
    """

    u: NodeId
    v: NodeId | None
    offset_m: float


class CellGraph:
    """The plant cut into cells.

    Attributes:
        cell_length_m: length of one cell (m), ``speed · dt``.
        xy: ``(N, 2)`` array of cell centres (m).
        node_cell: plant node → its cell.
        lane_cells: directed lane ``(u, v)`` → cells from ``u`` to ``v`` inclusive.
        locations: per cell, its :class:`CellLocation`.
        cache: per-plant precomputations of other core modules, keyed by them (e.g.
            :func:`.clearance.plane_conflicts`); computed once, on first use.
    """

    def __init__(self, plant: Plant, cell_length_m: float, tolerance: float = 0.25):
        if not cell_length_m > 0:
            raise ValueError(f"cell_length_m must be > 0, got {cell_length_m!r}")
        self.plant = plant
        self.cell_length_m = float(cell_length_m)
        nodes = list(plant.graph.nodes)
        self.node_cell: dict[NodeId, CellId] = {n: i for i, n in enumerate(nodes)}
        xy: list[tuple[float, float]] = [plant.xy(n) for n in nodes]
        locations: list[CellLocation] = [CellLocation(n, None, 0.0) for n in nodes]
        self.lane_cells: dict[tuple[NodeId, NodeId], tuple[CellId, ...]] = {}
        undirected_edges: list[tuple[int, int]] = []
        for u, v in plant.physical_lanes():
            length = (
                plant.graph.edges[u, v]["length_m"]
                if plant.graph.has_edge(u, v)
                else plant.graph.edges[v, u]["length_m"]
            )
            n = int(round(length / self.cell_length_m))
            if n < 1 or abs(n * self.cell_length_m - length) > tolerance * self.cell_length_m:
                raise PlantFileError(
                    plant.source,
                    f"lane {u!r}-{v!r}",
                    f"length {length} m is not a whole number of cells of "
                    f"{self.cell_length_m} m (speed x dt); change the lane length, the speed "
                    "or dt",
                )
            (ux, uy), (vx, vy) = plant.xy(u), plant.xy(v)
            seq = [self.node_cell[u]]
            for k in range(1, n):
                f = k / n
                xy.append((ux + f * (vx - ux), uy + f * (vy - uy)))
                locations.append(CellLocation(u, v, f * length))
                seq.append(len(xy) - 1)
            seq.append(self.node_cell[v])
            for a, b in zip(seq, seq[1:]):
                undirected_edges.append((a, b))
            if plant.graph.has_edge(u, v):
                self.lane_cells[(u, v)] = tuple(seq)
            if plant.graph.has_edge(v, u):
                self.lane_cells[(v, u)] = tuple(reversed(seq))
        self.xy = np.asarray(xy, dtype=float)
        self.locations: tuple[CellLocation, ...] = tuple(locations)
        self.num_cells = len(xy)
        # Undirected cell adjacency (CSR), for footprints measured along lanes and through
        # intersections.
        e = np.asarray(undirected_edges, dtype=np.int64).reshape(-1, 2)
        both = np.concatenate([e, e[:, ::-1]])
        order = np.lexsort((both[:, 1], both[:, 0]))
        both = both[order]
        self.adj_indptr = np.searchsorted(both[:, 0], np.arange(self.num_cells + 1))
        self.adj_indices = both[:, 1].copy()
        # Directed one-cell moves allowed by the lane directions.
        moves = set()
        for seq in self.lane_cells.values():
            moves.update(zip(seq, seq[1:]))
        self.directed_moves: frozenset[tuple[CellId, CellId]] = frozenset(moves)
        self._balls: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._approaches: dict = {}
        self._kdtree = None
        self._xy_list: list | None = None
        self._around: list[list[int]] | None = None  # nearest_cell's hint: cells near each
        self.cache: dict = {}

    # -- geometry helpers ---------------------------------------------------------------------

    def neighbours(self, c: CellId) -> np.ndarray:
        return self.adj_indices[self.adj_indptr[c] : self.adj_indptr[c + 1]]

    def balls(self, radius: int) -> tuple[np.ndarray, np.ndarray]:
        """CSR ``(indptr, indices)`` of all cells within ``radius`` cells of each cell (BFS
        along lanes and through intersections), including the cell itself."""
        if radius in self._balls:
            return self._balls[radius]
        from scipy.sparse import csr_matrix, identity

        n = self.num_cells
        step = csr_matrix(
            (np.ones(len(self.adj_indices), dtype=np.int32), self.adj_indices, self.adj_indptr),
            shape=(n, n),
        ) + identity(n, dtype=np.int32, format="csr")
        reach = identity(n, dtype=np.int32, format="csr")
        for _ in range(radius):  # (A + I)^r: every cell within r steps
            reach = reach @ step
            reach.data[:] = 1
        reach = reach.tocsr()
        reach.sort_indices()
        out = (reach.indptr.astype(np.int64), reach.indices.astype(np.int64))
        self._balls[radius] = out
        return out

    def merge_approaches(self, radius: int) -> list[np.ndarray]:
        """Per node where two or more lanes come in (merges and crossings): that node's cell and
        the last ``radius`` cells of every lane leading into it. Computed once per radius."""
        hit = self._approaches.get(radius)
        if hit is not None:
            return hit
        g = self.plant.graph
        zones = []
        for node in g.nodes:
            if g.in_degree(node) < 2:
                continue
            members = {self.node_cell[node]}
            for u in g.predecessors(node):
                seq = self.lane_cells[(u, node)]
                members.update(seq[max(0, len(seq) - 1 - radius) :])
            zones.append(np.array(sorted(members), dtype=np.int64))
        self._approaches[radius] = zones
        return zones

    def merge_zone_index(self, radius: int) -> tuple[np.ndarray, np.ndarray, int]:
        """CSR from cell to the merge zones it belongs to: ``(ptr, zone_ids, n_zones)``."""
        key = ("index", radius)
        hit = self._approaches.get(key)
        if hit is not None:
            return hit
        zones = self.merge_approaches(radius)
        sizes = [len(z) for z in zones]
        zcells = np.concatenate(zones) if zones else np.empty(0, np.int64)
        zid = np.repeat(np.arange(len(zones)), sizes)
        order = np.argsort(zcells, kind="stable")
        ptr = np.searchsorted(zcells[order], np.arange(self.num_cells + 1))
        out = (ptr, zid[order], len(zones))
        self._approaches[key] = out
        return out

    def path_cells(self, nodes: Sequence[NodeId], loop: bool = False) -> tuple[CellId, ...]:
        """Cells along consecutive plant nodes (each hop a lane). A loop omits the repeated
        start cell at the end."""
        hops = list(zip(nodes, list(nodes[1:]) + ([nodes[0]] if loop else [])))
        out: list[CellId] = [self.node_cell[nodes[0]]]
        for a, b in hops:
            try:
                seq = self.lane_cells[(a, b)]
            except KeyError:
                raise ValueError(f"no lane from {a!r} to {b!r}") from None
            out.extend(seq[1:])
        if loop:
            out.pop()
        return tuple(out)

    def cells_along(self, hops: Sequence[tuple[NodeId, NodeId]], offset_m: float) -> int:
        """How many cells ``offset_m`` metres are along the lanes ``hops``.

        Raises:
            PlantFileError: the offset does not fall on a cell.
        """
        k, left = 0, float(offset_m)
        for u, v in hops:
            seq = self.lane_cells[(u, v)]
            length = self.plant.graph.edges[u, v]["length_m"]
            if left >= length - 1e-9:
                k, left = k + len(seq) - 1, left - length
                continue
            step = length / (len(seq) - 1)
            j = int(round(left / step))
            if abs(j * step - left) > 1e-6:
                raise PlantFileError(
                    self.plant.source, "start_offset_m",
                    f"{offset_m} m is not on a cell (lane {u!r} -> {v!r} has cells every "
                    f"{step:g} m); give a multiple of the cell length")
            return k + j
        return k

    def cell_along(self, hops: Sequence[tuple[NodeId, NodeId]], offset_m: float) -> CellId:
        """The cell ``offset_m`` metres along the lanes ``hops`` (a mid-lane start).

        Raises:
            PlantFileError: the offset does not fall on a cell.
        """
        k = self.cells_along(hops, offset_m)
        seq = [self.lane_cells[hops[0]][0]] + [c for h in hops for c in self.lane_cells[h][1:]]
        return seq[k]

    def xy_list(self) -> list[list[float]]:
        """``xy`` as Python floats, per cell (built once): for code that reads many cells'
        positions one by one (numpy's scalar indexing is slow there)."""
        if self._xy_list is None:
            self._xy_list = self.xy.tolist()
        return self._xy_list

    def _nearest_around(self, x: float, y: float, near: int) -> tuple[CellId, float] | None:
        """The nearest cell among those within NEAR_HINT_M of ``near`` if it is the nearest
        of all, else None. Exact: a cell farther than R from ``near`` is farther than R − h
        from the point (h: its distance to ``near``), so a best distance at most R − h wins;
        a tie (two cells as near, to 1e-9 m) is left to the tree, which decides ties its
        own way."""
        if self._around is None:
            self._around = [sorted(map(int, b)) for b in
                            self.kdtree().query_ball_point(self.xy, NEAR_HINT_M)]
        xs = self.xy_list()
        cx, cy = xs[near]
        h = math.sqrt((x - cx) * (x - cx) + (y - cy) * (y - cy))
        best = second = math.inf
        at = -1
        for c in self._around[near]:
            px, py = xs[c]
            d = math.sqrt((px - x) * (px - x) + (py - y) * (py - y))
            if d < best:
                best, second, at = d, best, c
            elif d < second:
                second = d
        if at < 0 or best > NEAR_HINT_M - h - 1e-9 or second <= best + 1e-9:
            return None
        return at, best

    def kdtree(self):
        """A ``scipy.spatial.cKDTree`` of the cells' positions (built once)."""
        if self._kdtree is None:
            from scipy.spatial import cKDTree

            self._kdtree = cKDTree(self.xy)
        return self._kdtree

    def nearest_cell(self, x: float, y: float, near: CellId | None = None
                     ) -> tuple[CellId, float]:
        """The cell nearest to (x, y) and its distance (m). ``near``: a cell it is likely
        near (where an AGV was last): then the cells within NEAR_HINT_M of it are measured
        first, and they answer when one of them is provably the nearest of all, without a
        tree query (the planner places a thousand states a second)."""
        if near is not None and 0 <= near < self.num_cells:
            hit = self._nearest_around(float(x), float(y), int(near))
            if hit is not None:
                return hit
        d, i = self.kdtree().query([x, y])
        if i >= len(self.xy):  # so far off that the tree's squared distance overflows
            i = int(np.argmin(np.hypot(self.xy[:, 0] - x, self.xy[:, 1] - y)))
            return i, math.inf
        return int(i), float(d)
