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

Conflicts come from an index of (t, cell) resources, never from comparing all pairs of AGVs:
two candidates conflict when their centres come closer than the safety distance in the plane
at any instant (issue 14; :mod:`.conflicts`, :mod:`.clearance`). Each candidate claims, at
every step t ≥ 1, the lane ball of radius r around its cell and the plane cliques of its cell
and of its move since t − 1.

This module holds :class:`RouteProblem`, which ties the parts together: the candidates
(:mod:`.candidates`), the resource index and conflicts (:mod:`.conflicts`), the ILP, the QUBO
and its penalties (:mod:`.formulations`), and the greedy repair (:mod:`.repair`).
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from .candidates import build_candidates
from .cells import CellGraph
from .conflicts import (
    UnsafeSnapshotError,
    build_conflicts,
    check_separated,
    conflict_components,
    conflict_lists,
    drop_fixed_pairs,
)
from .formulations import IlpData
from .formulations import ilp as _ilp
from .formulations import paper_qubo as _paper_qubo
from .formulations import penalties as _penalties
from .formulations import qubo as _qubo
from .repair import greedy_repair
from .types import Candidate, FleetSnapshot, PlanningConfig

__all__ = ["IlpData", "RouteProblem", "UnsafeSnapshotError", "build_problem", "conflict_lists",
           "greedy_repair"]


class RouteProblem:
    """Candidates, weights and conflicts of one cycle, with ILP and QUBO views.

    Attributes:
        agv_ids: AGVs in snapshot order.
        cand_agv: ``(A,)`` AGV index of each candidate.
        cand_advance: ``(A,)`` cells advanced by each candidate.
        cand_path: ``(A,)`` which path of its AGV a candidate follows: 0 its path ahead, j its
            detour j (issue 7; all 0 without detours).
        has_detours: some AGV carries detours or gains (:func:`.candidates.build_candidates`);
            without them the candidates and weights are exactly the paper's.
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
        self.horizon_steps = config.horizon_steps
        cand = build_candidates(cells, snapshot, config)
        self.agv_ptr = cand.agv_ptr
        self.cand_agv = cand.cand_agv
        self.cand_advance = cand.cand_advance
        self.positions = cand.positions
        self.priority = cand.priority
        self.weights = cand.weights
        self.cand_path = cand.cand_path
        self.has_detours = cand.has_detours
        start = self.positions[self.agv_ptr[:-1], 0] if len(self.agv_ids) else np.empty(0, int)
        # Fixed: AGVs with only the hold candidate (inactive: obstacles, stale, held)
        fixed = np.diff(self.agv_ptr) == 1
        check_separated(cells, start, config.safety_distance_m, self.agv_ids, fixed)
        index = build_conflicts(cells, config, self.positions, self.cand_agv, self.agv_ptr)
        if fixed.sum() >= 2:
            index = drop_fixed_pairs(index, self.cand_agv, fixed)
        self.conflicts = index.conflicts
        self.res_ptr = index.res_ptr
        self.res_cand = index.res_cand
        self.crowded_zones = index.crowded_zones
        self.components = conflict_components(self.num_agvs, self.cand_agv, self.conflicts)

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
        sub.components = conflict_components(sub.num_agvs, sub.cand_agv, sub.conflicts)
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
        p.components = conflict_components(p.num_agvs, p.cand_agv, p.conflicts)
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
        return _penalties(self)

    def bqm(self, labelled: bool = False):
        """The QUBO as a :class:`dimod.BinaryQuadraticModel`.

        Variables are candidate indices 0..A−1, or (AGV index, μ) with ``labelled``.
        """
        return _qubo(self, labelled)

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
        return _paper_qubo(self, lam1, lam2, labelled)

    def ilp(self) -> IlpData:
        """The paper's linear programme as sparse matrices (maximise c·x)."""
        return _ilp(self)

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


def build_problem(
    cells: CellGraph, snapshot: FleetSnapshot, config: PlanningConfig
) -> RouteProblem:
    """Candidates, weights and conflicts for one cycle.

    Raises:
        UnsafeSnapshotError: the snapshot's AGVs are already closer than the safety distance.
        ValueError: a path cell is not on the plant.
    """
    return RouteProblem(cells, snapshot, config)
