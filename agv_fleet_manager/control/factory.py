"""Build a controller (QUBO/ILP planner with a backend, or the conventional baseline) by name."""

from __future__ import annotations

from ..core.cells import CellGraph
from ..core.plant import Plant
from ..core.types import PlanningConfig
from ..solvers.registry import backend_names, get_backend
from .conventional import ConventionalController
from .planner import PlannerOptions, RecedingHorizonPlanner


def controller_names() -> list[str]:
    return ["conventional", *backend_names()]


def make_controller(name: str, plant: Plant, cells: CellGraph, config: PlanningConfig, *,
                    seed: int = 0, time_limit_s: float = 1.0, backup: str | None = "greedy",
                    backend_options: dict | None = None, zone_radius_m: float = 3.5):
    """``conventional`` or any registered backend name (planner with that backend).

    Raises:
        ValueError: unknown name (lists the known ones).
    """
    if name == "conventional":
        prio = frozenset(f.agv_id for f in plant.fleet if plant.routes[f.route].priority)
        return ConventionalController(cells, config, zone_radius_m=zone_radius_m,
                                      priority_agvs=prio)
    base = name.removesuffix("+split")
    if base not in backend_names():
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(controller_names())}")
    backend = get_backend(name, **(backend_options or {}))
    backup_backend = get_backend(backup) if backup and backup != name else None
    return RecedingHorizonPlanner(cells, config, backend, backup_backend,
                                  PlannerOptions(time_limit_s=time_limit_s, seed=seed))
