"""``hybrid``: decomposition for problems larger than a QPU, with dwave-hybrid (the paper used
qbsolv, which is retired).

Workflow (sequential, so a seed fixes the result)::

    LoopUntilNoImprovement(decomposer | subproblem sampler | SplatComposer)

starting from everyone holding. The decomposer picks a subproblem (the other variables fixed
at their current values and folded into its linear biases), the subproblem sampler solves it,
and the best subsample is written back. The current values are offered as one more
subsample, so an iteration never makes the state worse. The loop stops after ``convergence``
iterations without improvement, at ``max_iter``, or at the time limit.

Decomposers (``decomposer=``):

* ``"agv"`` (default): whole AGVs — all candidates of an AGV together — grown breadth-first
  over the AGV conflict graph from a random AGV (seeded) until ``subproblem_size`` variables.
  A subproblem never splits a one-hot group, and its boundary moves every iteration.
* ``"energy"``: dwave-hybrid's ``EnergyImpactDecomposer`` (bfs traversal, rolling). It cuts
  through one-hot groups and always splits the problem the same way, so an optimum that needs
  a change on both sides of a cut is out of reach (seen on 48-variable instances).

Subproblem samplers: ``"sa"`` (dwave-samplers simulated annealing, seeded per iteration),
``"tabu"`` (dwave-samplers tabu) or ``"qpu"`` (:class:`~.qpu.QpuBackend`, real or mock, with
its embedding cache; give its options as ``qpu_options``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from .base import QuboBackend, check_seed, lazy_import


def _agv_decomposer_class(hybrid):
    """A dwave-hybrid Runnable choosing subproblems made of whole AGVs (see module doc)."""

    class AgvGroupDecomposer(hybrid.traits.ProblemDecomposer, hybrid.traits.SISO,
                             hybrid.Runnable):
        def __init__(self, problem, size, rng, **runopts):
            super().__init__(**runopts)
            self.size = size
            self.rng = rng
            ptr = problem.agv_ptr
            self.groups = [list(range(int(ptr[i]), int(ptr[i + 1])))
                           for i in range(problem.num_agvs)]
            n = problem.num_agvs
            self.nbrs = [set() for _ in range(n)]
            if len(problem.conflicts):
                ag = problem.cand_agv[problem.conflicts]
                for a, b in np.unique(ag, axis=0):
                    self.nbrs[a].add(int(b))
                    self.nbrs[b].add(int(a))
            self.nbrs = [sorted(x) for x in self.nbrs]

        def next(self, state, **runopts):
            n = len(self.groups)
            chosen, total, seen = [], 0, np.zeros(n, bool)
            order = self.rng.permutation(n)
            k = 0
            while total < self.size and k < n:
                start = int(order[k])
                k += 1
                if seen[start]:
                    continue
                queue = [start]
                seen[start] = True
                while queue and total < self.size:
                    i = queue.pop(0)
                    if total and total + len(self.groups[i]) > self.size:
                        continue
                    chosen.append(i)
                    total += len(self.groups[i])
                    nb = [j for j in self.nbrs[i] if not seen[j]]
                    for j in self.rng.permutation(nb) if nb else ():
                        seen[int(j)] = True
                        queue.append(int(j))
            variables = [v for i in chosen for v in self.groups[i]]
            sub = hybrid.utils.bqm_induced_by(state.problem, variables,
                                              state.samples.first.sample)
            return state.updated(subproblem=sub)

    return AgvGroupDecomposer


def _subsampler_class(hybrid):
    """A dwave-hybrid Runnable that samples ``state.subproblem`` with a seeded sampler."""

    class SeededSubproblemSampler(hybrid.traits.SubproblemSampler, hybrid.traits.SISO,
                                  hybrid.Runnable):
        def __init__(self, sample_fn, **runopts):
            super().__init__(**runopts)
            self.sample_fn = sample_fn
            self.calls = 0

        def next(self, state, **runopts):
            import dimod

            self.calls += 1
            bqm = state.subproblem
            ss = self.sample_fn(bqm)
            # Keep the current values as a candidate: SplatComposer takes the best subsample.
            now = state.samples.first.sample
            current = dimod.SampleSet.from_samples_bqm({v: now[v] for v in bqm.variables}, bqm)
            ss = dimod.concatenate([ss.change_vartype(bqm.vartype), current])
            # SplatComposer pairs samples and subsamples row by row: hand it only the best.
            return state.updated(subsamples=ss.truncate(1, sorted_by="energy"))

    return SeededSubproblemSampler


class HybridBackend(QuboBackend):
    """Args:
        subproblem_size: variables per subproblem (fit the QPU's embeddable size for "qpu").
        subsampler: "sa", "tabu" or "qpu".
        num_reads: subproblem samples per iteration.
        num_sweeps: SA sweeps per subproblem read.
        max_iter: iteration cap (None: no cap besides convergence and time).
        convergence: iterations without improvement before stopping (None:
            2·ceil(A / subproblem_size) + 2, two passes' worth).
        decomposer: "agv" or "energy" (see the module docstring).
        qpu_options: options for :class:`~.qpu.QpuBackend` when ``subsampler="qpu"``
            (e.g. ``{"mock": True, "topology": "pegasus", "topology_shape": [6]}``).
    """

    requires = ("hybrid", "dwave-hybrid")

    def __init__(self, subproblem_size: int = 40, subsampler: str = "sa", num_reads: int = 16,
                 num_sweeps: int = 300, max_iter: int | None = None,
                 convergence: int | None = None, decomposer: str = "agv",
                 qpu_options: dict | None = None):
        super().__init__()
        if decomposer not in ("agv", "energy"):
            raise ValueError(f"hybrid: decomposer must be 'agv' or 'energy', got {decomposer!r}")
        self.decomposer = decomposer
        for key, val in (("subproblem_size", subproblem_size), ("num_reads", num_reads),
                         ("num_sweeps", num_sweeps)):
            if isinstance(val, bool) or not isinstance(val, int) or val < 1:
                raise ValueError(f"hybrid: {key} must be an integer >= 1, got {val!r}")
        for key, val in (("max_iter", max_iter), ("convergence", convergence)):
            if val is not None and (isinstance(val, bool) or not isinstance(val, int) or val < 1):
                raise ValueError(f"hybrid: {key} must be None or an integer >= 1, got {val!r}")
        if subsampler not in ("sa", "tabu", "qpu"):
            raise ValueError(f"hybrid: subsampler must be 'sa', 'tabu' or 'qpu', got "
                             f"{subsampler!r}")
        if qpu_options is not None and subsampler != "qpu":
            raise ValueError("hybrid: qpu_options only apply with subsampler='qpu'")
        self.subproblem_size = subproblem_size
        self.subsampler = subsampler
        self.num_reads = num_reads
        self.num_sweeps = num_sweeps
        self.max_iter = max_iter
        self.convergence = convergence
        self._qpu = None
        if subsampler == "qpu":
            from .qpu import QpuBackend

            self._qpu = QpuBackend(**{"num_reads": num_reads, **(qpu_options or {})})
            self._qpu.name = "qpu"

    def availability(self):
        base = super().availability()
        if base and self._qpu is not None:
            return self._qpu.availability()
        return base

    def _sample_fn(self, rng, deadline):
        if self.subsampler == "qpu":
            qpu = self._qpu

            def fn(bqm):
                ss, info = qpu.sample_bqm(bqm, num_reads=self.num_reads,
                                          seed=int(rng.integers(2**31 - 1)),
                                          deadline=deadline)
                self._qpu_info = info
                return ss

            return fn
        samplers = lazy_import("dwave.samplers", "dwave-samplers")
        if self.subsampler == "tabu":
            tabu = samplers.TabuSampler()

            def fn(bqm):
                left_ms = max(1, int(1000 * (deadline - time.perf_counter()) / self.num_reads))
                return tabu.sample(bqm, num_reads=self.num_reads, num_restarts=2,
                                   timeout=left_ms, seed=int(rng.integers(2**32 - 1)))

            return fn
        sa = samplers.SimulatedAnnealingSampler()

        def fn(bqm):
            return sa.sample(bqm, num_reads=self.num_reads, num_sweeps=self.num_sweeps,
                             seed=int(rng.integers(2**31 - 1)))

        return fn

    def sample(self, problem, *, time_limit_s, seed):
        hybrid = lazy_import("hybrid", "dwave-hybrid")
        deadline = time.perf_counter() + time_limit_s
        rng = np.random.default_rng(check_seed(seed))
        bqm = problem.bqm()
        A = problem.num_variables
        hold = np.zeros(A, dtype=np.int8)
        hold[problem.hold_choice()] = 1
        sub = _subsampler_class(hybrid)(self._sample_fn(rng, deadline))
        size = min(self.subproblem_size, A)
        convergence = self.convergence or 2 * math.ceil(A / size) + 2
        if self.decomposer == "agv":
            dec = _agv_decomposer_class(hybrid)(problem, size, rng)
        else:
            dec = hybrid.EnergyImpactDecomposer(size=size, rolling=True, rolling_history=1.0,
                                                traversal="bfs")
        iteration = dec | sub | hybrid.SplatComposer()
        loop_kw = {"convergence": convergence,
                   "max_time": max(0.0, deadline - time.perf_counter())}
        if self.max_iter is not None:
            loop_kw["max_iter"] = self.max_iter
        workflow = hybrid.LoopUntilNoImprovement(iteration, **loop_kw)
        init = hybrid.State.from_sample({a: int(hold[a]) for a in range(A)}, bqm)
        final = workflow.run(init).result()
        best = final.samples.first.sample
        X = np.array([[best[a] for a in range(A)]], dtype=np.int8)
        info = {
            "iterations": sub.calls,
            "subproblem_size": size,
            "subsampler": self.subsampler,
            "decomposer": self.decomposer,
            "convergence": convergence,
            "stopped_by_time": time.perf_counter() >= deadline,
        }
        if self._qpu is not None and hasattr(self, "_qpu_info"):
            q = self._qpu_info
            info.update({"embeddings_computed": q["embeddings_computed"],
                         "max_chain_length": q["max_chain_length"],
                         "chain_break_rate_last": q["chain_break_rate"]})
        return X, info
