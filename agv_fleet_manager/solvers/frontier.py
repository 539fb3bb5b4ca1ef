"""Exact frontier dynamic programme over small conflict components (issue 7).

Most conflict components of a big fleet are a handful of AGVs (a queue in one aisle, two AGVs
at a crossing). For those, one HiGHS model is mostly overhead. This solves all of them at once
in numpy, exactly:

AGVs of a component are put in an order (reverse Cuthill-McKee on the AGV conflict graph, a
bandwidth-reducing order) and assigned one position per layer. A partial assignment is a
*state*: a local candidate μ per assigned AGV and its value Σ w. Extending a state by the next
AGV's candidates keeps the extensions that conflict with no assigned AGV. Then states are
merged: an assigned AGV with no conflict-graph neighbour later in the order is *inactive* (no
later choice can conflict with it), so two states of a component that agree on every active
AGV have the same feasible completions with the same future value, and only the better one is
kept (nonserial dynamic programming / variable elimination). After a component's last layer
no AGV is active and one state, an optimum, is left.

The conflicts here are the pairwise ones (``RouteProblem.conflicts``); every ILP clique
``Σ_{a∈R} q_a ≤ 1`` is the same set of constraints once one-hot holds, since two candidates of
one AGV are never both chosen. So the result is the ILP optimum of each component; merged, the
monolithic optimum. A component whose state count passes ``max_states`` is given up (returned
as unsolved) for an ILP solver to take.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

#: largest position distance between conflicting AGVs for the bit-mask conflict table
TABLE_MAX_D = 16
#: bits available to pack a merge key (component, active μ's) into one int64
PACK_BITS = 62


def solve_components(problem, comps: list[np.ndarray], max_states: int = 2048,
                     max_agvs: int = 128, max_rows: int = 1_000_000
                     ) -> tuple[np.ndarray, list[int]]:
    """Optimum of each listed component by the frontier DP.

    Args:
        problem: a :class:`~agv_fleet_manager.core.problem.RouteProblem`.
        comps: AGV indices of each component to try (whole conflict components, two or more
            AGVs each).
        max_states: a component with more merged states than this after some layer is given
            up (the DP's work grows with it).
        max_agvs: components with more AGVs are not tried.
        max_rows: most partial assignments extended in one layer, all components together
            (memory); above it the components with the most states are given up.

    Returns:
        ``(choice, unsolved)``: global candidate index per AGV of ``problem`` (−1 for AGVs of
        components not solved here), and the indices into ``comps`` of those components.
    """
    n = problem.num_agvs
    choice = np.full(n, -1, dtype=np.int64)
    sizes = np.fromiter((len(c) for c in comps), np.int64, len(comps))
    tried = np.flatnonzero(sizes <= max_agvs)
    unsolved = set(np.flatnonzero(sizes > max_agvs).tolist())
    if not len(tried):
        return choice, sorted(unsolved)
    lay = _layout(problem, comps, tried, sizes)
    trace = _run_layers(problem, lay, tried, unsolved, max_states, max_rows)
    _read_back(choice, problem.agv_ptr, lay, trace, tried, unsolved)
    return choice, sorted(unsolved)


@dataclass
class _Layout:
    """The tried components, their AGVs in positions (reverse Cuthill-McKee within each).

    Attributes:
        comp_agv: ``(C, L)`` AGV at position j of component c (−1 past its size).
        csize: ``(C,)`` AGVs of each component.
        last: ``(C, L)`` latest position of a neighbour of the AGV at position j (−1: none).
        conflicts_with: the conflict test of :func:`_conflict_test`.
    """

    comp_agv: np.ndarray
    csize: np.ndarray
    last: np.ndarray
    conflicts_with: Callable


def _layout(problem, comps: list[np.ndarray], tried: np.ndarray, sizes: np.ndarray
            ) -> _Layout:
    n = problem.num_agvs
    # Component (local index 0..C-1) of every AGV taking part; -1 elsewhere.
    C = len(tried)
    comp_of = np.full(n, -1, dtype=np.int64)
    members = np.concatenate([comps[k] for k in tried])
    comp_of[members] = np.repeat(np.arange(C), sizes[tried])
    # AGV conflict graph among those AGVs (conflicts never cross components).
    conf = problem.conflicts
    e = problem.cand_agv[conf] if len(conf) else np.empty((0, 2), np.int64)
    e = e[comp_of[e[:, 0]] >= 0]
    if len(e):  # one edge per AGV pair
        ek = np.unique(np.minimum(e[:, 0], e[:, 1]) * np.int64(n) + np.maximum(e[:, 0], e[:, 1]))
        e = np.stack([ek // n, ek % n], axis=1)
    order = _rcm_rank(n, e)
    # Position of each AGV within its component: by (component, RCM rank).
    members = members[np.lexsort((order[members], comp_of[members]))]
    csize = sizes[tried]
    cstart = np.r_[0, np.cumsum(csize)[:-1]]
    pos = np.full(n, -1, dtype=np.int64)
    pos[members] = np.arange(len(members)) - np.repeat(cstart, csize)
    L = int(csize.max())
    comp_agv = np.full((C, L), -1, dtype=np.int64)
    comp_agv[comp_of[members], pos[members]] = members
    # last[c, j]: latest position of a neighbour of the AGV at position j (-1: none).
    last = np.full((C, L), -1, dtype=np.int64)
    if len(e):
        np.maximum.at(last, (comp_of[e[:, 0]], pos[e[:, 0]]), pos[e[:, 1]])
        np.maximum.at(last, (comp_of[e[:, 1]], pos[e[:, 1]]), pos[e[:, 0]])
    return _Layout(comp_agv, csize, last, _conflict_test(problem, conf, comp_of, pos, comp_agv))


@dataclass
class _Trace:
    """What the layers leave to read the optima back: per layer, each kept state's parent
    index and μ; per finished component, its layer and state index; the components still
    alive (not given up)."""

    par_layers: list[np.ndarray] = field(default_factory=list)
    mu_layers: list[np.ndarray] = field(default_factory=list)
    fin_comp: list[np.ndarray] = field(default_factory=list)
    fin_layer: list[np.ndarray] = field(default_factory=list)
    fin_idx: list[np.ndarray] = field(default_factory=list)
    alive: np.ndarray | None = None


def _run_layers(problem, lay: _Layout, tried: np.ndarray, unsolved: set, max_states: int,
                max_rows: int) -> _Trace:
    """The DP, one layer (position) at a time; components given up go to ``unsolved``."""
    C, L = lay.comp_agv.shape
    counts = np.diff(problem.agv_ptr)
    # States of the current layer: component, value, index in the previous layer's list, and
    # F: local μ of the positions ``fcols`` that some component still needs (its frontier).
    # Each layer's list keeps (parent index, μ) only; the optimum is read back at the end.
    st_comp = np.arange(C)
    st_val = np.zeros(C)
    st_prev = np.full(C, -1, dtype=np.int64)
    F = np.empty((C, 0), dtype=np.int16)
    fcols = np.empty(0, dtype=np.int64)
    trace = _Trace(alive=np.ones(C, dtype=bool))
    alive = trace.alive
    mu_bits = int(counts.max()).bit_length()  # μ + 1 in 0..max count
    comp_bits = int(C).bit_length()
    for k in range(L):
        g = lay.comp_agv[st_comp, k]
        m = counts[g]
        if int(m.sum()) > max_rows:  # too much work at once: give up the largest components
            keep = _drop_largest(st_comp, m, C, max_rows, alive, unsolved, tried)
            st_comp, st_val, st_prev, F = st_comp[keep], st_val[keep], st_prev[keep], F[keep]
            g, m = g[keep], m[keep]
            if not len(st_comp):
                break
        rep, comp, mu, cand = _extend(problem.agv_ptr, lay, k, st_comp, g, m, F, fcols)
        val = st_val[rep] + problem.weights[cand]
        # The frontier after this layer: positions ≤ k with a neighbour after k.
        nxt = np.r_[fcols, k]
        act = (lay.last[:, nxt] > k)[comp]
        kept_cols = np.flatnonzero(act.any(axis=0))
        need = nxt[kept_cols]
        Fn = np.concatenate([F[rep], mu[:, None].astype(np.int16)], axis=1)[:, kept_cols]
        keyed = np.where(act[:, kept_cols], Fn + 1, 0).astype(np.int64)
        keep = _best_per_key(comp, val, keyed, comp_bits, mu_bits)
        # Components with too many states are left to the ILP solver.
        per = np.bincount(comp[keep], minlength=C)
        over = np.flatnonzero(per > max_states)
        if len(over):
            alive[over] = False
            unsolved.update(tried[over].tolist())
            keep = keep[alive[comp[keep]]]
        comp, val, Fn = comp[keep], val[keep], Fn[keep]
        trace.par_layers.append(st_prev[rep[keep]])
        trace.mu_layers.append(mu[keep].astype(np.int16))
        # A component whose last AGV was placed has one state left: its optimum.
        fin = lay.csize[comp] == k + 1
        trace.fin_comp.append(comp[fin])
        trace.fin_layer.append(np.full(int(fin.sum()), k))
        trace.fin_idx.append(np.flatnonzero(fin))
        live = np.flatnonzero(~fin)
        st_comp, st_val, st_prev, F = comp[live], val[live], live, Fn[live]
        fcols = need
        if not len(st_comp):
            break
    return trace


def _drop_largest(st_comp, m, C, max_rows, alive, unsolved, tried) -> np.ndarray:
    """Give up the components with the most rows until the rest fit in ``max_rows``; the
    states kept (a mask)."""
    per = np.bincount(st_comp, weights=m, minlength=C)
    big = np.argsort(-per, kind="stable")
    n_drop = int(np.searchsorted(np.cumsum(per[big]), m.sum() - max_rows)) + 1
    alive[big[:n_drop]] = False
    unsolved.update(tried[big[:n_drop]].tolist())
    return alive[st_comp]


def _extend(ptr, lay: _Layout, k, st_comp, g, m, F, fcols):
    """Every state extended by the candidates of the AGV at position k of its component,
    keeping the extensions that conflict with no assigned AGV: ``(rep, comp, mu, cand)``
    (parent state, component, local μ, global candidate of each extension)."""
    rep = np.repeat(np.arange(len(st_comp)), m)
    mu = np.arange(len(rep)) - np.repeat(np.cumsum(m) - m, m)
    cand = ptr[g][rep] + mu
    comp = st_comp[rep]
    # Conflicts with assigned AGVs that have a neighbour at position k or later (all of
    # them are in the frontier).
    r, q = np.nonzero((lay.last[:, fcols] >= k)[comp])
    if len(r):
        j = fcols[q]
        bad = lay.conflicts_with(cand[r], k - j, comp[r], j, F[rep[r], q])
        ok = np.ones(len(rep), dtype=bool)
        ok[r[bad]] = False
        rep, comp, mu, cand = rep[ok], comp[ok], mu[ok], cand[ok]
    return rep, comp, mu, cand


def _best_per_key(comp, val, keyed, comp_bits, mu_bits) -> np.ndarray:
    """Merge states that agree on every AGV still active after this layer (``keyed``: its
    μ + 1, 0 where inactive): the indices of the best of each (first after sorting by value,
    descending; ties in state order)."""
    width = keyed.shape[1]
    if comp_bits + mu_bits * width <= PACK_BITS:  # the key packed exactly in an int64
        code = comp.astype(np.int64) << (mu_bits * width)
        for c in range(width):
            code |= keyed[:, c] << (mu_bits * c)
        srt = np.lexsort((-val, code))
        code = code[srt]
        first = np.ones(len(srt), dtype=bool)
        first[1:] = code[1:] != code[:-1]
    else:
        srt = np.lexsort((-val, *keyed.T[::-1], comp))
        c2, kd = comp[srt], keyed[srt]
        first = np.ones(len(srt), dtype=bool)
        first[1:] = (c2[1:] != c2[:-1]) | (kd[1:] != kd[:-1]).any(axis=1)
    return srt[first]


def _read_back(choice, ptr, lay: _Layout, trace: _Trace, tried, unsolved) -> None:
    """Write each finished component's optimum into ``choice``, last layer first, following
    the parent indices; a component that lost every state goes to ``unsolved``."""
    none = [np.empty(0, dtype=np.int64)]
    dc = np.concatenate(trace.fin_comp + none)
    dl = np.concatenate(trace.fin_layer + none)
    di = np.concatenate(trace.fin_idx + none)
    # A component that lost every state (no feasible assignment) goes to the ILP solver too,
    # which reports it.
    lost = np.ones(len(lay.csize), dtype=bool)
    lost[dc] = False
    unsolved.update(tried[lost & trace.alive].tolist())
    # Read the optima back, last layer first, following the parent indices.
    cur_c = np.empty(0, dtype=np.int64)
    cur_i = np.empty(0, dtype=np.int64)
    for k in range(len(trace.mu_layers) - 1, -1, -1):
        at = dl == k
        cur_c = np.r_[cur_c, dc[at]]
        cur_i = np.r_[cur_i, di[at]]
        agvs = lay.comp_agv[cur_c, k]
        choice[agvs] = ptr[agvs] + trace.mu_layers[k][cur_i]
        cur_i = trace.par_layers[k][cur_i]


def _conflict_test(problem, conf, comp_of, pos, comp_agv):
    """``test(a, d, comp, j, mu)``: whether candidate ``a`` (of the AGV at position p of
    component ``comp``) conflicts with candidate ``mu`` of the AGV at position ``j = p - d``
    (``comp_agv[comp, j]``).

    With a small bandwidth (d ≤ :data:`TABLE_MAX_D`) and at most 64 candidates per AGV it is a
    lookup in a table of bit masks ``M[a, d]`` (bit μ: conflicts with candidate μ of the AGV d
    positions earlier); otherwise a binary search in the sorted conflict pairs.
    """
    A, ptr = problem.num_variables, problem.agv_ptr
    if len(conf):
        conf = conf[comp_of[problem.cand_agv[conf[:, 0]]] >= 0]
    if not len(conf):
        return lambda a, d, comp, j, mu: np.zeros(len(a), dtype=bool)
    agv = problem.cand_agv[conf]
    later = pos[agv[:, 1]] > pos[agv[:, 0]]
    a_late = np.where(later, conf[:, 1], conf[:, 0])
    a_early = np.where(later, conf[:, 0], conf[:, 1])
    d = np.abs(pos[agv[:, 1]] - pos[agv[:, 0]])
    mu_early = a_early - ptr[problem.cand_agv[a_early]]
    D = int(d.max())
    if D <= TABLE_MAX_D and int(np.diff(ptr).max()) <= 64:
        M = np.zeros(A * (D + 1), dtype=np.uint64)  # M[a, d] at a·(D+1) + d
        np.bitwise_or.at(M, a_late * (D + 1) + d,
                         np.left_shift(np.uint64(1), mu_early.astype(np.uint64)))

        def table(a, dd, comp, j, mu):
            # Positions more than D apart never conflict: clip them to an empty entry.
            far = dd > D
            bits = M[a * (D + 1) + np.where(far, 0, dd)] >> mu.astype(np.uint64)
            return ((bits & np.uint64(1)) != 0) & ~far

        return table
    keys = np.sort(conf[:, 0] * np.int64(A) + conf[:, 1])

    def search(a, dd, comp, j, mu):
        b = ptr[comp_agv[comp, j]] + mu
        key = np.minimum(a, b) * np.int64(A) + np.maximum(a, b)
        hit = np.searchsorted(keys, key)
        return (hit < len(keys)) & (keys[np.minimum(hit, len(keys) - 1)] == key)

    return search


def _rcm_rank(n: int, edges: np.ndarray) -> np.ndarray:
    """Rank of every AGV in a reverse Cuthill-McKee order of the AGV conflict graph."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    rank = np.arange(n, dtype=np.int64)
    if not len(edges):
        return rank
    rows = np.r_[edges[:, 0], edges[:, 1]]
    cols = np.r_[edges[:, 1], edges[:, 0]]
    g = csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n, n))
    perm = reverse_cuthill_mckee(g, symmetric_mode=True)
    rank[perm] = np.arange(n)
    return rank
