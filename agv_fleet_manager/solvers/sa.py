"""``sa``: simulated annealing on the QUBO with dwave-samplers (dwave-neal's
SimulatedAnnealingSampler is the same class, deprecated there)."""

from __future__ import annotations

import time

import numpy as np

from .base import QuboBackend, bqm_to_matrix, check_int, check_seed, lazy_import


class SimulatedAnnealingBackend(QuboBackend):
    """Many short anneals; reads run in batches until ``num_reads`` or the time limit.

    Defaults (64 reads x 20 sweeps) were tuned with ``benchmarks/latency.py --sa-grid`` on the
    paper plant: the optimum in every one of 334 cycles at about 7 ms per solve.

    Args:
        num_reads: anneals per solve.
        num_sweeps: sweeps per anneal.
        batch: reads per sampler call at most (the time limit is checked between calls;
            near the limit a call takes fewer, see :meth:`sample`).
        beta_schedule_type: "geometric" or "linear" (dwave-samplers).
    """

    requires = ("dwave.samplers", "dwave-samplers")

    def __init__(self, num_reads: int = 64, num_sweeps: int = 20, batch: int = 64,
                 beta_schedule_type: str = "geometric"):
        super().__init__()
        for key, val in (("num_reads", num_reads), ("num_sweeps", num_sweeps), ("batch", batch)):
            check_int("sa", key, val)
        if beta_schedule_type not in ("geometric", "linear"):
            raise ValueError(
                f"sa: beta_schedule_type must be 'geometric' or 'linear', got "
                f"{beta_schedule_type!r}"
            )
        self.num_reads = num_reads
        self.num_sweeps = num_sweeps
        self.batch = batch
        self.beta_schedule_type = beta_schedule_type

    #: estimated work (reads x sweeps x (variables + 2 x interactions)) above which the
    #: first sampler call is a short probe that measures the time per read
    PROBE_WORK = 5e7

    def sample(self, problem, *, time_limit_s, seed):
        """Reads in batches until ``num_reads`` or the time limit, which counts from the
        start (building the BQM included). On a large problem the first call is a probe of
        a few reads; each later call takes only as many reads as fit in the time left, so
        a solve overruns its limit by at most about one read."""
        samplers = lazy_import("dwave.samplers", "dwave-samplers")
        t_end = time.perf_counter() + time_limit_s
        sampler = samplers.SimulatedAnnealingSampler()
        bqm = problem.bqm()
        rng = np.random.default_rng(check_seed(seed))
        rows = []
        done = 0
        per_read = None
        work = self.num_reads * self.num_sweeps * (bqm.num_variables + 2 * bqm.num_interactions)
        while done < self.num_reads:
            n = min(self.batch, self.num_reads - done)
            if per_read is not None:
                fit = int((t_end - time.perf_counter()) / per_read) if per_read > 0 else n
                if fit < 1:
                    break
                n = min(n, fit)
            elif work > self.PROBE_WORK:
                n = min(n, max(1, self.batch // 16))
            t = time.perf_counter()
            ss = sampler.sample(
                bqm,
                num_reads=n,
                num_sweeps=self.num_sweeps,
                beta_schedule_type=self.beta_schedule_type,
                seed=int(rng.integers(2**31 - 1)),
            )
            per_read = (time.perf_counter() - t) / n
            rows.append(bqm_to_matrix(ss, problem))
            done += n
            if time.perf_counter() >= t_end:
                break
        return np.concatenate(rows), {"num_reads": done, "num_sweeps": self.num_sweeps,
                                      "stopped_by_time": done < self.num_reads}
