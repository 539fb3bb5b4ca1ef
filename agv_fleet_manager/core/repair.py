"""Greedy repair: a feasible assignment from any choice, keeping what it can of a hint.

Used by the post-processing of every sampler (a component with no feasible sample) and by
the QUBO penalties (:meth:`~.problem.RouteProblem.penalties`), whose bound it tightens.
"""

from __future__ import annotations

import numpy as np

from .conflicts import conflict_lists


def greedy_repair(problem, choice: np.ndarray, agvs, hint: np.ndarray | None
                  ) -> np.ndarray:
    """Feasible assignment for ``agvs``, the other AGVs keeping ``choice``.

    Start with ``agvs`` holding (feasible when the snapshot is separated and ``choice`` is
    feasible); then, highest priority first, give each AGV the largest advance — the one the
    hint sample chose if it fits, else the largest that conflicts with nobody's current choice.
    Feasibility holds after every step, so the result is feasible.

    Args:
        problem: a :class:`~.problem.RouteProblem`.
        choice: ``(n,)`` global candidate index per AGV.
        agvs: the AGVs to reassign.
        hint: ``(A,)`` 0/1 sample whose one-hot choices are tried first, or None.
    """
    choice = choice.copy()
    agvs = np.asarray(agvs, dtype=np.int64)
    choice[agvs] = problem.agv_ptr[agvs]
    ptr, nbr = conflict_lists(problem)
    chosen = np.zeros(problem.num_variables, dtype=bool)
    chosen[choice] = True
    order = sorted(agvs.tolist(), key=lambda i: (-problem.priority[i], i))
    for i in order:
        lo, hi = int(problem.agv_ptr[i]), int(problem.agv_ptr[i + 1])
        prefs = list(range(hi - 1, lo - 1, -1))
        if problem.has_detours:  # candidates are not in order of weight: best first
            prefs.sort(key=lambda a: -problem.weights[a])
        if hint is not None:
            picked = [a for a in range(lo, hi) if hint[a]]
            if len(picked) == 1:
                prefs.remove(picked[0])
                prefs.insert(0, picked[0])
        chosen[choice[i]] = False
        for a in prefs:
            if not chosen[nbr[ptr[a] : ptr[a + 1]]].any():
                choice[i] = a
                break
        chosen[choice[i]] = True
    return choice
