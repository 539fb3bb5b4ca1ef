"""The numpy engine of the ``da`` backend (:mod:`.da`): the QUBO in padded one-hot group
layout, replicas stepped by parallel trial with a dynamic offset, and replica exchange.
"""

from __future__ import annotations

import numpy as np

#: moves whose acceptance probability is below e^-CUT (4e-8, under the resolution of a float32
#: uniform) are treated as rejected without drawing a random number
CUT = 17.0


class GroupedQubo:
    """The QUBO in padded group layout.

    Internal AGV order is sorted by conflict component (``perm``), so each component's slots
    are contiguous; slot ``j·M + μ`` holds candidate μ of internal AGV j (M: largest group).
    Cross-group couplings are a CSR matrix whose rows are candidates and columns are slots.
    """

    def __init__(self, problem, dtype, per_component: bool):
        bqm = problem.bqm()
        A, n = problem.num_variables, problem.num_agvs
        lin, (ir, ic, qv), offset = bqm.to_numpy_vectors(variable_order=list(range(A)))
        grp, ptr = problem.cand_agv, problem.agv_ptr
        M = int(np.diff(ptr).max())
        comp = problem.components if per_component else np.zeros(n, np.int64)
        self.perm = np.argsort(comp, kind="stable")  # internal AGV j = problem AGV perm[j]
        inv = np.empty(n, np.int64)
        inv[self.perm] = np.arange(n)
        self.n, self.M, self.A = n, M, A
        self.cand_base = ptr[:-1][self.perm]  # global index of μ = 0, per internal AGV
        self.slot = inv[grp] * M + (np.arange(A) - ptr[grp])
        # Segments (components) over internal AGVs and over slots.
        comp_sorted = comp[self.perm]
        starts = np.flatnonzero(np.r_[True, comp_sorted[1:] != comp_sorted[:-1]])
        self.seg_agv_start = starts
        self.seg_agv_len = np.diff(np.r_[starts, n])
        self.seg_of_agv = np.repeat(np.arange(len(starts)), self.seg_agv_len)
        self.seg_slot_start = starts * M
        self.seg_slot_len = self.seg_agv_len * M
        h = np.full(n * M, np.inf, dtype=dtype)  # padding slots are never valid moves
        h[self.slot] = lin
        self.h_pad = h
        keep = grp[ir] != grp[ic]  # within a group: 0 on the manifold
        from scipy.sparse import csr_matrix

        r = np.concatenate([ir[keep], ic[keep]])
        c = np.concatenate([ic[keep], ir[keep]])
        v = np.concatenate([qv[keep], qv[keep]])
        J = csr_matrix((v, (r, self.slot[c])), shape=(A, n * M + 1))  # last column unused
        J.sum_duplicates()
        self.J = J
        # Move rows: row k·M + ν is J[b] − J[k], b = candidate ν of k's AGV (the change of all
        # fields when the AGV switches from k to b); rows past the AGV's candidates are empty.
        k = np.repeat(np.arange(A), M)
        nu = np.tile(np.arange(M), A)
        b_ = ptr[grp[k]] + nu
        valid = nu < np.diff(ptr)[grp[k]]
        b_ = np.where(valid, b_, k)
        D = (J[b_] - J[k]).tocsr()
        D.eliminate_zeros()
        D.sum_duplicates()
        self.indptr = D.indptr.astype(np.int64)
        self.indices = D.indices.astype(np.int64)
        self.data = D.data.astype(dtype)
        self._lin, self._q, self._offset = lin, (ir, ic, qv), offset

    def field(self, rows: np.ndarray) -> np.ndarray:
        """Local fields ``h + Σ_{j ∈ rows} J[j]`` (and the unused last column) of the state
        with candidates ``rows`` set."""
        f = np.r_[self.h_pad.astype(np.float64), 0.0]
        f += np.asarray(self.J[rows].sum(axis=0)).ravel()
        return f.astype(self.h_pad.dtype)

    def segment_energies(self, x: np.ndarray) -> np.ndarray:
        """Exact energy per segment of a 0/1 vector (float64); the constant goes to segment 0."""
        ir, ic, qv = self._q
        seg_of_cand = self.seg_of_agv[self.slot // self.M]
        S = len(self.seg_agv_start)
        e = np.bincount(seg_of_cand, weights=self._lin * x, minlength=S)
        e += np.bincount(seg_of_cand[ir], weights=qv * x[ir] * x[ic], minlength=S)
        e[0] += self._offset
        return e

    def apply_moves(self, F: np.ndarray, reps: np.ndarray, old: np.ndarray, nu: np.ndarray
                    ) -> None:
        """Fields after candidate ``old[k]`` of replica ``reps[k]`` switches to candidate
        ``nu[k]`` of its AGV, for every k; moves of one replica lie in different segments, so
        they touch disjoint columns."""
        rows = old * self.M + nu
        lo = self.indptr[rows]
        lens = self.indptr[rows + 1] - lo
        tot = int(lens.sum())
        if tot == 0:
            return
        idx = np.repeat(lo - np.cumsum(lens) + lens, lens) + np.arange(tot)
        F[np.repeat(reps, lens), self.indices[idx]] += self.data[idx]


class Replicas:
    """``R`` replicas of the one-hot dynamics on a :class:`GroupedQubo`, all starting from
    everyone holding: the μ of each internal AGV, the exact energy per segment, the local
    fields, the energy offsets, and the best state per segment each replica visited."""

    def __init__(self, m: GroupedQubo, problem, R: int, dtype):
        n, M = m.n, m.M
        self.m = m
        self.dtype = dtype
        self.S = len(m.seg_agv_start)
        self.seg_of_slot = np.repeat(m.seg_of_agv, M)
        self.inf = dtype.type(np.inf)
        # Start: everyone holds (μ = 0), the same in every replica.
        self.cur = np.zeros((R, n), dtype=np.int64)  # μ of each internal AGV
        x0 = np.zeros(m.A)
        x0[problem.agv_ptr[:-1]] = 1.0
        self.E = np.tile(m.segment_energies(x0), (R, 1))  # (R, S) exact energy per segment
        self.best_E = self.E.copy()
        self.best_cur = self.cur.copy()
        self.F = np.tile(m.field(problem.agv_ptr[:-1]), (R, 1))  # (R, n·M + 1); padding +inf
        self.F3 = self.F[:, : n * M].reshape(R, n, M)  # a view
        self.e_off = np.zeros((R, self.S))

    def trial(self, beta_agv, inc: float, rng: np.random.Generator) -> int:
        """One parallel trial of every move of every replica at inverse temperature
        ``beta_agv`` (a scalar, or ``(R, n, 1)``); the offsets grow by ``inc`` where no move
        was accepted. Returns the number of moves applied."""
        m, cur, F3 = self.m, self.cur, self.F3
        dt = self.dtype
        fcur = np.take_along_axis(F3, cur[:, :, None], axis=2)
        dE = F3 - fcur  # ΔE of "internal AGV j switches to ν"; padding slots stay inf
        np.put_along_axis(dE, cur[:, :, None], self.inf, axis=2)  # staying is not a move
        # x = β·(ΔE − E_off); the move is accepted iff x < e, e ~ Exp(1).
        x = dE * beta_agv
        x -= (self.e_off[:, m.seg_of_agv, None] * beta_agv).astype(dt)
        cand = np.flatnonzero(x < CUT)
        acc = rng.standard_exponential(len(cand), dtype=dt) > x.ravel()[cand]
        moved = np.zeros((len(cur), self.S), dtype=bool)
        accepted = 0
        if acc.any():
            accepted = self._apply(cand[acc], dE, moved, rng)
        self.e_off[moved] = 0.0
        self.e_off[~moved] += inc
        return accepted

    def _apply(self, ca: np.ndarray, dE: np.ndarray, moved: np.ndarray,
               rng: np.random.Generator) -> int:
        """Apply one of the accepted moves ``ca`` (flat (replica, slot) order) per (replica,
        segment), chosen uniformly; mark ``moved``, keep the best states."""
        m, cur = self.m, self.cur
        M, S = m.M, self.S
        nM = m.n * M
        r = ca // nM
        g = r * S + self.seg_of_slot[ca - r * nM]  # non-decreasing: slots sorted by segment
        starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
        counts = np.diff(np.r_[starts, len(g)])
        # One accepted move per (replica, segment), chosen uniformly.
        pick = starts + (rng.random(len(starts)) * counts).astype(np.int64)
        pick = np.minimum(pick, starts + counts - 1)
        sel = ca[pick]
        reps = r[pick]
        segs = g[pick] - reps * S
        j, nu = np.divmod(sel - reps * nM, M)
        old = m.cand_base[j] + cur[reps, j]
        self.E[reps, segs] += dE.ravel()[sel]
        m.apply_moves(self.F, reps, old, nu)
        cur[reps, j] = nu
        moved[reps, segs] = True
        better = self.E < self.best_E - 1e-6
        if better.any():
            self.best_E[better] = self.E[better]
            mask = better[:, m.seg_of_agv]
            self.best_cur[mask] = cur[mask]
        return len(reps)

    def best_samples(self, Q: int, L: int) -> np.ndarray:
        """``(Q, A)`` 0/1 samples: per run (``L`` consecutive replicas) and segment, the best
        state any of its replicas visited."""
        m = self.m
        n = m.n
        bE = self.best_E.reshape(Q, L, self.S)
        src = np.argmin(bE, axis=1) + (np.arange(Q) * L)[:, None]  # (Q, S) replica
        mu = self.best_cur[src[:, m.seg_of_agv], np.arange(n)[None, :]]  # (Q, n)
        X = np.zeros((Q, m.A), dtype=np.int8)
        X[np.repeat(np.arange(Q), n), (m.cand_base[None, :] + mu).ravel()] = 1
        return X


def pt_ladder(b0: float, b1: float, Q: int, L: int, S: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(ladder, lev, beta_rs)``: β of each of ``L`` levels (geometric), ``lev[q, l, c]`` the
    replica at level l of run q for segment c, and ``beta_rs[r, c]`` replica r's β there."""
    ladder = np.geomspace(b0, b1, L) if L > 1 else np.array([b1])
    lev = np.broadcast_to(np.arange(L)[None, :, None], (Q, L, S)) + (
        np.arange(Q) * L)[:, None, None]
    lev = lev.copy()  # lev[q, l, c]: replica at level l of run q for segment c
    beta_rs = np.repeat(np.tile(ladder, Q)[:, None], S, axis=1)  # (R, S)
    return ladder, lev, beta_rs


def replica_exchange(E: np.ndarray, lev: np.ndarray, beta_rs: np.ndarray,
                     ladder: np.ndarray, s: int, rng: np.random.Generator) -> int:
    """Replica exchange between neighbouring levels (even pairs on even steps ``s``, odd on
    odd), per run and segment; updates ``lev`` and ``beta_rs``. Returns the swaps made."""
    L = len(ladder)
    seg_ids = np.arange(E.shape[1])
    ls = np.arange(s % 2, L - 1, 2)
    if not len(ls):
        return 0
    a, b = lev[:, ls, :], lev[:, ls + 1, :]
    d = (ladder[ls] - ladder[ls + 1])[None, :, None] * (
        E[a, seg_ids] - E[b, seg_ids])
    swap = np.log(rng.random(d.shape)) < d
    lev[:, ls, :] = np.where(swap, b, a)
    lev[:, ls + 1, :] = np.where(swap, a, b)
    beta_rs[lev, seg_ids] = ladder[None, :, None]
    return int(swap.sum())
