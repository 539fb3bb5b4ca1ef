"""The ILP and the QUBO of a route problem, and the QUBO's penalties (DESIGN.md §2).

* ILP:  max Σ w_iμ q_iμ  s.t.  Σ_μ q_iμ = 1 for every AGV i, and Σ_{a ∈ R} q_a ≤ 1 for every
  contested (t, cell) resource R.
* QUBO: f(q) = −Σ w q + λ1 Σ_i (Σ_μ q_iμ − 1)² + λ2 Σ_{conflicting pairs (a,b)} q_a q_b.

Each function takes a :class:`~.problem.RouteProblem`; its methods of the same names
(:meth:`~.problem.RouteProblem.ilp`, ``bqm``, ``paper_bqm``, ``penalties``) document the
formulations, the penalty bound's proof included.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .repair import greedy_repair


@dataclass
class IlpData:
    """max c·x  s.t.  A_eq x = 1,  A_ub x ≤ 1,  x ∈ {0,1}  (scipy CSR matrices)."""

    c: np.ndarray
    a_eq: object
    a_ub: object


def penalties(problem) -> tuple[np.ndarray, np.ndarray]:
    """Per-AGV (λ1_i, λ2_i): λ2 = W − G + 1 and λ1 = W − G + w_max + 1 per conflict component
    (W the sum of each AGV's largest weight, G the greedy repair's objective, w_max the
    largest weight; proof in :attr:`~.problem.RouteProblem.penalties`)."""
    n = problem.num_agvs
    wmax_agv = np.zeros(n)
    if problem.num_variables:
        np.maximum.at(wmax_agv, problem.cand_agv, problem.weights)
    W = np.bincount(problem.components, weights=wmax_agv, minlength=n)
    greedy = greedy_repair(problem, problem.hold_choice(), np.arange(n), None) if n else []
    G = np.bincount(problem.components, weights=problem.weights[greedy], minlength=n)
    wm = np.zeros(n)
    np.maximum.at(wm, problem.components, wmax_agv)
    gap = np.maximum(W - G, 0.0)
    lam2 = gap[problem.components] + 1.0
    lam1 = lam2 + wm[problem.components]
    return lam1, lam2


def qubo(problem, labelled: bool = False):
    """Our QUBO as a :class:`dimod.BinaryQuadraticModel` (variables: candidate indices, or
    (AGV index, μ) with ``labelled``), with the problem's :attr:`penalties`."""
    import dimod

    lam1, lam2 = problem.penalties
    A = problem.num_variables
    # λ1 (Σ_μ q − 1)² = λ1 (−Σ q + 2 Σ_{μ<ν} q_μ q_ν + 1)   (q² = q)
    lin = -problem.weights - lam1[problem.cand_agv]
    rows, cols, vals = [], [], []
    for i in range(problem.num_agvs):
        lo, hi = int(problem.agv_ptr[i]), int(problem.agv_ptr[i + 1])
        if hi - lo > 1:
            ii, jj = np.triu_indices(hi - lo, k=1)
            rows.append(lo + ii)
            cols.append(lo + jj)
            vals.append(np.full(len(ii), 2.0 * lam1[i]))
    if len(problem.conflicts):
        rows.append(problem.conflicts[:, 0])
        cols.append(problem.conflicts[:, 1])
        # Both AGVs of a pair are in one component, so their λ2 agree.
        vals.append(lam2[problem.cand_agv[problem.conflicts[:, 0]]])
    r = np.concatenate(rows) if rows else np.empty(0, np.int64)
    c = np.concatenate(cols) if cols else np.empty(0, np.int64)
    v = np.concatenate(vals) if vals else np.empty(0)
    bqm = dimod.BinaryQuadraticModel.from_numpy_vectors(
        lin.astype(float), (r, c, v.astype(float)), float(lam1.sum()), dimod.BINARY
    )
    if labelled:
        bqm.relabel_variables({a: problem.var(a) for a in range(A)}, inplace=True)
    return bqm


def paper_qubo(problem, lam1: float | None = None, lam2: float | None = None,
               labelled: bool = False):
    """The paper's form −Σ w q + λ1 Σ_i (Σ_μ q_iμ − 1)² + λ2 Σ_R (Σ_{a∈R} q_a − 1)² as a
    :class:`dimod.BinaryQuadraticModel` (see :meth:`~.problem.RouteProblem.paper_bqm`)."""
    import dimod

    l1d, l2d = problem.penalties
    lam1 = float(l1d.max()) if lam1 is None and problem.num_agvs else float(lam1 or 0.0)
    lam2 = float(l2d.max()) if lam2 is None and problem.num_agvs else float(lam2 or 0.0)
    bqm = dimod.BinaryQuadraticModel(dimod.BINARY)
    labels = [problem.var(a) if labelled else a for a in range(problem.num_variables)]
    for a in range(problem.num_variables):
        bqm.add_linear(labels[a], -float(problem.weights[a]))
    for i in range(problem.num_agvs):
        lo, hi = int(problem.agv_ptr[i]), int(problem.agv_ptr[i + 1])
        terms = [(labels[a], 1.0) for a in range(lo, hi)]
        bqm.add_linear_equality_constraint(terms, lam1, -1.0)
    for k in range(len(problem.res_ptr) - 1):
        members = problem.res_cand[problem.res_ptr[k] : problem.res_ptr[k + 1]]
        bqm.add_linear_equality_constraint(
            [(labels[int(a)], 1.0) for a in members], lam2, -1.0
        )
    return bqm


def ilp(problem) -> IlpData:
    """The paper's linear programme as sparse matrices (maximise c·x)."""
    from scipy.sparse import csr_matrix

    A, n = problem.num_variables, problem.num_agvs
    a_eq = csr_matrix(
        (np.ones(A), (problem.cand_agv, np.arange(A))), shape=(n, A), dtype=float
    )
    m = len(problem.res_ptr) - 1
    rows = np.repeat(np.arange(m), np.diff(problem.res_ptr))
    a_ub = csr_matrix((np.ones(len(problem.res_cand)), (rows, problem.res_cand)), shape=(m, A))
    return IlpData(problem.weights.astype(float), a_eq, a_ub)
