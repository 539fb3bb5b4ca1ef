"""``greedy``: no optimisation, always feasible: everyone holds, then each AGV in priority
order takes the largest advance that conflicts with nobody (the post-processing repair used as
a backend). A fast backup and a lower bound for the others."""

from __future__ import annotations

import time

import numpy as np

from ..core.repair import greedy_repair
from .base import Backend, SolveResult, check_seed, check_time_limit, empty_result


class GreedyBackend(Backend):
    def solve(self, problem, *, time_limit_s, seed=None):
        check_time_limit(time_limit_s)
        check_seed(seed)
        if problem.num_variables == 0:
            return empty_result(self.name)
        t0 = time.perf_counter()
        choice = greedy_repair(problem, problem.hold_choice(), np.arange(problem.num_agvs), None)
        t = time.perf_counter() - t0
        return SolveResult(self.name, choice, problem.objective(choice), problem.energy(choice),
                           problem.is_feasible(choice), None, "greedy",
                           {"solve": t, "postprocess": 0.0, "total": t})
