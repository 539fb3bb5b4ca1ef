"""The candidates of one planning cycle and their progress weights (DESIGN.md §2).

Candidate μ of AGV i is "advance μ cells along the path ahead, then hold" (μ = 0..K_i, K_i the
cells of its path within the horizon; an inactive AGV only holds); its weight is
w_iμ = μ · p_i, p_i the AGV's priority factor. With detours (issue 7, opt-in:
:mod:`agv_fleet_manager.control.detours`) an AGV also has the prefixes of its alternative
paths, weighted by the distance they save.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cells import CellGraph
from .types import FleetSnapshot, PlanningConfig


@dataclass(frozen=True)
class CandidateSet:
    """The candidates of one cycle, as arrays (the attributes of the same names of
    :class:`~.problem.RouteProblem`).

    Attributes:
        agv_ptr: ``(n+1,)`` candidates of AGV i are ``agv_ptr[i]:agv_ptr[i+1]`` (μ = 0 first).
        cand_agv: ``(A,)`` AGV index of each candidate.
        cand_advance: ``(A,)`` cells advanced by each candidate.
        cand_path: ``(A,)`` 0 for the path ahead, j for detour j.
        positions: ``(A, K+1)`` cell of each candidate at each step.
        priority: ``(n,)`` priority factor of each AGV.
        weights: ``(A,)`` progress weight w_iμ.
        has_detours: some AGV carries detours or gains.
    """

    agv_ptr: np.ndarray
    cand_agv: np.ndarray
    cand_advance: np.ndarray
    cand_path: np.ndarray
    positions: np.ndarray
    priority: np.ndarray
    weights: np.ndarray
    has_detours: bool


def build_candidates(cells: CellGraph, snapshot: FleetSnapshot,
                     config: PlanningConfig) -> CandidateSet:
    """The paper's candidates, or the general set when some AGV has detours.

    Raises:
        ValueError: a path cell is not on the plant.
    """
    n = len(snapshot.agvs)
    K = config.horizon_steps
    paths, lens = _paths_ahead(cells, snapshot, K)
    active = np.fromiter((a.active for a in snapshot.agvs), bool, n)
    counts = np.where(active, lens, 1).astype(np.int64)  # K_i + 1 candidates
    agv_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    A = int(agv_ptr[-1])
    cand_agv = np.repeat(np.arange(n), counts)
    cand_advance = np.arange(A) - agv_ptr[cand_agv]
    # Candidate μ of AGV i: its path's cell min(t, μ) at step t.
    steps = np.minimum(np.arange(K + 1)[None, :], cand_advance[:, None])
    positions = paths[cand_agv[:, None], steps]
    priority = priority_factors(snapshot, config)
    weights = cand_advance * priority[cand_agv]
    cand_path = np.zeros(A, dtype=np.int64)
    has_detours = any(a.has_alternatives for a in snapshot.agvs)
    if has_detours:
        agv_ptr, cand_agv, cand_advance, cand_path, positions, weights = _detour_candidates(
            snapshot, active, K, cells.num_cells, priority)
    return CandidateSet(agv_ptr, cand_agv, cand_advance, cand_path, positions, priority,
                        weights, has_detours)


def _paths_ahead(cells: CellGraph, snapshot: FleetSnapshot, K: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(paths, lens): the paths ahead as an (n, K+1) array, each padded with its last cell,
    and the cells of each within the horizon."""
    n = len(snapshot.agvs)
    lens = np.fromiter((min(len(a.path_ahead), K + 1) for a in snapshot.agvs), np.int64, n)
    paths = np.empty((n, K + 1), dtype=np.int64)
    flat = np.fromiter((c for a in snapshot.agvs for c in a.path_ahead[: K + 1]), np.int64,
                       int(lens.sum()))
    rows = np.repeat(np.arange(n), lens)
    paths[rows, np.arange(len(flat)) - np.repeat(np.cumsum(lens) - lens, lens)] = flat
    cols = np.minimum(np.arange(K + 1)[None, :], (lens - 1)[:, None])
    paths = paths[np.arange(n)[:, None], cols]
    bad = np.flatnonzero((paths < 0).any(axis=1) | (paths >= cells.num_cells).any(axis=1))
    for a in (snapshot.agvs[i] for i in bad[:1]):
        c = next(c for c in a.path_ahead if not 0 <= c < cells.num_cells)
        raise ValueError(
            f"AGV {a.agv_id!r}: cell {c} is not on the plant (cells 0..{cells.num_cells - 1})"
        )
    return paths, lens


def _detour_candidates(snapshot: FleetSnapshot, active: np.ndarray, K: int, N: int,
                       priority: np.ndarray) -> tuple[np.ndarray, ...]:
    """The general candidate set (issue 7): per AGV hold, then "advance k cells along path
    j, then hold" for its path ahead (j = 0) and each detour (j >= 1), k = 1..K. Weights
    are the paths' gains (k without them), averaged over the horizon's steps t = 1..K
    (gain at min(t, k)), times the priority factor. Candidates whose
    cells repeat an earlier one of the same AGV are dropped.

    Returns:
        ``(agv_ptr, cand_agv, cand_advance, cand_path, positions, weights)``.
    """
    ptr, adv, pos, w, pj = [0], [], [], [], []
    for i, a in enumerate(snapshot.agvs):
        rows: list[tuple[int, int, tuple, float]] = [(0, 0, (a.cell,) * (K + 1), 0.0)]
        if active[i]:
            seen = {rows[0][2]}
            for j, path in enumerate((a.path_ahead, *a.detours)):
                path = path[: K + 1]
                bad = [c for c in path if not 0 <= c < N]
                if bad:
                    raise ValueError(f"AGV {a.agv_id!r}: cell {bad[0]} is not on the plant "
                                     f"(cells 0..{N - 1})")
                gains = a.path_gains[j] if a.path_gains else range(len(path))
                path = tuple(path)
                fg = [float(x) for x in gains[: len(path)]]
                for k in range(1, len(path)):
                    cells_k = path[:k] + (path[k],) * (K + 1 - k)  # path[min(t, k)], t = 0..K
                    if cells_k in seen:
                        continue
                    seen.add(cells_k)
                    # Progress averaged over the steps of the horizon: of two ways to
                    # the same gain, the one that gets there sooner weighs more
                    # (gains[min(t, k)], t = 1..K, summed in that order).
                    g = sum(fg[1:k] + [fg[k]] * (K + 1 - k)) / K
                    rows.append((j, k, cells_k, g))
        for j, k, cells_k, g in rows:
            pj.append(j)
            adv.append(k)
            pos.append(cells_k)
            w.append(g)
        ptr.append(ptr[-1] + len(rows))
    agv_ptr = np.asarray(ptr, dtype=np.int64)
    cand_agv = np.repeat(np.arange(len(ptr) - 1), np.diff(agv_ptr))
    cand_advance = np.asarray(adv, dtype=np.int64)
    cand_path = np.asarray(pj, dtype=np.int64)
    positions = np.asarray(pos, dtype=np.int64).reshape(len(adv), K + 1)
    weights = np.asarray(w, dtype=float) * priority[cand_agv]
    return agv_ptr, cand_agv, cand_advance, cand_path, positions, weights


def priority_factors(snapshot: FleetSnapshot, config: PlanningConfig) -> np.ndarray:
    """Priority factor p_i of each AGV: its own priority, times 1 + ``priority_gain`` per
    follower (the AGVs queued behind it) under ``priority_rule``."""
    snap, cfg = snapshot, config
    base = np.array([float(a.priority) for a in snap.agvs])
    if not cfg.priority_rule:
        return base
    # Followers of AGV i: the queue behind it. Each AGV's leader is the first AGV its path
    # ahead (within the lookahead) runs into: one dict lookup per path cell, no all-pairs
    # comparison. Then every AGV counts once for each leader up its chain.
    at = {a.cell: i for i, a in enumerate(snap.agvs)}
    look = max(1, int(round(cfg.follower_lookahead_m / cfg.cell_length_m)))
    leader = np.full(len(snap.agvs), -1)
    for j, a in enumerate(snap.agvs):
        for c in a.path_ahead[1 : look + 1]:
            i = at.get(c)
            if i is not None and i != j:
                leader[j] = i
                break
    followers = np.zeros(len(snap.agvs))
    for j in range(len(snap.agvs)):
        i, seen = leader[j], {j}
        while i >= 0 and i not in seen:  # a loop of AGVs counts each once
            followers[i] += 1
            seen.add(i)
            i = leader[i]
    return base * (1.0 + cfg.priority_gain * followers)
