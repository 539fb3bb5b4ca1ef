"""The route-selection problem of one planning cycle: candidates, conflicts, ILP and QUBO.

Notation follows Ohzeki et al. 2019 (DESIGN.md §2): q_iμ = 1 when AGV i takes candidate μ
("advance μ cells, then hold"); w_iμ is its progress weight.

* ILP:  max Σ w_iμ q_iμ  s.t.  Σ_μ q_iμ = 1 for every AGV i, and Σ_{a ∈ R} q_a ≤ 1 for every
  (t, cell) resource R claimed by candidates of two or more AGVs.
* QUBO: f(q) = −Σ w q + λ1 Σ_i (Σ_μ q_iμ − 1)² + λ2 Σ_{conflicting pairs (a,b)} q_a q_b.

Beyond the paper, each merge or crossing node M is one more resource per step: its
*approach* (M and the last D−1 cells of every lane into M, D the separation in cells) holds at
most one AGV at a time. Without it two AGVs can stop on different lanes into M, each within D
of M and exactly D apart, and neither can ever pass M without breaking the separation (a
deadlock seen in simulation). A zone that already holds two AGVs in the snapshot is left out
for that cycle, so holding stays feasible.

With detours (issue 7, opt-in: :mod:`.detours`) an AGV also has the prefixes of alternative
paths as candidates, weighted by the remaining distance they save; the ILP, QUBO, cliques and
decomposition are unchanged, they only see more candidates per AGV.

Conflicts come from an index of (t, cell) resources (each candidate claims the footprint ball
of radius r around its cell at every step t ≥ 1), never from comparing all pairs of AGVs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .cells import CellGraph
from .types import Candidate, FleetSnapshot, PlanningConfig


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


@dataclass
class IlpData:
    """max c·x  s.t.  A_eq x = 1,  A_ub x ≤ 1,  x ∈ {0,1}  (scipy CSR matrices)."""

    c: np.ndarray
    a_eq: object
    a_ub: object


class RouteProblem:
    """Candidates, weights and conflicts of one cycle, with ILP and QUBO views.

    Attributes:
        agv_ids: AGVs in snapshot order.
        cand_agv: ``(A,)`` AGV index of each candidate.
        cand_advance: ``(A,)`` cells advanced by each candidate.
        cand_path: ``(A,)`` which path of its AGV a candidate follows: 0 its path ahead, j its
            detour j (issue 7; all 0 without detours).
        has_detours: some AGV carries detours or gains (:meth:`_detour_candidates`); without
            them the candidates and weights are exactly the paper's.
        agv_ptr: ``(n+1,)`` candidates of AGV i are ``agv_ptr[i]:agv_ptr[i+1]`` (μ = 0 first).
        positions: ``(A, K+1)`` cell of each candidate at each step.
        weights: ``(A,)`` progress weight w_iμ.
        conflicts: ``(P, 2)`` conflicting candidate pairs (a < b, different AGVs), unique.
        res_ptr, res_cand: CSR cliques: candidates that claim one contested resource.
        components: ``(n,)`` label of each AGV's component in the conflict graph.
    """

    def __init__(self, cells: CellGraph, snapshot: FleetSnapshot, config: PlanningConfig):
        self.cells = cells
        self.snapshot = snapshot
        self.config = config
        self.agv_ids = tuple(a.agv_id for a in snapshot.agvs)
        self.crowded_zones = 0
        n = len(snapshot.agvs)
        K = config.horizon_steps
        self.horizon_steps = K
        # Paths ahead as an (n, K+1) array, each padded with its last cell.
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
        active = np.fromiter((a.active for a in snapshot.agvs), bool, n)
        counts = np.where(active, lens, 1).astype(np.int64)  # K_i + 1 candidates
        self.agv_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        A = int(self.agv_ptr[-1])
        self.cand_agv = np.repeat(np.arange(n), counts)
        self.cand_advance = np.arange(A) - self.agv_ptr[self.cand_agv]
        # Candidate μ of AGV i: its path's cell min(t, μ) at step t.
        steps = np.minimum(np.arange(K + 1)[None, :], self.cand_advance[:, None])
        self.positions = paths[self.cand_agv[:, None], steps]
        self.priority = self._priority_factors()
        self.weights = self.cand_advance * self.priority[self.cand_agv]
        self.cand_path = np.zeros(A, dtype=np.int64)
        self.has_detours = any(a.has_alternatives for a in snapshot.agvs)
        if self.has_detours:
            self._detour_candidates(active)
        self._check_snapshot_separated()
        self._build_conflicts()

    # -- construction --------------------------------------------------------------------------

    def _detour_candidates(self, active: np.ndarray) -> None:
        """The general candidate set (issue 7): per AGV hold, then "advance k cells along path
        j, then hold" for its path ahead (j = 0) and each detour (j >= 1), k = 1..K. Weights
        are the paths' gains (k without them), averaged over the horizon's steps t = 1..K
        (gain at min(t, k)), times the priority factor. Candidates whose
        cells repeat an earlier one of the same AGV are dropped."""
        K, N = self.horizon_steps, self.cells.num_cells
        ptr, adv, pos, w, pj = [0], [], [], [], []
        for i, a in enumerate(self.snapshot.agvs):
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
                    for k in range(1, len(path)):
                        cells_k = tuple(path[min(t, k)] for t in range(K + 1))
                        if cells_k in seen:
                            continue
                        seen.add(cells_k)
                        # Progress averaged over the steps of the horizon: of two ways to
                        # the same gain, the one that gets there sooner weighs more.
                        g = sum(float(gains[min(t, k)]) for t in range(1, K + 1)) / K
                        rows.append((j, k, cells_k, g))
            for j, k, cells_k, g in rows:
                pj.append(j)
                adv.append(k)
                pos.append(cells_k)
                w.append(g)
            ptr.append(ptr[-1] + len(rows))
        self.agv_ptr = np.asarray(ptr, dtype=np.int64)
        self.cand_agv = np.repeat(np.arange(len(ptr) - 1), np.diff(self.agv_ptr))
        self.cand_advance = np.asarray(adv, dtype=np.int64)
        self.cand_path = np.asarray(pj, dtype=np.int64)
        self.positions = np.asarray(pos, dtype=np.int64).reshape(len(adv), K + 1)
        self.weights = np.asarray(w, dtype=float) * self.priority[self.cand_agv]

    def _priority_factors(self) -> np.ndarray:
        snap, cfg = self.snapshot, self.config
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

    def _check_snapshot_separated(self) -> None:
        r = self.config.footprint_radius
        ptr, idx = self.cells.balls(r)
        cur = self.positions[self.agv_ptr[:-1], 0] if len(self.agv_ids) else np.empty(0, int)
        sizes = ptr[cur + 1] - ptr[cur]
        agv = np.repeat(np.arange(len(cur)), sizes)
        cell = idx[np.repeat(ptr[cur], sizes) + np.arange(len(agv))
                   - np.repeat(np.cumsum(sizes) - sizes, sizes)]
        order = np.argsort(cell, kind="stable")
        cell, agv = cell[order], agv[order]
        same = np.flatnonzero(cell[1:] == cell[:-1])
        bad: set[tuple[int, int]] = set()
        for k in same:  # only where two footprints overlap: none in a safe snapshot
            i, j = int(agv[k]), int(agv[k + 1])
            bad.add((min(i, j), max(i, j)))
        if bad:
            raise UnsafeSnapshotError(
                [(self.agv_ids[i], self.agv_ids[j]) for i, j in sorted(bad)]
            )

    def _build_conflicts(self) -> None:
        """Index (t, cell) resources and derive clique constraints and conflicting pairs."""
        K, N = self.horizon_steps, self.cells.num_cells
        A = len(self.cand_agv)
        ptr, idx = self.cells.balls(self.config.footprint_radius)
        # (candidate, resource key) for every step t = 1..K and every footprint cell.
        cand_list, key_list = [], []
        for t in range(1, K + 1):
            c = self.positions[:, t]
            sizes = ptr[c + 1] - ptr[c]
            cand = np.repeat(np.arange(A), sizes)
            starts = np.repeat(ptr[c], sizes)
            offs = np.arange(len(cand)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
            cand_list.append(cand)
            key_list.append(t * N + idx[starts + offs])
        base = (K + 1) * N
        if self.config.merge_zones:
            # Cell → zones (CSR), then drop zones already shared at t = 0.
            cptr, zz, Z = self.cells.merge_zone_index(self.config.min_separation_cells - 1)
            start = self.positions[self.agv_ptr[:-1], 0]
            z_at0 = np.concatenate([zz[cptr[c] : cptr[c + 1]] for c in start]) if len(
                start) else np.empty(0, np.int64)
            crowded = np.flatnonzero(np.bincount(z_at0, minlength=Z) > 1)
            for t in range(1, K + 1):
                c = self.positions[:, t]
                sizes = cptr[c + 1] - cptr[c]
                cand = np.repeat(np.arange(A), sizes)
                offs = np.arange(len(cand)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
                z = zz[np.repeat(cptr[c], sizes) + offs]
                keep = ~np.isin(z, crowded)
                cand_list.append(cand[keep])
                key_list.append(base + t * Z + z[keep])
            base += (K + 1) * Z
            self.crowded_zones = len(crowded)
        if self.config.footprint_radius == 0:
            # With zero-radius footprints, adjacent AGVs may swap cells: add (t, lane step)
            # resources for every move between t-1 and t.
            for t in range(1, K + 1):
                a, b = self.positions[:, t - 1], self.positions[:, t]
                moving = np.nonzero(a != b)[0]
                lo, hi = np.minimum(a[moving], b[moving]), np.maximum(a[moving], b[moving])
                cand_list.append(moving)
                key_list.append(base + (t * N + lo) * N + hi)
        cand = np.concatenate(cand_list) if cand_list else np.empty(0, np.int64)
        key = np.concatenate(key_list) if key_list else np.empty(0, np.int64)
        # One entry per (resource, candidate): candidates that hold claim the same key twice.
        A64 = np.int64(max(A, 1))
        comb = _unique(key * A64 + cand)
        key, cand = comb // A64, comb % A64
        agv = self.cand_agv[cand]
        self.res_ptr = np.zeros(1, np.int64)
        self.res_cand = np.empty(0, np.int64)
        self.conflicts = np.empty((0, 2), dtype=np.int64)
        if len(key):
            # Resources claimed by two or more distinct AGVs (contested), as groups of the
            # sorted (key, candidate) list.
            starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
            sizes = np.diff(np.r_[starts, len(key)])
            multi = np.minimum.reduceat(agv, starts) != np.maximum.reduceat(agv, starts)
            g_of = np.repeat(np.arange(len(starts)), sizes)
            sel = np.flatnonzero(multi[g_of])  # elements of contested groups
            if len(sel):
                # Every pair (e, f) of elements of one contested group, e before f: candidates
                # are sorted within a group, so cand[e] < cand[f].
                offset = sel - starts[g_of[sel]]
                later = sizes[g_of[sel]] - offset - 1
                first = np.repeat(sel, later)
                step = np.arange(len(first)) - np.repeat(np.cumsum(later) - later, later)
                second = first + 1 + step
                keep = agv[first] != agv[second]
                pa, pb = cand[first[keep]], cand[second[keep]]
                pk = _unique(pa * A64 + pb)
                self.conflicts = np.stack([pk // A64, pk % A64], axis=1)
                # Cliques for the ILP, deduplicated (neighbouring resources are often claimed
                # by the same candidates): a set is identified by its size and the sum of
                # random 64-bit tags of its members (wrapping; collisions ~ 2^-64).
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
                self.res_ptr = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
                idx = np.repeat(starts[gs], lens) + (
                    np.arange(lens.sum()) - np.repeat(self.res_ptr[:-1], lens)
                )
                self.res_cand = cand[idx]
        self.components = self._components()

    def _components(self) -> np.ndarray:
        """Component label per AGV in the graph of AGVs with conflicting candidates."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        n = len(self.agv_ids)
        if n == 0:
            return np.empty(0, np.int64)
        e = self.cand_agv[self.conflicts] if len(self.conflicts) else np.empty((0, 2), int)
        g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        _, labels = connected_components(g, directed=False)
        return labels.astype(np.int64)

    # -- decomposition ---------------------------------------------------------------------

    def component_agvs(self) -> list[np.ndarray]:
        """AGV indices of each conflict component (AGVs that cannot interact in the horizon
        are in different components)."""
        order = np.argsort(self.components, kind="stable")
        bounds = np.searchsorted(self.components[order], np.arange(self.components.max() + 2))
        return [order[bounds[c] : bounds[c + 1]] for c in range(len(bounds) - 1)]

    def restrict(self, agvs: np.ndarray) -> RouteProblem:
        """The sub-problem of the AGVs ``agvs`` (a union of whole components): candidates,
        weights, conflicts and cliques remapped to local indices. It carries no plant or
        snapshot, so it pickles small for a worker process."""
        agvs = np.asarray(agvs, dtype=np.int64)
        sub = RouteProblem.__new__(RouteProblem)
        counts = np.diff(self.agv_ptr)[agvs]
        glob = np.concatenate(
            [np.arange(self.agv_ptr[i], self.agv_ptr[i + 1]) for i in agvs]
        ) if len(agvs) else np.empty(0, np.int64)
        local = np.full(self.num_variables, -1, dtype=np.int64)
        local[glob] = np.arange(len(glob))
        sub.cells = None
        sub.snapshot = None
        sub.config = self.config
        sub.horizon_steps = self.horizon_steps
        sub.crowded_zones = 0
        sub.agv_ids = tuple(self.agv_ids[i] for i in agvs)
        sub.agv_ptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        sub.cand_agv = np.repeat(np.arange(len(agvs)), counts)
        sub.cand_advance = self.cand_advance[glob]
        sub.cand_path = self.cand_path[glob]
        sub.has_detours = self.has_detours
        sub.positions = self.positions[glob]
        sub.priority = self.priority[agvs]
        sub.weights = self.weights[glob]
        sub.global_index = glob
        c = local[self.conflicts] if len(self.conflicts) else np.empty((0, 2), np.int64)
        sub.conflicts = c[(c >= 0).all(axis=1)] if len(c) else c
        members = local[self.res_cand]
        lens = np.diff(self.res_ptr)
        res_of = np.repeat(np.arange(len(lens)), lens)
        keep_res = np.zeros(len(lens), dtype=bool)
        if len(members):
            keep_res[res_of[members >= 0]] = True
        keep_el = keep_res[res_of] if len(members) else np.zeros(0, bool)
        sub.res_cand = members[keep_el]
        sub.res_ptr = np.concatenate([[0], np.cumsum(lens[keep_res])]).astype(np.int64)
        sub.components = sub._components()
        return sub

    # Arrays that define the problem for a solver (see :meth:`save`).
    _SAVED = ("agv_ptr", "cand_advance", "cand_path", "positions", "priority", "weights",
              "conflicts", "res_cand", "res_ptr")

    def save(self, path) -> None:
        """Write what a solver sees (candidates, weights, conflicts, resources, config) to an
        ``.npz`` file: a cycle's problem to attach to a bug report or keep as a test case.
        The plant and snapshot are not saved; :meth:`load` gives a problem like
        :meth:`restrict`'s."""
        import dataclasses
        import json

        np.savez_compressed(
            path, agv_ids=np.array(self.agv_ids, dtype=str),
            horizon_steps=self.horizon_steps, has_detours=self.has_detours,
            config=json.dumps(dataclasses.asdict(self.config)),
            **{k: getattr(self, k) for k in self._SAVED})

    @classmethod
    def load(cls, path) -> RouteProblem:
        """A problem written by :meth:`save`.

        Raises:
            ValueError: the file is not one :meth:`save` wrote (names the missing array).
        """
        import json

        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in (*cls._SAVED, "agv_ids", "config") if k not in z.files]
            if missing:
                raise ValueError(f"{path}: not a saved route problem (no {missing[0]!r}); "
                                 "write it with RouteProblem.save")
            p = cls.__new__(cls)
            p.cells = p.snapshot = None
            p.config = PlanningConfig(**json.loads(str(z["config"])))
            p.horizon_steps = int(z["horizon_steps"])
            p.has_detours = bool(z["has_detours"])
            p.crowded_zones = 0
            p.agv_ids = tuple(str(a) for a in z["agv_ids"])
            for k in cls._SAVED:
                setattr(p, k, np.array(z[k]))
        p.cand_agv = np.repeat(np.arange(len(p.agv_ptr) - 1), np.diff(p.agv_ptr))
        p.global_index = np.arange(len(p.cand_agv))
        p.components = p._components()
        return p

    # -- views ---------------------------------------------------------------------------------

    @property
    def num_agvs(self) -> int:
        return len(self.agv_ids)

    @property
    def num_variables(self) -> int:
        return len(self.cand_agv)

    def candidate(self, a: int) -> Candidate:
        return Candidate(
            int(self.cand_agv[a]), int(self.cand_advance[a]), tuple(self.positions[a].tolist())
        )

    def var(self, a: int) -> tuple[int, int]:
        """QUBO variable label of candidate ``a``: (AGV index, μ), μ its index among the AGV's
        candidates (= cells advanced when there are no detours)."""
        return (int(self.cand_agv[a]), int(a - self.agv_ptr[self.cand_agv[a]]))

    @cached_property
    def penalties(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-AGV (λ1_i, λ2_i) chosen so that every ILP optimum is a QUBO ground state.

        Why this is enough: take one component C of the conflict graph (components add up
        independently); let W = Σ_{i∈C} max_μ w_iμ and w_max = max_{i∈C,μ} w_iμ. A feasible q
        has f(q) = −Σ w q ≥ −W, and the optimum has f* = −OPT ≤ 0 (everyone holding is
        feasible and has weight 0). For an infeasible q:
          * if some AGV has m ≠ 1 candidates chosen, the reward is at most W + Σ (m_i − 1)⁺
            w_max while the one-hot penalty is λ1 Σ (m_i − 1)²; each such AGV costs at least
            λ1 − w_max more than it can gain, so f(q) ≥ −W + λ1 − w_max > 0 ≥ f* when
            λ1 > W + w_max;
          * if every AGV has exactly one candidate but two conflict, f(q) ≥ −W + λ2 > f* when
            λ2 > W.
        Any feasible assignment G gives OPT ≥ Σ w(G), so "W" above may be replaced by the gap
        W − Σ w(G): we take G from the greedy repair (everyone holds, then each AGV takes its
        largest advance that conflicts with nobody), per component. Where AGVs are free, G is
        the optimum and the penalties shrink to λ2 = 1, λ1 = w_max + 1: a low barrier between
        the candidates of one AGV, which annealers need.

        A bound of one largest gain (λ > w_max) is not enough in general: leaving one AGV
        unassigned can free a whole queue of followers at once. We use λ2 = W − G + 1 and
        λ1 = W − G + w_max + 1 per component.
        """
        n = self.num_agvs
        wmax_agv = np.zeros(n)
        if self.num_variables:
            np.maximum.at(wmax_agv, self.cand_agv, self.weights)
        W = np.bincount(self.components, weights=wmax_agv, minlength=n)
        greedy = greedy_repair(self, self.hold_choice(), np.arange(n), None) if n else []
        G = np.bincount(self.components, weights=self.weights[greedy], minlength=n)
        wm = np.zeros(n)
        np.maximum.at(wm, self.components, wmax_agv)
        gap = np.maximum(W - G, 0.0)
        lam2 = gap[self.components] + 1.0
        lam1 = lam2 + wm[self.components]
        return lam1, lam2

    def bqm(self, labelled: bool = False):
        """The QUBO as a :class:`dimod.BinaryQuadraticModel`.

        Variables are candidate indices 0..A−1, or (AGV index, μ) with ``labelled``.
        """
        import dimod

        lam1, lam2 = self.penalties
        A = self.num_variables
        # λ1 (Σ_μ q − 1)² = λ1 (−Σ q + 2 Σ_{μ<ν} q_μ q_ν + 1)   (q² = q)
        lin = -self.weights - lam1[self.cand_agv]
        rows, cols, vals = [], [], []
        for i in range(self.num_agvs):
            lo, hi = int(self.agv_ptr[i]), int(self.agv_ptr[i + 1])
            if hi - lo > 1:
                ii, jj = np.triu_indices(hi - lo, k=1)
                rows.append(lo + ii)
                cols.append(lo + jj)
                vals.append(np.full(len(ii), 2.0 * lam1[i]))
        if len(self.conflicts):
            rows.append(self.conflicts[:, 0])
            cols.append(self.conflicts[:, 1])
            # Both AGVs of a pair are in one component, so their λ2 agree.
            vals.append(lam2[self.cand_agv[self.conflicts[:, 0]]])
        r = np.concatenate(rows) if rows else np.empty(0, np.int64)
        c = np.concatenate(cols) if cols else np.empty(0, np.int64)
        v = np.concatenate(vals) if vals else np.empty(0)
        bqm = dimod.BinaryQuadraticModel.from_numpy_vectors(
            lin.astype(float), (r, c, v.astype(float)), float(lam1.sum()), dimod.BINARY
        )
        if labelled:
            bqm.relabel_variables({a: self.var(a) for a in range(A)}, inplace=True)
        return bqm

    def paper_bqm(self, lam1: float | None = None, lam2: float | None = None,
                  labelled: bool = False):
        """The paper's form: −Σ w q + λ1 Σ_i (Σ_μ q_iμ − 1)² + λ2 Σ_R (Σ_{a∈R} q_a − 1)²,
        with R over the contested (t, cell) resources.

        Relation to :meth:`bqm`: expanding (Σ_{a∈R} q_a − 1)² with q² = q gives
        1 − Σ_{a∈R} q_a + 2 Σ_{a<b∈R} q_a q_b. So the paper's collision term is our pair
        penalty with weight 2λ2·s_ab (s_ab = resources a and b share), plus an extra linear
        reward λ2·d_a (d_a = contested resources candidate a claims) and a constant λ2·|R|
        (it "penalises empty cells"). The reward λ2·d_a grows with how much contested space a
        candidate uses, so the paper's ground state can differ from the ILP optimum unless
        λ2·d_a is dominated; the paper scales its progress reward by (1 + λ2) to compensate.
        Our :meth:`bqm` has neither side effect. Defaults: our per-component λ's maxima.
        """
        import dimod

        l1d, l2d = self.penalties
        lam1 = float(l1d.max()) if lam1 is None and self.num_agvs else float(lam1 or 0.0)
        lam2 = float(l2d.max()) if lam2 is None and self.num_agvs else float(lam2 or 0.0)
        bqm = dimod.BinaryQuadraticModel(dimod.BINARY)
        labels = [self.var(a) if labelled else a for a in range(self.num_variables)]
        for a in range(self.num_variables):
            bqm.add_linear(labels[a], -float(self.weights[a]))
        for i in range(self.num_agvs):
            lo, hi = int(self.agv_ptr[i]), int(self.agv_ptr[i + 1])
            terms = [(labels[a], 1.0) for a in range(lo, hi)]
            bqm.add_linear_equality_constraint(terms, lam1, -1.0)
        for k in range(len(self.res_ptr) - 1):
            members = self.res_cand[self.res_ptr[k] : self.res_ptr[k + 1]]
            bqm.add_linear_equality_constraint(
                [(labels[int(a)], 1.0) for a in members], lam2, -1.0
            )
        return bqm

    def ilp(self) -> IlpData:
        """The paper's linear programme as sparse matrices (maximise c·x)."""
        from scipy.sparse import csr_matrix

        A, n = self.num_variables, self.num_agvs
        a_eq = csr_matrix(
            (np.ones(A), (self.cand_agv, np.arange(A))), shape=(n, A), dtype=float
        )
        m = len(self.res_ptr) - 1
        rows = np.repeat(np.arange(m), np.diff(self.res_ptr))
        a_ub = csr_matrix((np.ones(len(self.res_cand)), (rows, self.res_cand)), shape=(m, A))
        return IlpData(self.weights.astype(float), a_eq, a_ub)

    # -- decoding ------------------------------------------------------------------------------

    def choice_from_sample(self, sample, labelled: bool = False) -> np.ndarray | None:
        """Per-AGV chosen candidate index (global), or None if the sample is not one-hot."""
        x = np.array(
            [sample[self.var(a) if labelled else a] for a in range(self.num_variables)],
            dtype=np.int8,
        )
        return self.choice_from_vector(x)

    def choice_from_vector(self, x: np.ndarray) -> np.ndarray | None:
        counts = np.bincount(self.cand_agv[x > 0], minlength=self.num_agvs)
        if self.num_agvs and (counts != 1).any():
            return None
        return np.flatnonzero(x > 0)

    def is_feasible(self, choice: np.ndarray) -> bool:
        """One candidate per AGV and no conflicting pair chosen."""
        if len(choice) != self.num_agvs:
            return False
        if (self.cand_agv[choice] != np.arange(self.num_agvs)).any():
            return False
        if not len(self.conflicts):
            return True
        x = np.zeros(self.num_variables, dtype=bool)
        x[choice] = True
        return not (x[self.conflicts[:, 0]] & x[self.conflicts[:, 1]]).any()

    def objective(self, choice: np.ndarray) -> float:
        return float(self.weights[choice].sum())

    def energy(self, choice: np.ndarray) -> float:
        """QUBO energy of a per-AGV choice (equals −objective when feasible)."""
        x = np.zeros(self.num_variables)
        x[choice] = 1
        return self.energy_of_vector(x)

    def energy_of_vector(self, x: np.ndarray) -> float:
        lam1, lam2 = self.penalties
        e = -float(self.weights @ x)
        cnt = np.bincount(self.cand_agv, weights=x, minlength=self.num_agvs)
        e += float((lam1 * (cnt - 1.0) ** 2).sum())
        if len(self.conflicts):
            e += float(
                (lam2[self.cand_agv[self.conflicts[:, 0]]]
                 * x[self.conflicts[:, 0]] * x[self.conflicts[:, 1]]).sum()
            )
        return e

    def hold_choice(self) -> np.ndarray:
        """Everyone holds (μ = 0): feasible whenever the snapshot is separated."""
        return self.agv_ptr[:-1].copy()

    def trajectories(self, choice: np.ndarray) -> np.ndarray:
        return self.positions[choice]


def conflict_lists(problem: RouteProblem) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency of the conflict graph over candidates."""
    A = problem.num_variables
    c = problem.conflicts
    if not len(c):
        return np.zeros(A + 1, np.int64), np.empty(0, np.int64)
    both = np.concatenate([c, c[:, ::-1]])
    both = both[np.argsort(both[:, 0], kind="stable")]
    ptr = np.searchsorted(both[:, 0], np.arange(A + 1))
    return ptr, both[:, 1]


def greedy_repair(problem: RouteProblem, choice: np.ndarray, agvs, hint: np.ndarray | None
                  ) -> np.ndarray:
    """Feasible assignment for ``agvs``, the other AGVs keeping ``choice``.

    Start with ``agvs`` holding (feasible when the snapshot is separated and ``choice`` is
    feasible); then, highest priority first, give each AGV the largest advance — the one the
    hint sample chose if it fits, else the largest that conflicts with nobody's current choice.
    Feasibility holds after every step, so the result is feasible.
    """
    choice = choice.copy()
    agvs = np.asarray(agvs, dtype=np.int64)
    choice[agvs] = problem.agv_ptr[agvs]
    ptr, nbr = conflict_lists(problem)
    chosen = np.zeros(problem.num_variables, dtype=bool)
    chosen[choice] = True
    order = sorted(agvs.tolist(), key=lambda i: (-problem.priority[i], i))
    for i in order:
        lo, hi = int(problem.agv_ptr[i]), int(problem.agv_ptr[i + 1])
        prefs = list(range(hi - 1, lo - 1, -1))
        if problem.has_detours:  # candidates are not in order of weight: best first
            prefs.sort(key=lambda a: -problem.weights[a])
        if hint is not None:
            picked = [a for a in range(lo, hi) if hint[a]]
            if len(picked) == 1:
                prefs.remove(picked[0])
                prefs.insert(0, picked[0])
        chosen[choice[i]] = False
        for a in prefs:
            if not chosen[nbr[ptr[a] : ptr[a + 1]]].any():
                choice[i] = a
                break
        chosen[choice[i]] = True
    return choice


def build_problem(
    cells: CellGraph, snapshot: FleetSnapshot, config: PlanningConfig
) -> RouteProblem:
    """Candidates, weights and conflicts for one cycle.

    Raises:
        UnsafeSnapshotError: the snapshot's AGVs are already closer than the safety distance.
        ValueError: a path cell is not on the plant.
    """
    return RouteProblem(cells, snapshot, config)
