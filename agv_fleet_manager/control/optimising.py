"""The optimising controller (the paper's receding-horizon planner): snapshot in, per-AGV plan
out (DESIGN.md §1–2). "Planner" alone, in this package, means the ROS node.

Every cycle: build the problem and solve it with the chosen backend (its backup if the
backend is unavailable or fails). The plan then goes through the cycle
(:class:`~.cycle.PlanningCycle`), which validates it once and falls back if it must: when
neither backend finds a feasible assignment the controller raises :class:`~.cycle.NoPlanError`.
A snapshot whose AGVs are already too close (:class:`UnsafeSnapshotError`) gives a *local*
emergency hold: the AGVs of the too-close pairs hold where they are (fixed obstacles, whose
closeness the problem then tolerates) and the rest of the fleet is planned around them as
usual; the validator checks that plan with the held pairs' closeness allowed while both hold
still (issue 15 item 2: an unexpected closeness never stops the whole fleet).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..core.cells import CellGraph
from ..core.clearance import plane_conflicts
from ..core.problem import RouteProblem, UnsafeSnapshotError, build_problem
from ..core.types import FleetSnapshot, Plan, PlanningConfig
from ..solvers.base import Backend, BackendError, SolveResult
from .cycle import NoPlanError


@dataclass(frozen=True)
class SolveOptions:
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


def hold_agvs(snapshot: FleetSnapshot, agv_ids: set[str]) -> FleetSnapshot:
    """``snapshot`` with the AGVs ``agv_ids`` made fixed obstacles where they stand."""
    return FleetSnapshot(tuple(replace(a, path_ahead=a.path_ahead[:1], active=False, detours=(),
                                       path_gains=()) if a.agv_id in agv_ids else a
                               for a in snapshot.agvs),
                         time_s=snapshot.time_s, cycle=snapshot.cycle)


class OptimisingController:
    """The paper's iterate-every-T loop, one :meth:`plan` call per cycle.

    Args:
        cells: the discretised plant.
        config: model parameters.
        backend: the solver backend (injected; see :func:`solvers.get_backend`).
        backup: used when ``backend`` is unavailable, too small a licence, or fails.
        options: time limit and seed.
    """

    def __init__(self, cells: CellGraph, config: PlanningConfig, backend: Backend,
                 backup: Backend | None = None, options: SolveOptions = SolveOptions()):
        self.cells = cells
        self.config = config
        self.backend = backend
        self.backup = backup
        self.options = options
        plane_conflicts(cells, config.safety_distance_m)  # once per plant, not in a cycle

    @property
    def name(self) -> str:
        return self.backend.name

    def set_backend(self, backend: Backend) -> None:
        self.backend = backend

    def plan(self, snapshot: FleetSnapshot) -> Plan:
        """The plan of one cycle (not yet validated: the cycle does that).

        Raises:
            NoPlanError: neither the backend nor its backup gave a feasible assignment.
        """
        t0 = time.perf_counter()
        held: list[str] = []
        plan_for = snapshot
        while True:
            try:
                problem = build_problem(self.cells, plan_for, self.config)
                break
            except UnsafeSnapshotError as exc:
                close = {a for pair in exc.pairs for a in pair}
                more = [a for a in plan_for.agvs  # not fixed yet: can move
                        if a.agv_id in close and a.active and len(a.path_ahead) > 1]
                if not more:  # cannot happen (fixed pairs are tolerated): hold everyone
                    return self._emergency_hold(snapshot, str(exc), t0)
                held += [a.agv_id for a in more]
                plan_for = hold_agvs(plan_for, {a.agv_id for a in more})
        t_build = time.perf_counter() - t0
        seed = None if self.options.seed is None else (self.options.seed + snapshot.cycle) % 2**32
        result, notes = self._solve(problem, seed)
        t_solve = time.perf_counter() - t0 - t_build
        if result is not None and not result.feasible:
            notes.append(f"{result.backend}: no feasible assignment")
            result = None
        if result is None:
            raise NoPlanError("; ".join(notes) or f"{self.name}: no feasible assignment")
        traj = problem.trajectories(result.choice)
        fallback = ("" if result.backend == self.backend.name
                    else f"backup {result.backend}: " + "; ".join(notes))
        info = {}
        if held:
            why = (f"local hold: {', '.join(held)} closer than the safety distance to another "
                   "AGV at the start of the cycle; they hold, the rest is planned round them")
            fallback = f"{fallback}; {why}" if fallback else why
            info = {"emergency": True, "held": tuple(held)}
        advance = (traj[:, 1:] != traj[:, :-1]).sum(axis=1).astype(np.int64)
        return Plan(
            cycle=snapshot.cycle,
            agv_ids=problem.agv_ids,
            trajectories=traj,
            advance_cells=advance,
            objective=result.objective,
            backend=result.backend,
            fallback=fallback,
            validation=None,
            timing_s={"build": t_build, "solve": t_solve,
                      "total": time.perf_counter() - t0},
            info={"num_variables": problem.num_variables,
                  "num_conflicts": len(problem.conflicts),
                  "components": int(problem.components.max() + 1) if problem.num_agvs else 0,
                  "horizon_steps": self.config.horizon_steps,
                  "optimal": result.optimal, "repaired": result.repaired, **info},
        )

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

    def _emergency_hold(self, snapshot: FleetSnapshot, why: str, t0: float) -> Plan:
        """Everyone stays where it is: the AGVs are already closer than the safety distance
        (the validator then tolerates that closeness, since nobody moves)."""
        K = self.config.horizon_steps
        traj = np.array([[a.cell] * (K + 1) for a in snapshot.agvs], dtype=np.int64).reshape(
            len(snapshot.agvs), K + 1
        )
        return Plan(snapshot.cycle, tuple(a.agv_id for a in snapshot.agvs), traj,
                    np.zeros(len(snapshot.agvs), dtype=np.int64), 0.0, "hold",
                    f"emergency hold: {why}", None,
                    {"build": 0.0, "solve": 0.0, "total": time.perf_counter() - t0},
                    {"emergency": True})
