"""``tabu``: multistart tabu search on the QUBO with dwave-samplers' ``TabuSampler``.

The first read starts from everyone holding (feasible), the others from random states (single
flips out of a one-hot state cost λ1, so random starts explore more). Each read is bounded by
``num_restarts`` (deterministic for a seed) and, as a safety net, by a per-read timeout that
shares the solve's time limit out over the reads still to run.
"""

from __future__ import annotations

import time

import numpy as np

from .base import QuboBackend, bqm_to_matrix, check_int, check_seed, lazy_import


class TabuBackend(QuboBackend):
    """Args:
        num_reads: tabu runs per solve.
        num_restarts: restarts per run (dwave-samplers' ``num_restarts``).
        tenure: tabu tenure (None: dwave-samplers' default, min(20, A/4)).
        reads_per_call: reads per sampler call; the time limit is checked between calls.
    """

    requires = ("dwave.samplers", "dwave-samplers")

    def __init__(self, num_reads: int = 8, num_restarts: int = 5, tenure: int | None = None,
                 reads_per_call: int = 4):
        super().__init__()
        for key, val in (("num_reads", num_reads), ("reads_per_call", reads_per_call)):
            check_int("tabu", key, val)
        check_int("tabu", "num_restarts", num_restarts, minimum=0)
        check_int("tabu", "tenure", tenure, optional=True)
        self.num_reads = num_reads
        self.num_restarts = num_restarts
        self.tenure = tenure
        self.reads_per_call = reads_per_call

    def sample(self, problem, *, time_limit_s, seed):
        samplers = lazy_import("dwave.samplers", "dwave-samplers")
        sampler = samplers.TabuSampler()
        bqm = problem.bqm()
        A = problem.num_variables
        rng = np.random.default_rng(check_seed(seed))
        hold = np.zeros((1, A), dtype=np.int8)
        hold[0, problem.hold_choice()] = 1
        t_end = time.perf_counter() + time_limit_s
        rows, done, timeouts = [], 0, []
        while done < self.num_reads:
            n = min(self.reads_per_call, self.num_reads - done)
            left_ms = max(1, int(1000 * (t_end - time.perf_counter()) / n))
            timeouts.append(left_ms)
            init = np.vstack([hold, rng.integers(0, 2, size=(n - 1, A), dtype=np.int8)]) if (
                done == 0) else rng.integers(0, 2, size=(n, A), dtype=np.int8)
            kwargs = {} if self.tenure is None else {"tenure": self.tenure}
            ss = sampler.sample(
                bqm,
                initial_states=(init, list(range(A))),
                initial_states_generator="none",
                num_reads=n,
                num_restarts=self.num_restarts,
                timeout=left_ms,
                seed=int(rng.integers(2**32 - 1)),
                **kwargs,
            )
            rows.append(bqm_to_matrix(ss, problem))
            done += n
            if time.perf_counter() >= t_end:
                break
        return np.concatenate(rows), {
            "num_reads": done,
            "num_restarts": self.num_restarts,
            "timeout_ms_per_read": min(timeouts),
            "stopped_by_time": done < self.num_reads,
        }
