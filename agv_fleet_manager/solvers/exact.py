"""``exact``: brute force on the QUBO with dimod's ExactSolver, one conflict component at a
time (energy adds over components and no term crosses them). For tests and tiny problems."""

from __future__ import annotations

import numpy as np

from .base import ProblemTooLargeError, QuboBackend, lazy_import


class ExactBackend(QuboBackend):
    requires = ("dimod", "dimod")

    def __init__(self, max_variables: int = 20):
        super().__init__()
        if isinstance(max_variables, bool) or not isinstance(max_variables, int) or not (
            1 <= max_variables <= 24
        ):
            raise ValueError(f"max_variables must be an int in 1..24, got {max_variables!r}")
        #: largest component (variables) enumerated: 2^max_variables states
        self.max_variables = max_variables

    def sample(self, problem, *, time_limit_s, seed):
        dimod = lazy_import("dimod", "dimod")
        comp_of_var = problem.components[problem.cand_agv]
        sizes = np.bincount(comp_of_var)
        if sizes.max() > self.max_variables:
            raise ProblemTooLargeError(
                f"exact: a conflict component has {int(sizes.max())} variables; ExactSolver "
                f"enumerates at most {self.max_variables} (2^{self.max_variables} states). "
                "Use 'highs', 'cpsat' or 'sa' for this problem"
            )
        bqm = problem.bqm()
        x = np.zeros(problem.num_variables, dtype=np.int8)
        for c in range(len(sizes)):
            idx = np.flatnonzero(comp_of_var == c)
            keep = set(idx.tolist())
            sub = dimod.BinaryQuadraticModel(
                {a: bqm.get_linear(a) for a in keep},
                {(u, v): b for u in keep for v, b in bqm.iter_neighborhood(u) if u < v},
                0.0,
                dimod.BINARY,
            )
            best = dimod.ExactSolver().sample(sub).first.sample
            x[idx] = [best[a] for a in idx]
        return x[None, :], {"components": len(sizes), "largest_component": int(sizes.max())}
