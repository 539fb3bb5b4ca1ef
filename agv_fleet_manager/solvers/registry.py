"""Backends registered by name (DESIGN.md §3). Entries name a module and class, so listing the
registry imports no optional library; an unknown name is a ValueError listing the known ones."""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass

from .base import Availability, Backend
from .decompose import DecomposingBackend


@dataclass(frozen=True)
class BackendEntry:
    name: str
    module: str
    cls: str
    doc: str


_REGISTRY: dict[str, BackendEntry] = {}


def register(name: str, module: str, cls: str, doc: str) -> None:
    if name in _REGISTRY:
        raise ValueError(f"backend {name!r} is already registered")
    _REGISTRY[name] = BackendEntry(name, module, cls, doc)


register("sa", "agv_fleet_manager.solvers.sa", "SimulatedAnnealingBackend",
         "simulated annealing on the QUBO (dwave-samplers; dwave-neal is its old name)")
register("neal", "agv_fleet_manager.solvers.sa", "SimulatedAnnealingBackend",
         "alias of 'sa' (dwave-neal's SimulatedAnnealingSampler is the same class)")
register("exact", "agv_fleet_manager.solvers.exact", "ExactBackend",
         "brute force on the QUBO per conflict component (dimod ExactSolver), tiny problems")
register("highs", "agv_fleet_manager.solvers.ilp", "HighsBackend",
         "the ILP with HiGHS (highspy), proves optimality")
register("cpsat", "agv_fleet_manager.solvers.ilp", "CpSatBackend",
         "the ILP with OR-Tools CP-SAT, proves optimality")
register("gurobi", "agv_fleet_manager.solvers.ilp", "GurobiBackend",
         "the ILP with Gurobi (gurobipy; the pip licence stops at 2000 variables/constraints)")
register("da", "agv_fleet_manager.solvers.da", "DigitalAnnealerBackend",
         "Digital-Annealer-style parallel-trial annealing, dynamic offset, PT-DA (numpy)")
register("tabu", "agv_fleet_manager.solvers.tabu", "TabuBackend",
         "multistart tabu search on the QUBO (dwave-samplers TabuSampler)")
register("sqa", "agv_fleet_manager.solvers.sqa", "SqaBackend",
         "simulated quantum annealing (OpenJij SQASampler)")
register("qpu", "agv_fleet_manager.solvers.qpu", "QpuBackend",
         "D-Wave QPU via cached minor embedding (dwave-system; mock=True offline)")
register("hybrid", "agv_fleet_manager.solvers.hybrid", "HybridBackend",
         "decomposition into QPU-sized subproblems (dwave-hybrid; SA or QPU subsolver)")
register("greedy", "agv_fleet_manager.solvers.greedy", "GreedyBackend",
         "greedy in priority order from everyone holding (no optimisation; always feasible)")


SPLIT = "+split"


def backend_names(split: bool = False) -> list[str]:
    """Registered backend names, sorted; with ``split``, followed by every ``NAME+split``
    form (each also a valid :func:`get_backend` name)."""
    names = sorted(_REGISTRY)
    return names + [n + SPLIT for n in names] if split else names


def describe() -> dict[str, str]:
    return {n: e.doc for n, e in sorted(_REGISTRY.items())}


def get_backend(name: str, **options) -> Backend:
    """A new backend instance by registry name.

    ``NAME+split`` (e.g. ``highs+split``) is backend NAME wrapped in a
    :class:`~.decompose.DecomposingBackend`, which solves each conflict component on its
    own, in parallel worker processes for large problems; ``inner_options`` (a dict) go to
    NAME, the other options to the :class:`~.decompose.DecomposingBackend`.

    Raises:
        ValueError: unknown name (the message lists the known ones).
        TypeError: an option the backend does not take.
    """
    if isinstance(name, str) and name.endswith(SPLIT) and name[: -len(SPLIT)] in _REGISTRY:
        base = name[: -len(SPLIT)]
        inner_options = dict(options.pop("inner_options", None) or {})
        # Workers build their own child by name: one that has solved may not pickle.
        return DecomposingBackend(get_backend(base, **inner_options), **options,
                                  child_factory=functools.partial(get_backend, base,
                                                                  **inner_options))
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ValueError(
            f"unknown solver backend {name!r}; known: {', '.join(backend_names())} "
            f"(each also as NAME{SPLIT}, solved per conflict component)"
        )
    entry = _REGISTRY[name]
    cls = getattr(importlib.import_module(entry.module), entry.cls)
    backend = cls(**options)
    backend.name = name
    return backend


def availability(name: str) -> Availability:
    """Whether backend ``name`` can run here, and if not, why."""
    return get_backend(name).availability()
