"""Conflicts between candidates, from an index of (t, cell) resources (DESIGN.md §2).

Two candidates of different AGVs conflict when their centres come closer than the safety
distance in the plane at some instant of the horizon (issue 14; the rule and why it is on
centres: :mod:`.clearance`). Each candidate claims, at every step t ≥ 1, the lane ball of
radius r around its cell and the cell cliques of its cell, and for every move between steps
t and t+1 (a hold included) the move cliques of that move; a resource claimed by candidates
of two or more AGVs is contested. Contested resources give the ILP's cliques
(Σ_{a ∈ R} q_a ≤ 1) and the QUBO's conflicting pairs, never by comparing all pairs of AGVs.
Beyond the paper, each merge or crossing node's approach is one more resource per step (see
:mod:`.problem`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cells import CellGraph
from .clearance import plane_conflicts
from .types import PlanningConfig


def _unique(x: np.ndarray) -> np.ndarray:
    """Sorted unique values (a sort and a diff: faster than np.unique's hashing here)."""
    if not len(x):
        return x
    s = np.sort(x)
    return s[np.r_[True, s[1:] != s[:-1]]]


class UnsafeSnapshotError(ValueError):
    """The snapshot itself breaks the safety distance: holding in place is not safe either."""

    def __init__(self, pairs: list[tuple[str, str]]):
        self.pairs = pairs
        shown = ", ".join(f"{a}/{b}" for a, b in pairs[:5])
        super().__init__(
            f"AGVs closer than the safety distance at the start of the cycle: {shown}"
            + (f" and {len(pairs) - 5} more" if len(pairs) > 5 else "")
        )


def check_separated(cells: CellGraph, start: np.ndarray, safety_distance_m: float,
                    agv_ids: tuple[str, ...], fixed: np.ndarray | None = None) -> None:
    """Raise if two AGVs' centres are closer than ``safety_distance_m`` in the plane at
    t = 0 (then holding in place is not safe either).

    Args:
        start: ``(n,)`` cell of each AGV.
        fixed: ``(n,)`` AGVs that only hold (fixed obstacles); two of them close together
            are tolerated: nobody moves them, and the route problem drops their conflict
            (:func:`drop_fixed_pairs`).

    Raises:
        UnsafeSnapshotError: naming every pair of AGVs that are too close.
    """
    rule = plane_conflicts(cells, safety_distance_m)
    ptr, idx = rule.near_ptr, rule.near_idx
    sizes = ptr[start + 1] - ptr[start]
    agv = np.repeat(np.arange(len(start)), sizes)
    offs = np.arange(len(agv)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    near = idx[np.repeat(ptr[start], sizes) + offs]  # cells too near each AGV
    at = np.full(cells.num_cells, -1, dtype=np.int64)
    order = np.argsort(start, kind="stable")
    at[start[order]] = order  # one AGV per cell; two on one cell are found below
    bad: set[tuple[int, int]] = set()
    other = at[near]
    for k in np.flatnonzero((other >= 0) & (other != agv)):  # none in a safe snapshot
        i, j = int(agv[k]), int(other[k])
        bad.add((min(i, j), max(i, j)))
    s = start[order]
    for k in np.flatnonzero(s[1:] == s[:-1]):  # two AGVs on one cell
        i, j = int(order[k]), int(order[k + 1])
        bad.add((min(i, j), max(i, j)))
    if fixed is not None:
        bad = {(i, j) for i, j in bad if not (fixed[i] and fixed[j])}
    if bad:
        raise UnsafeSnapshotError(
            [(agv_ids[i], agv_ids[j]) for i, j in sorted(bad)]
        )


@dataclass(frozen=True)
class ConflictIndex:
    """The contested resources of one cycle.

    Attributes:
        conflicts: ``(P, 2)`` conflicting candidate pairs (a < b, different AGVs), unique.
        res_ptr, res_cand: CSR cliques: candidates that claim one contested resource.
        crowded_zones: merge zones left out because the snapshot already has two AGVs in
            them (0 without merge zones).
    """

    conflicts: np.ndarray
    res_ptr: np.ndarray
    res_cand: np.ndarray
    crowded_zones: int


def build_conflicts(cells: CellGraph, config: PlanningConfig, positions: np.ndarray,
                    cand_agv: np.ndarray, agv_ptr: np.ndarray) -> ConflictIndex:
    """Index (t, cell) resources and derive clique constraints and conflicting pairs.

    Args:
        positions: ``(A, K+1)`` cell of each candidate at each step.
        cand_agv: ``(A,)`` AGV of each candidate.
        agv_ptr: ``(n+1,)`` candidates of AGV i are ``agv_ptr[i]:agv_ptr[i+1]``.
    """
    A = len(cand_agv)
    cand_list, key_list, crowded = _resource_claims(cells, config, positions, agv_ptr)
    cand = np.concatenate(cand_list) if cand_list else np.empty(0, np.int64)
    key = np.concatenate(key_list) if key_list else np.empty(0, np.int64)
    # One entry per (resource, candidate): candidates that hold claim the same key twice.
    A64 = np.int64(max(A, 1))
    comb = _unique(key * A64 + cand)
    key, cand = comb // A64, comb % A64
    agv = cand_agv[cand]
    res_ptr = np.zeros(1, np.int64)
    res_cand = np.empty(0, np.int64)
    conflicts = np.empty((0, 2), dtype=np.int64)
    if len(key):
        # Resources claimed by two or more distinct AGVs (contested), as groups of the
        # sorted (key, candidate) list.
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        sizes = np.diff(np.r_[starts, len(key)])
        multi = np.minimum.reduceat(agv, starts) != np.maximum.reduceat(agv, starts)
        g_of = np.repeat(np.arange(len(starts)), sizes)
        sel = np.flatnonzero(multi[g_of])  # elements of contested groups
        if len(sel):
            conflicts = _pairs(cand, agv, starts, sizes, g_of, sel, A64)
            res_ptr, res_cand = _cliques(cand, starts, sizes, multi, A)
    return ConflictIndex(conflicts, res_ptr, res_cand, crowded)


def _expand(ptr: np.ndarray, idx: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(k, members)``: for each ``rows[k]``, every entry of its CSR row."""
    sizes = ptr[rows + 1] - ptr[rows]
    k = np.repeat(np.arange(len(rows)), sizes)
    offs = np.arange(len(k)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    return k, idx[np.repeat(ptr[rows], sizes) + offs]


def _resource_claims(cells: CellGraph, config: PlanningConfig, positions: np.ndarray,
                     agv_ptr: np.ndarray) -> tuple[list, list, int]:
    """``(cand_list, key_list, crowded_zones)``: (candidate, resource key) for every step
    t = 1..K (lane balls, cell cliques, merge zones) and every move t−1 → t (move
    cliques)."""
    K, N = config.horizon_steps, cells.num_cells
    rule = plane_conflicts(cells, config.safety_distance_m)
    ptr, idx = cells.balls(rule.ball_radius)
    cand_list, key_list = [], []
    for t in range(1, K + 1):
        cand, cell = _expand(ptr, idx, positions[:, t])
        cand_list.append(cand)
        key_list.append(t * N + cell)
    base = (K + 1) * N
    if rule.cell_cliques:
        C = rule.cell_cliques
        for t in range(1, K + 1):
            cand, q = _expand(rule.cell_ptr, rule.cell_clique, positions[:, t])
            cand_list.append(cand)
            key_list.append(base + t * C + q)
        base += (K + 1) * C
    if rule.move_cliques:
        C = rule.move_cliques
        for t in range(1, K + 1):
            m = rule.move_index(positions[:, t - 1], positions[:, t], N)
            ok = np.flatnonzero(m >= 0)
            k, q = _expand(rule.move_ptr, rule.move_clique, m[ok])
            cand_list.append(ok[k])
            key_list.append(base + t * C + q)
        base += (K + 1) * C
    crowded_zones = 0
    if config.merge_zones:
        # Cell → zones (CSR), then drop zones already shared at t = 0.
        cptr, zz, Z = cells.merge_zone_index(config.min_separation_cells - 1)
        start = positions[agv_ptr[:-1], 0]
        z_at0 = np.concatenate([zz[cptr[c] : cptr[c + 1]] for c in start]) if len(
            start) else np.empty(0, np.int64)
        crowded = np.flatnonzero(np.bincount(z_at0, minlength=Z) > 1)
        for t in range(1, K + 1):
            cand, z = _expand(cptr, zz, positions[:, t])
            keep = ~np.isin(z, crowded)
            cand_list.append(cand[keep])
            key_list.append(base + t * Z + z[keep])
        crowded_zones = len(crowded)
    return cand_list, key_list, crowded_zones


def _pairs(cand, agv, starts, sizes, g_of, sel, A64) -> np.ndarray:
    """Every pair (e, f) of elements of one contested group, e before f, of different AGVs,
    unique: candidates are sorted within a group, so cand[e] < cand[f]."""
    offset = sel - starts[g_of[sel]]
    later = sizes[g_of[sel]] - offset - 1
    first = np.repeat(sel, later)
    step = np.arange(len(first)) - np.repeat(np.cumsum(later) - later, later)
    second = first + 1 + step
    keep = agv[first] != agv[second]
    pa, pb = cand[first[keep]], cand[second[keep]]
    pk = _unique(pa * A64 + pb)
    return np.stack([pk // A64, pk % A64], axis=1)


def _cliques(cand, starts, sizes, multi, A) -> tuple[np.ndarray, np.ndarray]:
    """Cliques for the ILP as CSR ``(res_ptr, res_cand)``, deduplicated (neighbouring
    resources are often claimed by the same candidates): a set is identified by its size and
    the sum of random 64-bit tags of its members (wrapping; collisions ~ 2^-64)."""
    gs = np.flatnonzero(multi)
    tags = np.random.default_rng(12345).integers(
        0, 2**63 - 1, size=A, dtype=np.int64
    ).view(np.uint64)
    with np.errstate(over="ignore"):
        h = np.add.reduceat(tags[cand], starts)[gs]
    with np.errstate(over="ignore"):
        ident = h * np.uint64(0x9E3779B97F4A7C15) + sizes[gs].astype(np.uint64)
    _, first_g = np.unique(ident, return_index=True)
    gs = gs[np.sort(first_g)]
    lens = sizes[gs]
    res_ptr = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
    idx = np.repeat(starts[gs], lens) + (
        np.arange(lens.sum()) - np.repeat(res_ptr[:-1], lens)
    )
    return res_ptr, cand[idx]


def drop_fixed_pairs(index: ConflictIndex, cand_agv: np.ndarray, fixed: np.ndarray
                     ) -> ConflictIndex:
    """``index`` without the conflicts between two fixed AGVs (each has its one hold
    candidate, so a conflict between them is a closeness already there at t = 0 that nobody
    can change): those pairs are dropped, and each clique with two or more fixed members is
    replaced by the two-member cliques of its other pairs (a clique is only a compact form of
    its pairwise exclusions)."""
    fc = fixed[cand_agv]
    conf = index.conflicts
    if len(conf):
        conf = conf[~(fc[conf[:, 0]] & fc[conf[:, 1]])]
    ptr, members = index.res_ptr, index.res_cand
    keep, extra = [], []
    for k in range(len(ptr) - 1):
        m = members[ptr[k]:ptr[k + 1]]
        if fc[m].sum() < 2:
            keep.append(m)
            continue
        for a in range(len(m)):
            for b in range(a + 1, len(m)):
                if not (fc[m[a]] and fc[m[b]]) and cand_agv[m[a]] != cand_agv[m[b]]:
                    extra.append(np.array([m[a], m[b]], dtype=np.int64))
    groups = keep + extra
    lens = np.array([len(g) for g in groups], dtype=np.int64)
    res_ptr = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
    res_cand = np.concatenate(groups).astype(np.int64) if groups else np.empty(0, np.int64)
    return ConflictIndex(conf, res_ptr, res_cand, index.crowded_zones)


def conflict_components(num_agvs: int, cand_agv: np.ndarray, conflicts: np.ndarray
                        ) -> np.ndarray:
    """Component label per AGV in the graph of AGVs with conflicting candidates."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = num_agvs
    if n == 0:
        return np.empty(0, np.int64)
    e = cand_agv[conflicts] if len(conflicts) else np.empty((0, 2), int)
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    return labels.astype(np.int64)


def conflict_lists(problem) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency of the conflict graph over candidates.

    Args:
        problem: a :class:`~.problem.RouteProblem`.
    """
    A = problem.num_variables
    c = problem.conflicts
    if not len(c):
        return np.zeros(A + 1, np.int64), np.empty(0, np.int64)
    both = np.concatenate([c, c[:, ::-1]])
    both = both[np.argsort(both[:, 0], kind="stable")]
    ptr = np.searchsorted(both[:, 0], np.arange(A + 1))
    return ptr, both[:, 1]
