"""Decomposition: solve each conflict component on its own and merge (DESIGN.md §2, issue 7).

AGVs that cannot interact within the horizon are in different components of the conflict
graph. Energy and objective add over components and no constraint crosses them, so for an
exact backend the merged plan is as good as the monolithic optimum. Components are grouped
into batches of similar total size and solved across worker processes when the problem is
big enough to pay for it.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from .base import Backend, SolveResult, check_seed, check_time_limit, empty_result


def _solve_batch(args):
    """Worker: solve the sub-problems of one batch; returns local choices (picklable)."""
    name, options, subs, time_limit_s, seed = args
    from .registry import get_backend

    backend = get_backend(name, **options)
    out = []
    for k, sub in enumerate(subs):
        res = backend.solve(sub, time_limit_s=time_limit_s,
                            seed=None if seed is None else (seed + k) % 2**32)
        out.append((res.choice, res.optimal, res.feasible, res.status))
    return out


class DecomposingBackend(Backend):
    """Wraps a registered backend: components solved separately, in parallel when large.

    Args:
        inner: registry name of the backend that solves each component.
        workers: worker processes (default: CPU count); 1 solves in this process.
        parallel_min_variables: below this many variables everything runs in-process.
        inner_options: options for the inner backend.
        one_call_per_component: one solver call per component instead of a few batches
            (slower; for checking that batching changes nothing).
    """

    def __init__(self, inner: str = "highs", workers: int | None = None,
                 parallel_min_variables: int = 20000, inner_options: dict | None = None,
                 one_call_per_component: bool = False):
        super().__init__()
        from .registry import get_backend

        self.inner_name = inner
        self.inner_options = dict(inner_options or {})
        self.inner = get_backend(inner, **self.inner_options)
        self.name = f"{inner}+split"
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.parallel_min_variables = parallel_min_variables
        self.one_call_per_component = one_call_per_component
        self._pool: ProcessPoolExecutor | None = None

    def availability(self):
        return self.inner.availability()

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
        # An AGV that conflicts with nobody takes its best candidate: exact, no solver call.
        all_comps = problem.component_agvs()
        single = [c for c in all_comps if len(c) == 1]
        for c in single:
            i = int(c[0])
            lo, hi = problem.agv_ptr[i], problem.agv_ptr[i + 1]
            choice[i] = lo + int(np.argmax(problem.weights[lo:hi]))
        comps = [c for c in all_comps if len(c) > 1]
        if not comps:
            t = time.perf_counter() - t0
            return SolveResult(self.name, choice, problem.objective(choice),
                               -problem.objective(choice), problem.is_feasible(choice), True,
                               "free", {"solve": t, "postprocess": 0.0, "total": t},
                               info={"components": len(all_comps), "solved": 0,
                                     "largest_component_variables": 0, "parallel": False})
        sizes = np.array([int(problem.agv_ptr[c + 1].sum() - problem.agv_ptr[c].sum())
                          for c in comps])
        parallel = self.workers > 1 and problem.num_variables >= self.parallel_min_variables
        # Components are grouped into batches (one solver call each: a union of components
        # is still exact) of similar size, longest first into the lightest batch.
        n_batches = (self.workers * 2 if parallel else 1) if not self.one_call_per_component \
            else len(comps)
        groups: list[list[int]] = [[] for _ in range(min(n_batches, len(comps)))]
        load = np.zeros(len(groups))
        for k in np.argsort(-sizes, kind="stable"):
            b = int(np.argmin(load))
            groups[b].append(int(k))
            load[b] += sizes[k]
        subs = [problem.restrict(np.concatenate([comps[k] for k in g])) for g in groups]
        optimal, feasible = True, True
        statuses: dict[str, int] = {}
        if parallel:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(self.workers)
            jobs = [(self.inner_name, self.inner_options, [s], time_limit_s,
                     None if seed is None else (seed + k) % 2**32) for k, s in enumerate(subs)]
            results = [r[0] for r in self._pool.map(_solve_batch, jobs)]
        else:
            results = []
            for k, sub in enumerate(subs):
                r = self.inner.solve(sub, time_limit_s=time_limit_s,
                                     seed=None if seed is None else (seed + k) % 2**32)
                results.append((r.choice, r.optimal, r.feasible, r.status))
        for group, sub, (local_choice, opt, feas, status) in zip(groups, subs, results):
            glob_agv = np.concatenate([comps[k] for k in group])  # sub's AGVs, in its order
            choice[glob_agv[sub.cand_agv[local_choice]]] = sub.global_index[local_choice]
            optimal = optimal and bool(opt)
            feasible = feasible and bool(feas)
            statuses[status] = statuses.get(status, 0) + 1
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
            info={"components": len(all_comps), "solved": len(comps),
                  "solver_calls": len(subs),
                  "largest_component_variables": int(sizes.max()), "parallel": parallel},
        )
