"""Receding-horizon planner: snapshot in, validated per-AGV plan out (DESIGN.md §1–2).

Every cycle: build the problem, solve it with the chosen backend (its backup if the backend
is unavailable or fails), run the independent validator, and publish only a plan that
passes. Otherwise fall back to the previous plan's remainder, or to everyone holding.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..core.cells import CellGraph
from ..core.problem import RouteProblem, UnsafeSnapshotError, build_problem
from ..core.types import FleetSnapshot, Plan, PlanningConfig
from ..core.validator import PlanValidator
from ..solvers.base import Backend, BackendError, SolveResult


@dataclass(frozen=True)
class PlannerOptions:
    """How the planner calls its backend.

    Attributes:
        time_limit_s: the backend's time limit per cycle (s); the deadline of a cycle.
        seed: base seed; cycle c uses ``seed + c`` so runs are reproducible.
    """

    time_limit_s: float = 1.0
    seed: int | None = 0

    def __post_init__(self):
        if not (isinstance(self.time_limit_s, (int, float)) and self.time_limit_s > 0):
            raise ValueError(f"time_limit_s must be > 0, got {self.time_limit_s!r}")
        if self.seed is not None and (not isinstance(self.seed, int) or self.seed < 0):
            raise ValueError(f"seed must be None or an integer >= 0, got {self.seed!r}")


class RecedingHorizonPlanner:
    """The paper's iterate-every-T loop, one :meth:`plan` call per cycle.

    Args:
        cells: the discretised plant.
        config: model parameters.
        backend: the solver backend (injected; see :func:`solvers.get_backend`).
        backup: used when ``backend`` is unavailable, too small a licence, or fails.
        options: time limit and seed.
    """

    def __init__(self, cells: CellGraph, config: PlanningConfig, backend: Backend,
                 backup: Backend | None = None, options: PlannerOptions = PlannerOptions()):
        self.cells = cells
        self.config = config
        self.backend = backend
        self.backup = backup
        self.options = options
        self.validator = PlanValidator(cells, config.safety_distance_m, config.speed_mps,
                                       config.dt_s)
        self._previous: Plan | None = None
        self._previous_snapshot: FleetSnapshot | None = None

    @property
    def name(self) -> str:
        return self.backend.name

    def set_backend(self, backend: Backend) -> None:
        self.backend = backend

    def plan(self, snapshot: FleetSnapshot) -> Plan:
        t0 = time.perf_counter()
        K = self.config.horizon_steps
        try:
            problem = build_problem(self.cells, snapshot, self.config)
        except UnsafeSnapshotError as exc:
            return self._emergency_hold(snapshot, str(exc), t0)
        t_build = time.perf_counter() - t0
        seed = None if self.options.seed is None else (self.options.seed + snapshot.cycle) % 2**32
        result, notes = self._solve(problem, seed)
        t_solve = time.perf_counter() - t0 - t_build
        if result is not None and not result.feasible:
            notes.append(f"{result.backend}: no feasible assignment")
            result = None
        t_v = time.perf_counter()
        traj, used, verdict, fallback, result_obj = self._validated(snapshot, problem, result,
                                                                    notes)
        t_validate = time.perf_counter() - t_v
        advance = np.array(
            [int((traj[i, 1:] != traj[i, :-1]).sum()) for i in range(len(traj))], dtype=np.int64
        )
        plan = Plan(
            cycle=snapshot.cycle,
            agv_ids=problem.agv_ids,
            trajectories=traj,
            advance_cells=advance,
            objective=result_obj,
            backend=used,
            fallback=fallback,
            validation=verdict,
            timing_s={"build": t_build, "solve": t_solve, "validate": t_validate,
                      "total": time.perf_counter() - t0},
            info={"num_variables": problem.num_variables,
                  "num_conflicts": len(problem.conflicts),
                  "components": int(problem.components.max() + 1) if problem.num_agvs else 0,
                  "horizon_steps": K,
                  "optimal": None if result is None else result.optimal,
                  "repaired": False if result is None else result.repaired},
        )
        self._previous, self._previous_snapshot = plan, snapshot
        return plan

    def _solve(self, problem: RouteProblem, seed: int | None
               ) -> tuple[SolveResult | None, list[str]]:
        """The backend's result, or its backup's where it fails (None if both do), and the
        notes on what failed."""
        notes: list[str] = []
        for backend in (self.backend, self.backup):
            if backend is None:
                continue
            try:
                return backend.solve(problem, time_limit_s=self.options.time_limit_s,
                                     seed=seed), notes
            except BackendError as exc:  # unavailable, licence, too large, failed
                notes.append(f"{backend.name}: {exc}")
        return None, notes

    def _validated(self, snapshot: FleetSnapshot, problem: RouteProblem,
                   result: SolveResult | None, notes: list[str]):
        """What to publish: ``result``'s trajectories if the validator passes them, else a
        fallback. Returns ``(trajectories, backend used, verdict, fallback note,
        objective)``."""
        fallback = ""
        if result is not None:
            traj = problem.trajectories(result.choice)
            used = result.backend
            if used != self.backend.name:
                fallback = f"backup {used}: " + "; ".join(notes)
        else:
            traj, used = None, None
        verdict = self.validator.validate(snapshot, traj) if traj is not None else None
        if verdict is not None and not verdict.ok:
            notes.append(f"validator rejected {used}'s plan: {verdict.summary()}")
        if verdict is None or not verdict.ok:
            traj, used, verdict, why = self._fallback(snapshot, problem)
            fallback = why + (": " + "; ".join(notes) if notes else "")
            return (traj, used, verdict, fallback,
                    float(problem.weights[self._choice_of(problem, traj)].sum()))
        return traj, used, verdict, fallback, result.objective

    # -- fallbacks -------------------------------------------------------------------------

    @staticmethod
    def _choice_of(problem: RouteProblem, traj: np.ndarray) -> np.ndarray:
        """Candidate index matching each trajectory (by cells advanced; with detours, the
        candidate with exactly those cells, else holding)."""
        if problem.has_detours:
            out = problem.agv_ptr[:-1].copy()
            for i in range(problem.num_agvs):
                lo, hi = int(problem.agv_ptr[i]), int(problem.agv_ptr[i + 1])
                same = np.flatnonzero((problem.positions[lo:hi] == traj[i]).all(axis=1))
                if len(same):
                    out[i] = lo + int(same[0])
            return out
        adv = (traj[:, 1:] != traj[:, :-1]).sum(axis=1)
        return problem.agv_ptr[:-1] + np.minimum(adv, np.diff(problem.agv_ptr) - 1)

    def _remainder(self, snapshot: FleetSnapshot) -> np.ndarray | None:
        prev = self._previous
        if prev is None or prev.agv_ids != tuple(a.agv_id for a in snapshot.agvs):
            return None
        E, K = self.config.execute_steps, self.config.horizon_steps
        rest = prev.trajectories[:, E:]
        pad = np.repeat(rest[:, -1:], K + 1 - rest.shape[1], axis=1)
        traj = np.concatenate([rest, pad], axis=1)
        if (traj[:, 0] != [a.cell for a in snapshot.agvs]).any():
            return None
        return traj

    def _fallback(self, snapshot, problem):
        rem = self._remainder(snapshot)
        if rem is not None:
            v = self.validator.validate(snapshot, rem)
            if v.ok:
                return rem, "previous", v, "previous plan's remainder"
        hold = problem.trajectories(problem.hold_choice())
        return hold, "hold", self.validator.validate(snapshot, hold), "hold in place"

    def _emergency_hold(self, snapshot: FleetSnapshot, why: str, t0: float) -> Plan:
        K = self.config.horizon_steps
        traj = np.array([[a.cell] * (K + 1) for a in snapshot.agvs], dtype=np.int64).reshape(
            len(snapshot.agvs), K + 1
        )
        verdict = self.validator.validate(snapshot, traj, allow_preexisting=True)
        plan = Plan(snapshot.cycle, tuple(a.agv_id for a in snapshot.agvs), traj,
                    np.zeros(len(snapshot.agvs), dtype=np.int64), 0.0, "hold",
                    f"emergency hold: {why}", verdict,
                    {"build": 0.0, "solve": 0.0, "validate": 0.0,
                     "total": time.perf_counter() - t0}, {"emergency": True})
        self._previous, self._previous_snapshot = plan, snapshot
        return plan
