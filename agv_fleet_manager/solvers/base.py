"""One backend interface, one normalised result, and the paper's post-processing.

A backend implements :meth:`Backend.solve`; QUBO samplers only implement
:meth:`QuboBackend.sample` and inherit decoding (DESIGN.md §3, STYLE.md "One normalised
result"). Backends import their optional library lazily and report why they are unavailable.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.problem import RouteProblem
from ..core.repair import greedy_repair


class BackendError(RuntimeError):
    """A backend failed to produce an answer."""


class BackendUnavailable(BackendError):
    """The backend cannot run here (library missing, no licence, no token)."""


class BackendLicenceError(BackendUnavailable):
    """The licence does not cover this problem (e.g. Gurobi's size-limited pip licence)."""


class ProblemTooLargeError(BackendError):
    """The problem exceeds what the backend accepts."""


@dataclass(frozen=True)
class Availability:
    available: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.available


@dataclass
class SolveResult:
    """What every backend returns.

    Attributes:
        backend: registry name.
        choice: global candidate index per AGV (the decoded assignment).
        objective: Σ w of the choice.
        energy: QUBO energy of the choice (−objective when feasible).
        feasible: the choice satisfies one-hot and conflict constraints.
        optimal: True when the backend proved optimality, None when it cannot know.
        status: short backend status ("optimal", "time_limit", "sampled", "repaired", ...).
        timing_s: ``solve`` (backend call), ``postprocess``, ``total`` seconds.
        sample_energies: QUBO energies of all samples, for samplers.
        sample_feasible: feasibility of each sample, for samplers.
        repaired: no sample was feasible and greedy repair produced the choice.
    """

    backend: str
    choice: np.ndarray
    objective: float
    energy: float
    feasible: bool
    optimal: bool | None = None
    status: str = ""
    timing_s: dict[str, float] = field(default_factory=dict)
    sample_energies: np.ndarray | None = None
    sample_feasible: np.ndarray | None = None
    repaired: bool = False
    info: dict[str, Any] = field(default_factory=dict)


def check_seed(seed) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not (
        0 <= int(seed) < 2**32
    ):
        raise ValueError(f"'seed' should be None or an integer in [0, 2^32 - 1]: value = {seed!r}")
    return int(seed)


def check_time_limit(time_limit_s) -> float:
    if isinstance(time_limit_s, bool) or not isinstance(time_limit_s, (int, float)) or not (
        time_limit_s > 0
    ):
        raise ValueError(f"'time_limit_s' should be a number > 0: value = {time_limit_s!r}")
    return float(time_limit_s)


def check_int(backend: str, key: str, val, minimum: int = 1, optional: bool = False) -> None:
    """A backend option that must be an integer >= ``minimum`` (or None when ``optional``)."""
    if optional and val is None:
        return
    if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < minimum:
        what = "None or an integer" if optional else "an integer"
        raise ValueError(f"{backend}: {key} must be {what} >= {minimum}, got {val!r}")


def check_positive(backend: str, key: str, val, optional: bool = False) -> None:
    """A backend option that must be a number > 0 (or None when ``optional``)."""
    if optional and val is None:
        return
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not val > 0:
        what = "None or a number" if optional else "a number"
        raise ValueError(f"{backend}: {key} must be {what} > 0, got {val!r}")


def lazy_import(module: str, package_hint: str):
    """Import ``module`` or raise :class:`BackendUnavailable` naming the pip package."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise BackendUnavailable(
            f"not installed: {module} ({exc}); install it with 'pip install {package_hint}'"
        ) from None


class Backend:
    """Base class of every solver backend."""

    name: str = "?"
    #: pip package and module the backend needs (None: numpy only)
    requires: tuple[str, str] | None = None

    def __init__(self, **options):
        if options:
            raise TypeError(
                f"backend {self.name!r} takes no options {sorted(options)}"
            )

    def availability(self) -> Availability:
        if self.requires is None:
            return Availability(True)
        module, pkg = self.requires
        try:
            importlib.import_module(module)
        except ImportError as exc:
            return Availability(False, f"not installed: {module} ({exc}); pip install {pkg}")
        return Availability(True)

    def solve(self, problem: RouteProblem, *, time_limit_s: float, seed: int | None = None
              ) -> SolveResult:
        raise NotImplementedError


class QuboBackend(Backend):
    """A sampler of the QUBO: subclasses return a sample matrix; decoding is shared."""

    def sample(self, problem: RouteProblem, *, time_limit_s: float, seed: int | None
               ) -> tuple[np.ndarray, dict[str, Any]]:
        """Return ``(X, info)`` with ``X[s, a]`` ∈ {0, 1}, columns in candidate order."""
        raise NotImplementedError

    def solve(self, problem, *, time_limit_s, seed=None):
        time_limit_s = check_time_limit(time_limit_s)
        seed = check_seed(seed)
        t0 = time.perf_counter()
        if problem.num_variables == 0:
            return empty_result(self.name)
        X, info = self.sample(problem, time_limit_s=time_limit_s, seed=seed)
        t1 = time.perf_counter()
        res = decode_samples(problem, X, self.name)
        res.info.update(info)
        t2 = time.perf_counter()
        res.timing_s.update(solve=t1 - t0, postprocess=t2 - t1, total=t2 - t0)
        return res


def empty_result(name: str) -> SolveResult:
    return SolveResult(name, np.empty(0, np.int64), 0.0, 0.0, True, True, "empty",
                       {"solve": 0.0, "postprocess": 0.0, "total": 0.0})


def bqm_to_matrix(sampleset, problem: RouteProblem) -> np.ndarray:
    """Sample matrix from a dimod SampleSet, columns in candidate order."""
    var_index = {v: k for k, v in enumerate(sampleset.variables)}
    cols = [var_index[a] for a in range(problem.num_variables)]
    return np.asarray(sampleset.record.sample, dtype=np.int8)[:, cols]


def decode_samples(problem: RouteProblem, X: np.ndarray, name: str) -> SolveResult:
    """The paper's post-processing, applied per conflict component.

    Decode every sample, discard those that break a constraint, keep the best feasible one.
    Energy adds over components of the conflict graph and no constraint crosses them, so the
    best feasible sample is chosen per component and the pieces are joined. A component with
    no feasible sample is repaired greedily in priority order starting from everyone holding.
    """
    X = np.asarray(X, dtype=np.int8)
    S = X.shape[0]
    energies = np.array([problem.energy_of_vector(x) for x in X]) if S else np.empty(0)
    counts = np.add.reduceat(X, problem.agv_ptr[:-1], axis=1) if S else np.zeros((0, 0))
    onehot_ok = counts == 1  # (S, n)
    conf = problem.conflicts
    clash = (X[:, conf[:, 0]] & X[:, conf[:, 1]]).astype(bool) if len(conf) else None
    comp = problem.components
    n = problem.num_agvs
    choice = problem.hold_choice()
    sample_feasible = onehot_ok.all(axis=1)
    if clash is not None:
        sample_feasible &= ~clash.any(axis=1)
    repaired_agvs: list[int] = []
    values = X * problem.weights[None, :]
    for c in range(int(comp.max()) + 1 if n else 0):
        agvs = np.flatnonzero(comp == c)
        ok = onehot_ok[:, agvs].all(axis=1)
        if clash is not None:
            in_c = comp[problem.cand_agv[conf[:, 0]]] == c
            if in_c.any():
                ok &= ~clash[:, in_c].any(axis=1)
        cand_mask = np.isin(problem.cand_agv, agvs)
        if ok.any():
            obj = values[:, cand_mask].sum(axis=1)
            obj[~ok] = -np.inf
            s = int(np.argmax(obj))
            choice[agvs] = np.flatnonzero(X[s] & cand_mask)
        else:
            repaired_agvs.extend(agvs.tolist())
    repaired = bool(repaired_agvs)
    if repaired:
        best = int(np.argmin(energies)) if S else None
        hint = X[best] if best is not None else None
        choice = greedy_repair(problem, choice, repaired_agvs, hint)
    feasible = problem.is_feasible(choice)
    return SolveResult(
        backend=name,
        choice=choice,
        objective=problem.objective(choice),
        energy=problem.energy(choice),
        feasible=feasible,
        optimal=None,
        status="repaired" if repaired else "sampled",
        sample_energies=energies,
        sample_feasible=sample_feasible,
        repaired=repaired,
        info={"num_samples": S, "repaired_agvs": len(repaired_agvs)},
    )


