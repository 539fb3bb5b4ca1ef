"""Conflicts in the plane: which cells, and which one-step moves, bring two AGVs closer than
the safety distance (DESIGN.md §2, issue 14). Computed once per plant and safety distance.

The rule (see :class:`~.plant_model.PlantParams`): two AGVs conflict when their centres come
closer than the safety distance ``d`` in the plane at any instant, AGVs moving in straight
lines between cell centres at one cell per step. The plant check makes ``d`` at least what
the bodies need (:func:`~.plant_model.required_centre_distance`), so keeping ``d`` between
centres keeps the oriented bodies apart whatever their headings; a rule on centres needs no
heading, which a cell does not have where lanes meet (an AGV on a node may face any lane).

The (t, cell) index of :mod:`.conflicts` turns the rule into cliques (sets of candidates of
which at most one may be chosen) in three families, each resource a set of cells (or moves)
that pairwise conflict, so nothing safe is forbidden, and every conflicting pair sharing one,
so nothing unsafe is allowed:

* **lane balls** of radius ``r`` cells (:meth:`~.cells.CellGraph.balls`), the paper's
  footprint, with ``r`` the largest radius for which any two cells of a ball are closer
  than ``d`` (``2 r s < d``, ``s`` the longest cell step): exact, and they cover every
  conflicting pair up to ``2 r`` cells apart along the lanes;
* **cell cliques**: an edge clique cover of the conflicting cell pairs that no ball covers
  (corners, crossings, merges, neighbouring lanes: close in the plane, far along lanes);
* **move cliques**: the same for one-step moves (a hold is a move too) whose closest
  approach between two steps is below ``d`` while neither end is (passing, crossing,
  swapping): the half-step check, exact for straight moves.

Cell pairs come from a k-d tree over cell centres (neighbours within ``d``) and move pairs
from one over move midpoints (within ``d`` plus the longest step); the greedy clique cover
then runs over the few uncovered pairs only. Nothing here loops over all pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .cells import CellGraph

#: closer than ``d − EPS_M`` is a conflict (the validator, independent, allows 1e-6 m).
EPS_M = 1e-9


@dataclass(frozen=True)
class PlaneConflicts:
    """The plane rule for one plant and safety distance, as index data.

    Attributes:
        safety_distance_m: ``d``.
        ball_radius: ``r``: lane balls of this radius are exact (see the module docstring).
        near_ptr, near_idx: CSR: per cell, the cells whose centres are closer than ``d``
            (itself included), sorted.
        cell_ptr, cell_clique: CSR: per cell, the cell cliques it belongs to.
        cell_cliques: number of cell cliques.
        move_codes: sorted codes ``a * N + b`` of every one-step move ``a -> b`` along a lane
            and every hold ``a -> a`` (N cells).
        move_ptr, move_clique: CSR: per move (index into ``move_codes``), its move cliques.
        move_cliques: number of move cliques.
        uncovered_cell_pairs, uncovered_move_pairs: how many conflicting pairs the balls (and,
            for moves, the cells at both ends) left to the cliques.
    """

    safety_distance_m: float
    ball_radius: int
    near_ptr: np.ndarray
    near_idx: np.ndarray
    cell_ptr: np.ndarray
    cell_clique: np.ndarray
    cell_cliques: int
    move_codes: np.ndarray
    move_ptr: np.ndarray
    move_clique: np.ndarray
    move_cliques: int
    uncovered_cell_pairs: int
    uncovered_move_pairs: int

    def move_index(self, a: np.ndarray, b: np.ndarray, num_cells: int) -> np.ndarray:
        """Index of each move ``a[k] -> b[k]`` in ``move_codes``, −1 where it is not one step
        along a lane (the validator refuses those)."""
        code = a.astype(np.int64) * num_cells + b
        k = np.searchsorted(self.move_codes, code)
        k = np.minimum(k, len(self.move_codes) - 1)
        return np.where(self.move_codes[k] == code, k, -1)


def plane_conflicts(cells: CellGraph, safety_distance_m: float) -> PlaneConflicts:
    """The plane rule's index data for ``cells`` and ``safety_distance_m``, computed once and
    kept in ``cells.cache``.

    Raises:
        ValueError: ``safety_distance_m`` is not a positive number.
    """
    d = float(safety_distance_m)
    if not d > 0:
        raise ValueError(f"safety_distance_m must be > 0, got {safety_distance_m!r}")
    key = ("plane_conflicts", d)
    hit = cells.cache.get(key)
    if hit is None:
        hit = cells.cache[key] = _build(cells, d)
    return hit


def _csr(n: int, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.lexsort((cols, rows))
    rows, cols = rows[order], cols[order]
    return np.searchsorted(rows, np.arange(n + 1)).astype(np.int64), cols.astype(np.int64)


def _longest_step(cells: CellGraph) -> float:
    """The longest distance between two adjacent cells (m)."""
    rows = np.repeat(np.arange(cells.num_cells), np.diff(cells.adj_indptr))
    if not len(rows):
        return 0.0
    return float(np.hypot(*(cells.xy[cells.adj_indices] - cells.xy[rows]).T).max())


def _build(cells: CellGraph, d: float) -> PlaneConflicts:
    N, xy = cells.num_cells, cells.xy
    step = _longest_step(cells)
    r = 0
    while step > 0 and 2 * (r + 1) * step < d - EPS_M:
        r += 1
    # Conflicting cell pairs (p < q): centres closer than d.
    pairs = cKDTree(xy).query_pairs(d, output_type="ndarray").astype(np.int64)
    if len(pairs):
        dist = np.hypot(*(xy[pairs[:, 0]] - xy[pairs[:, 1]]).T)
        pairs = pairs[dist < d - EPS_M]
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    cell_code = np.sort(np.concatenate([pairs[:, 0] * N + pairs[:, 1],
                                        pairs[:, 1] * N + pairs[:, 0]]))
    rows = np.concatenate([np.arange(N), pairs[:, 0], pairs[:, 1]])
    cols = np.concatenate([np.arange(N), pairs[:, 1], pairs[:, 0]])
    near_ptr, near_idx = _csr(N, rows, cols)
    # Pairs within 2r cells along the lanes share a ball.
    if r > 0:
        bptr, bidx = cells.balls(2 * r)
        ball_code = np.repeat(np.arange(N, dtype=np.int64), np.diff(bptr)) * N + bidx
        ball_code.sort()
        covered = _isin_sorted(pairs[:, 0] * N + pairs[:, 1], ball_code)
    else:
        covered = np.zeros(len(pairs), dtype=bool)
    uncovered = pairs[~covered]
    cell_sets = _clique_cover(near_ptr, near_idx, uncovered)
    cell_ptr, cell_clique = _membership(N, cell_sets)
    # Moves: holds and one-step lane moves; closest approach of two of them between steps.
    dm = np.array(sorted(cells.directed_moves), dtype=np.int64).reshape(-1, 2)
    ma = np.concatenate([np.arange(N), dm[:, 0]])
    mb = np.concatenate([np.arange(N), dm[:, 1]])
    order = np.argsort(ma * N + mb)
    ma, mb = ma[order], mb[order]
    move_codes = ma * N + mb
    M = len(move_codes)
    mid = 0.5 * (xy[ma] + xy[mb])
    mp = cKDTree(mid).query_pairs(d + step, output_type="ndarray").astype(np.int64)
    mconf = np.empty((0, 2), np.int64)
    muncov = np.empty((0, 2), np.int64)
    if len(mp):
        i, j = mp[:, 0], mp[:, 1]
        p0 = xy[ma[i]] - xy[ma[j]]
        v = (xy[mb[i]] - xy[ma[i]]) - (xy[mb[j]] - xy[ma[j]])
        vv = np.einsum("ij,ij->i", v, v)
        s = np.clip(-np.einsum("ij,ij->i", p0, v) / np.where(vv > 0, vv, 1.0), 0.0, 1.0)
        dmin = np.hypot(*(p0 + s[:, None] * v).T)
        conflict = dmin < d - EPS_M
        mconf = mp[conflict]
        ends = (_cell_conflict(ma[mconf[:, 0]], ma[mconf[:, 1]], cell_code, N)
                | _cell_conflict(mb[mconf[:, 0]], mb[mconf[:, 1]], cell_code, N))
        muncov = mconf[~ends]
    rows = np.concatenate([mconf[:, 0], mconf[:, 1]])
    cols = np.concatenate([mconf[:, 1], mconf[:, 0]])
    mptr, midx = _csr(M, rows, cols)
    move_sets = _clique_cover(mptr, midx, muncov)
    move_ptr, move_clique = _membership(M, move_sets)
    return PlaneConflicts(d, r, near_ptr, near_idx, cell_ptr, cell_clique, len(cell_sets),
                          move_codes, move_ptr, move_clique, len(move_sets),
                          len(uncovered), len(muncov))


def _isin_sorted(x: np.ndarray, sorted_codes: np.ndarray) -> np.ndarray:
    if not len(sorted_codes):
        return np.zeros(len(x), dtype=bool)
    k = np.minimum(np.searchsorted(sorted_codes, x), len(sorted_codes) - 1)
    return sorted_codes[k] == x


def _cell_conflict(p: np.ndarray, q: np.ndarray, cell_code: np.ndarray, N: int) -> np.ndarray:
    """Cells ``p[k]`` and ``q[k]`` are the same or conflict."""
    return (p == q) | _isin_sorted(p * N + q, cell_code)


def _clique_cover(ptr: np.ndarray, idx: np.ndarray, uncovered: np.ndarray) -> list[list[int]]:
    """Greedy edge clique cover of the pairs ``uncovered`` in the graph ``(ptr, idx)`` (CSR,
    symmetric): each clique starts from a still uncovered pair and grows by the common
    neighbour that covers the most further uncovered pairs, while one covers any."""
    todo = {(int(a), int(b)) if a < b else (int(b), int(a)) for a, b in uncovered}
    adj: dict[int, set[int]] = {}

    def nbrs(v: int) -> set[int]:
        got = adj.get(v)
        if got is None:
            got = adj[v] = set(idx[ptr[v]:ptr[v + 1]].tolist()) - {v}
        return got

    cliques = []
    for u, v in sorted(todo):
        if (u, v) not in todo:
            continue
        clique = [u, v]
        cand = nbrs(u) & nbrs(v)
        while cand:
            best, gain = -1, 0
            for w in sorted(cand):
                g = sum((min(w, m), max(w, m)) in todo for m in clique)
                if g > gain:
                    best, gain = w, g
            if gain == 0:
                break
            clique.append(best)
            cand &= nbrs(best)
        for k, a in enumerate(clique):
            for b in clique[k + 1:]:
                todo.discard((min(a, b), max(a, b)))
        cliques.append(sorted(clique))
    return cliques


def _membership(n: int, sets: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """CSR: per element 0..n−1, the ids of the sets it belongs to."""
    if not sets:
        return np.zeros(n + 1, np.int64), np.empty(0, np.int64)
    members = np.concatenate([np.asarray(s, np.int64) for s in sets])
    ids = np.repeat(np.arange(len(sets), dtype=np.int64), [len(s) for s in sets])
    return _csr(n, members, ids)
