"""Exact ILP backends: HiGHS, CP-SAT and Gurobi, on the paper's linear programme
(:meth:`RouteProblem.ilp`): max Σ w q, one candidate per AGV, Σ q ≤ 1 per contested
(t, cell) resource."""

from __future__ import annotations

import os
import time

import numpy as np

from .base import (
    Backend,
    BackendError,
    BackendLicenceError,
    BackendUnavailable,
    SolveResult,
    check_seed,
    check_time_limit,
    empty_result,
    lazy_import,
)


def _result(name, problem, x, status, optimal, t_solve, t0, info=None) -> SolveResult:
    choice = problem.choice_from_vector(np.asarray(np.round(x), dtype=np.int8))
    if choice is None or not problem.is_feasible(choice):
        raise BackendError(f"{name}: solver returned an infeasible assignment (status {status})")
    return SolveResult(
        backend=name,
        choice=choice,
        objective=problem.objective(choice),
        energy=-problem.objective(choice),  # feasible: no penalty term is active
        feasible=True,
        optimal=optimal,
        status=status,
        timing_s={"solve": t_solve, "postprocess": 0.0, "total": time.perf_counter() - t0},
        info=info or {},
    )


def _warm_start_ok(problem):
    """Everyone holding: a feasible start every exact solver may use."""
    x = np.zeros(problem.num_variables)
    x[problem.hold_choice()] = 1
    return x


class HighsBackend(Backend):
    requires = ("highspy", "highspy")

    def __init__(self):
        super().__init__()
        self._highs = None

    def solve(self, problem, *, time_limit_s, seed=None):
        time_limit_s = check_time_limit(time_limit_s)
        seed = check_seed(seed)
        if problem.num_variables == 0:
            return empty_result(self.name)
        highspy = lazy_import("highspy", "highspy")
        t0 = time.perf_counter()
        ilp = problem.ilp()
        A = problem.num_variables
        if self._highs is None:
            self._highs = highspy.Highs()  # prints its banner once, at creation
        h = self._highs
        h.clearModel()
        _highs_options(h, ilp, time_limit_s, seed)
        lp = _highs_lp(highspy, ilp, A)
        t1 = time.perf_counter()
        optimal_status = highspy.HighsModelStatus.kOptimal

        def stale_vector(x):
            """Optimal, but the vector lacks the objective HiGHS reports for it. HiGHS 1.16
            did this on a MovingAI detour cycle (test/data/highs_stale_warm_start.npz): it
            handed back the warm start."""
            if x is None or h.getModelStatus() != optimal_status:
                return False
            claimed = -h.getInfo().objective_function_value
            return abs(float(ilp.c @ x) - claimed) > 1e-6 * max(1.0, abs(claimed))

        x = self._run(h, lp, problem, warm=True)
        stale = stale_vector(x)
        if stale:  # solve again without the warm start
            x = self._run(h, lp, problem, warm=False)
            if stale_vector(x):
                raise BackendError(
                    f"highs: the solution returned has objective {float(ilp.c @ x):.6g}, not "
                    f"the optimum {-h.getInfo().objective_function_value:.6g} it reports, "
                    "with and without a warm start")
        t_solve = time.perf_counter() - t1
        status = h.modelStatusToString(h.getModelStatus()).lower()
        if x is None:
            raise BackendError(f"highs: no solution (status {status})")
        optimal = h.getModelStatus() == optimal_status
        return _result(self.name, problem, x, status, optimal, t_solve, t0,
                       {"mip_gap": h.getInfo().mip_gap, "stale_warm_start": stale})

    @staticmethod
    def _run(h, lp, problem, warm: bool):
        """Pass the model (with the everyone-holds warm start if ``warm``), solve it, return
        the solution vector (None if there is none)."""
        import highspy

        h.clearSolver()
        h.passModel(lp)
        if warm:
            sol = highspy.HighsSolution()
            sol.col_value = list(_warm_start_ok(problem))
            sol.value_valid = True
            h.setSolution(sol)
        h.run()
        x = np.asarray(h.getSolution().col_value)
        return x if len(x) == lp.num_col_ else None


def _highs_options(h, ilp, time_limit_s: float, seed: int | None) -> None:
    """Quiet, one thread, the time limit and seed; gaps that stop at a proven optimum."""
    h.setOptionValue("output_flag", False)
    h.setOptionValue("time_limit", time_limit_s)
    h.setOptionValue("threads", 1)
    if seed is not None:
        h.setOptionValue("random_seed", seed % (2**31 - 1))
    integral = bool(np.all(ilp.c == np.round(ilp.c)))
    # Integer weights: a solution within < 1 of the bound is optimal, so stop there.
    h.setOptionValue("mip_abs_gap", 0.999 if integral else 1e-6)
    h.setOptionValue("mip_rel_gap", 0.0 if integral else 1e-9)


def _highs_lp(highspy, ilp, A: int):
    """The ILP as a ``highspy.HighsLp`` of ``A`` binary columns (minimising −c·x), equality
    rows first."""
    lp = highspy.HighsLp()
    lp.num_col_ = A
    mat = ilp.a_eq if ilp.a_ub.shape[0] == 0 else _vstack(ilp.a_eq, ilp.a_ub)
    m_eq = ilp.a_eq.shape[0]
    lp.num_row_ = mat.shape[0]
    lp.col_cost_ = -ilp.c  # HiGHS minimises
    lp.col_lower_ = np.zeros(A)
    lp.col_upper_ = np.ones(A)
    lp.row_lower_ = np.r_[np.ones(m_eq), np.full(mat.shape[0] - m_eq, -np.inf)]
    lp.row_upper_ = np.ones(mat.shape[0])
    csc = mat.tocsc()
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = csc.indptr
    lp.a_matrix_.index_ = csc.indices
    lp.a_matrix_.value_ = csc.data
    lp.a_matrix_.num_col_ = A
    lp.a_matrix_.num_row_ = mat.shape[0]
    lp.integrality_ = [highspy.HighsVarType.kInteger] * A
    return lp


def _vstack(a, b):
    from scipy.sparse import vstack

    return vstack([a, b]).tocsr()


class CpSatBackend(Backend):
    """CP-SAT needs integer objective coefficients: weights are scaled by ``scale`` and
    rounded (exact for the default integer progress weights).

    Args:
        num_workers: search workers; defaults to the CPU count (2 here), which proves
            optimality on these problems.
    """

    requires = ("ortools.sat.python.cp_model", "ortools")

    def __init__(self, num_workers: int | None = None, scale: int = 1000):
        super().__init__()
        if num_workers is None:
            num_workers = max(1, min(8, os.cpu_count() or 1))
        if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
            raise ValueError(f"cpsat: num_workers must be an integer >= 1, got {num_workers!r}")
        self.num_workers = num_workers
        self.scale = scale

    def solve(self, problem, *, time_limit_s, seed=None):
        time_limit_s = check_time_limit(time_limit_s)
        seed = check_seed(seed)
        if problem.num_variables == 0:
            return empty_result(self.name)
        cp_model = lazy_import("ortools.sat.python.cp_model", "ortools")
        t0 = time.perf_counter()
        m = cp_model.CpModel()
        A = problem.num_variables
        x = [m.new_bool_var(f"q{a}") for a in range(A)]
        for i in range(problem.num_agvs):
            m.add_exactly_one(x[int(problem.agv_ptr[i]) : int(problem.agv_ptr[i + 1])])
        for k in range(len(problem.res_ptr) - 1):
            m.add_at_most_one(
                [x[int(a)] for a in problem.res_cand[problem.res_ptr[k] : problem.res_ptr[k + 1]]]
            )
        w = np.round(problem.weights * self.scale).astype(np.int64)
        m.maximize(sum(int(w[a]) * x[a] for a in range(A) if w[a]))
        for a in problem.hold_choice():
            m.add_hint(x[int(a)], True)
        solver = cp_model.CpSolver()
        solver.parameters.max_time_in_seconds = time_limit_s
        solver.parameters.num_workers = self.num_workers
        if seed is not None:
            solver.parameters.random_seed = seed % (2**31 - 1)
        t1 = time.perf_counter()
        st = solver.solve(m)
        t_solve = time.perf_counter() - t1
        if st not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            raise BackendError(f"cpsat: no solution (status {solver.status_name(st)})")
        vals = np.array([solver.value(v) for v in x])
        return _result(self.name, problem, vals, solver.status_name(st).lower(),
                       st == cp_model.OPTIMAL, t_solve, t0,
                       {"num_workers": self.num_workers})


class GurobiBackend(Backend):
    """Gurobi on the ILP. The pip licence is size-limited (2000 variables or 2000
    constraints); a larger problem raises :class:`BackendLicenceError`, so the planner falls
    back to its backup backend."""

    requires = ("gurobipy", "gurobipy")

    def __init__(self, threads: int = 1):
        super().__init__()
        self.threads = threads
        self._env = None

    def availability(self):
        base = super().availability()
        if not base:
            return base
        try:
            self._get_env()
        except BackendUnavailable as exc:
            from .base import Availability

            return Availability(False, str(exc))
        from .base import Availability

        return Availability(True, "size-limited licence" if self._limited() else "")

    def _limited(self) -> bool:
        gp = lazy_import("gurobipy", "gurobipy")
        try:
            return "restricted" in str(gp.gurobi.version()).lower()
        except Exception:  # noqa: BLE001 - version() details vary; only a hint
            return False

    def _get_env(self):
        if self._env is None:
            gp = lazy_import("gurobipy", "gurobipy")
            try:
                env = gp.Env(empty=True)
                env.setParam("OutputFlag", 0)
                env.start()
            except gp.GurobiError as exc:
                raise BackendUnavailable(f"gurobi: no licence ({exc})") from None
            self._env = env
        return self._env

    def solve(self, problem, *, time_limit_s, seed=None):
        time_limit_s = check_time_limit(time_limit_s)
        seed = check_seed(seed)
        if problem.num_variables == 0:
            return empty_result(self.name)
        gp = lazy_import("gurobipy", "gurobipy")
        t0 = time.perf_counter()
        ilp = problem.ilp()
        env = self._get_env()
        try:
            m = gp.Model(env=env)
            m.Params.TimeLimit = time_limit_s
            m.Params.Threads = self.threads
            if seed is not None:
                m.Params.Seed = seed % 2_000_000_000
            x = m.addMVar(problem.num_variables, vtype=gp.GRB.BINARY)
            m.addConstr(ilp.a_eq @ x == 1)
            if ilp.a_ub.shape[0]:
                m.addConstr(ilp.a_ub @ x <= 1)
            m.setObjective(ilp.c @ x, gp.GRB.MAXIMIZE)
            x.Start = _warm_start_ok(problem)
            t1 = time.perf_counter()
            m.optimize()
            t_solve = time.perf_counter() - t1
        except gp.GurobiError as exc:
            if getattr(exc, "errno", None) == 10010:
                raise BackendLicenceError(
                    f"gurobi: problem of {problem.num_variables} variables and "
                    f"{ilp.a_eq.shape[0] + ilp.a_ub.shape[0]} constraints is beyond the "
                    "size-limited licence (2000 variables / 2000 constraints; GurobiError "
                    "10010); install a full licence or use 'highs'/'cpsat'"
                ) from None
            raise BackendError(f"gurobi: {exc}") from None
        if m.SolCount == 0:
            raise BackendError(f"gurobi: no solution (status {m.Status})")
        status = {gp.GRB.OPTIMAL: "optimal", gp.GRB.TIME_LIMIT: "time_limit"}.get(
            m.Status, str(m.Status)
        )
        return _result(self.name, problem, x.X, status, m.Status == gp.GRB.OPTIMAL, t_solve, t0,
                       {"mip_gap": float(m.MIPGap) if m.IsMIP else 0.0})
