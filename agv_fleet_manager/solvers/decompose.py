"""Decomposition: solve each conflict component on its own and merge (DESIGN.md §2, issue 7).

AGVs that cannot interact within the horizon are in different components of the conflict
graph. Energy and objective add over components and no constraint crosses them, so for an
exact backend the merged plan is as good as the monolithic optimum.

:class:`DecomposingBackend` is a composite in dimod's sense (``dimod/core/composite.py``): it
is given the child backend that solves each component and forwards to it; it does not look
backends up by name (the registry builds ``NAME+split`` by building ``NAME`` and wrapping it).

With an exact child backend (HiGHS, CP-SAT, Gurobi, ExactSolver), small components are solved
first by an exact frontier dynamic programme in numpy, all at once (:mod:`.frontier`): one
ILP model per component is mostly overhead at that size. The components it gives up on (too
many states) and those above ``dp_max_agvs`` go to the child backend, grouped into batches of
similar total size and solved across worker processes when they are big enough to pay for it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from .base import Backend, SolveResult, check_int, check_seed, check_time_limit, empty_result
from .frontier import solve_components

#: child backends (by name) that prove optimality: for them the frontier DP gives the same
#: optimum
EXACT_INNER = frozenset({"highs", "cpsat", "gurobi", "exact"})


def _solve_batch(args):
    """Worker: solve the sub-problems of one batch; returns local choices (picklable).

    ``child`` is the pickled child backend, or a picklable factory that builds one."""
    child, subs, time_limit_s, seed = args
    backend = child if isinstance(child, Backend) else child()
    out = []
    for k, sub in enumerate(subs):
        res = backend.solve(sub, time_limit_s=time_limit_s,
                            seed=None if seed is None else (seed + k) % 2**32)
        out.append((res.choice, res.optimal, res.feasible, res.status))
    return out


def _share(t_end: float, parts: float) -> float:
    """Seconds for one of ``parts`` equal shares of the time left until ``t_end`` (at least
    a millisecond: every batch still gets a solver call, which returns its best so far)."""
    return max(1e-3, (t_end - time.perf_counter()) / max(parts, 1.0))


class DecomposingBackend(Backend):
    """Wraps a child backend: components solved separately, in parallel when large; with an
    exact child backend, small components by the frontier DP first.

    Args:
        child: the backend instance that solves each component (in this process).
        workers: worker processes (default: CPU count); 1 solves in this process.
        parallel_min_variables: below this many variables everything runs in-process.
        one_call_per_component: one solver call per component instead of a few batches
            (slower; for checking that batching changes nothing).
        dp_max_states: states per component at which the frontier DP gives a component up
            to the child backend; 0 turns the DP off. Default: 2048 for an exact child
            backend (``child.name`` in :data:`EXACT_INNER`), 0 otherwise (a sampler is then
            measured as such).
        dp_max_agvs: larger components skip the DP.
        child_factory: a picklable callable without arguments that builds a new backend
            equal to ``child``, called in each worker process (the registry passes one that
            builds it by name: a backend that has solved may hold an unpicklable solver
            handle). Default: ``child`` itself is pickled to the workers.

    Raises:
        TypeError: ``child`` is not a :class:`~.base.Backend`.
        ValueError: a ``dp_*`` option out of range.
    """

    def __init__(self, child: Backend, workers: int | None = None,
                 parallel_min_variables: int = 20000, one_call_per_component: bool = False,
                 dp_max_states: int | None = None, dp_max_agvs: int = 128,
                 child_factory: Callable[[], Backend] | None = None):
        super().__init__()
        if not isinstance(child, Backend):
            raise TypeError(f"DecomposingBackend: child must be a Backend instance (e.g. "
                            f"get_backend('highs')), got {child!r}")
        self.child = child
        self.child_factory = child_factory
        self.name = f"{child.name}+split"
        if dp_max_states is None:
            dp_max_states = 2048 if child.name in EXACT_INNER else 0
        check_int(self.name, "dp_max_states", dp_max_states, minimum=0)
        check_int(self.name, "dp_max_agvs", dp_max_agvs, minimum=2)
        self.dp_max_states = int(dp_max_states)
        self.dp_max_agvs = int(dp_max_agvs)
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.parallel_min_variables = parallel_min_variables
        self.one_call_per_component = one_call_per_component
        self._pool: ProcessPoolExecutor | None = None

    def availability(self):
        return self.child.availability()

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def solve(self, problem, *, time_limit_s, seed=None):
        time_limit_s = check_time_limit(time_limit_s)
        seed = check_seed(seed)
        if problem.num_variables == 0:
            return empty_result(self.name)
        t0 = time.perf_counter()
        choice = np.empty(problem.num_agvs, dtype=np.int64)
        comps, all_comps = _take_lone_agvs(problem, choice)
        n_dp = 0
        if comps and self.dp_max_states:
            dp_choice, rest = solve_components(problem, comps, self.dp_max_states,
                                               self.dp_max_agvs)
            solved = dp_choice >= 0
            choice[solved] = dp_choice[solved]
            n_dp = len(comps) - len(rest)
            comps = [comps[k] for k in rest]
        if not comps:
            t = time.perf_counter() - t0
            return SolveResult(self.name, choice, problem.objective(choice),
                               -problem.objective(choice), problem.is_feasible(choice), True,
                               f"dp:{n_dp}" if n_dp else "free",
                               {"solve": t, "postprocess": 0.0, "total": t},
                               info={"components": all_comps, "solved": n_dp, "dp": n_dp,
                                     "solver_calls": 0, "largest_component_variables": 0,
                                     "parallel": False})
        ptr = problem.agv_ptr
        sizes = np.array([int(ptr[c + 1].sum() - ptr[c].sum()) for c in comps])
        parallel = self.workers > 1 and int(sizes.sum()) >= self.parallel_min_variables
        n_batches = (self.workers * 2 if parallel else 1) if not self.one_call_per_component \
            else len(comps)
        groups = _batches(sizes, n_batches)
        subs = [problem.restrict(np.concatenate([comps[k] for k in g])) for g in groups]
        results = self._solve_subs(subs, parallel, t0 + time_limit_s, seed)
        optimal, feasible, statuses = _merge(choice, comps, groups, subs, results)
        if n_dp:
            statuses["dp"] = n_dp
        t = time.perf_counter() - t0
        return SolveResult(
            backend=self.name,
            choice=choice,
            objective=problem.objective(choice),
            energy=-problem.objective(choice),
            feasible=feasible and problem.is_feasible(choice),
            optimal=optimal,
            status=",".join(f"{k}:{v}" for k, v in sorted(statuses.items())),
            timing_s={"solve": t, "postprocess": 0.0, "total": t},
            info={"components": all_comps, "solved": len(comps) + n_dp, "dp": n_dp,
                  "solver_calls": len(subs),
                  "largest_component_variables": int(sizes.max()), "parallel": parallel},
        )

    def _solve_subs(self, subs, parallel: bool, t_end: float, seed) -> list[tuple]:
        """``(choice, optimal, feasible, status)`` of each sub-problem by the child backend.

        The time limit is for the whole solve: each batch gets its share of what is left
        until ``t_end`` (a worker runs len(subs) / workers batches one after another)."""
        if parallel:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(self.workers)
            share = _share(t_end, len(subs) / self.workers)
            child = self.child_factory if self.child_factory is not None else self.child
            jobs = [(child, [s], share, None if seed is None else (seed + k) % 2**32)
                    for k, s in enumerate(subs)]
            return [r[0] for r in self._pool.map(_solve_batch, jobs)]
        results = []
        for k, sub in enumerate(subs):
            r = self.child.solve(sub, time_limit_s=_share(t_end, len(subs) - k),
                                 seed=None if seed is None else (seed + k) % 2**32)
            results.append((r.choice, r.optimal, r.feasible, r.status))
        return results


def _take_lone_agvs(problem, choice: np.ndarray) -> tuple[list[np.ndarray], int]:
    """An AGV that conflicts with nobody takes its best candidate (the first maximum, as
    np.argmax), written into ``choice``: exact, no solver call.

    Returns:
        ``(comps, all_comps)``: AGVs of each component of two or more, and the number of
        components.
    """
    ptr = problem.agv_ptr
    labels = problem.components
    csize = np.bincount(labels)
    lone = np.flatnonzero(csize[labels] == 1)
    if len(lone):
        best = np.maximum.reduceat(problem.weights, ptr[:-1])
        top = np.flatnonzero(problem.weights == best[problem.cand_agv])
        agv_top, first = np.unique(problem.cand_agv[top], return_index=True)
        choice[agv_top] = top[first]
    comps = [c for c in problem.component_agvs() if len(c) > 1] if len(lone) < len(
        labels) else []
    return comps, len(csize)


def _batches(sizes: np.ndarray, n_batches: int) -> list[list[int]]:
    """Components grouped into batches (one solver call each: a union of components is
    still exact) of similar size, longest first into the lightest batch."""
    groups: list[list[int]] = [[] for _ in range(min(n_batches, len(sizes)))]
    load = np.zeros(len(groups))
    for k in np.argsort(-sizes, kind="stable"):
        b = int(np.argmin(load))
        groups[b].append(int(k))
        load[b] += sizes[k]
    return groups


def _merge(choice: np.ndarray, comps, groups, subs, results) -> tuple[bool, bool, dict]:
    """Write each batch's local choice into ``choice``; ``(optimal, feasible, statuses)``
    over the batches (statuses: solver status → batches)."""
    optimal, feasible = True, True
    statuses: dict[str, int] = {}
    for group, sub, (local_choice, opt, feas, status) in zip(groups, subs, results):
        glob_agv = np.concatenate([comps[k] for k in group])  # sub's AGVs, in its order
        choice[glob_agv[sub.cand_agv[local_choice]]] = sub.global_index[local_choice]
        optimal = optimal and bool(opt)
        feasible = feasible and bool(feas)
        statuses[status] = statuses.get(status, 0) + 1
    return optimal, feasible, statuses
