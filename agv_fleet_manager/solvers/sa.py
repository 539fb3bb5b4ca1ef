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
        batch: reads per sampler call (the time limit is checked between calls).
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

    def sample(self, problem, *, time_limit_s, seed):
        """Reads in batches until ``num_reads`` or the time limit, which counts from the
        start (building the BQM included); at least one batch runs."""
        samplers = lazy_import("dwave.samplers", "dwave-samplers")
        t_end = time.perf_counter() + time_limit_s
        sampler = samplers.SimulatedAnnealingSampler()
        bqm = problem.bqm()
        rng = np.random.default_rng(check_seed(seed))
        rows = []
        done = 0
        while done < self.num_reads:
            n = min(self.batch, self.num_reads - done)
            ss = sampler.sample(
                bqm,
                num_reads=n,
                num_sweeps=self.num_sweeps,
                beta_schedule_type=self.beta_schedule_type,
                seed=int(rng.integers(2**31 - 1)),
            )
            rows.append(bqm_to_matrix(ss, problem))
            done += n
            if time.perf_counter() >= t_end:
                break
        return np.concatenate(rows), {"num_reads": done, "num_sweeps": self.num_sweeps,
                                      "stopped_by_time": done < self.num_reads}
