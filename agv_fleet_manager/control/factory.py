"""Build a controller (QUBO/ILP planner with a backend, or the conventional baseline) by name."""

from __future__ import annotations

from ..core.cells import CellGraph
from ..core.plant import Plant
from ..core.types import PlanningConfig
from ..solvers.registry import backend_names, get_backend
from .conventional import ConventionalController
from .fleet import FleetManager
from .optimising import OptimisingController, SolveOptions


def controller_names() -> list[str]:
    """``conventional``, every registered backend, and every ``NAME+split``."""
    return ["conventional", *backend_names(split=True)]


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
    if name not in backend_names(split=True):
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(controller_names())}")
    try:
        backend = get_backend(name, **(backend_options or {}))
    except TypeError as exc:  # an option the backend does not take
        raise ValueError(f"backend {name!r} does not take the options {backend_options}: "
                         f"{exc}; give an option to one backend only as NAME.key=value "
                         "(e.g. qpu.mock=true)") from None
    backup_backend = get_backend(backup) if backup and backup != name else None
    return OptimisingController(cells, config, backend, backup_backend,
                                  SolveOptions(time_limit_s=time_limit_s, seed=seed))


def planner_controller(name: str, cfg, plant: Plant, cells: CellGraph):
    """The controller ``name`` as the planner's parameters ``cfg``
    (:class:`~.params.PlannerNodeConfig`) set it up: time limit, seed, backup, the
    backend's options and a split solver's workers."""
    return make_controller(name, plant, cells, cfg.planning, seed=cfg.seed,
                           time_limit_s=cfg.time_limit_s, backup=cfg.backup_solver or None,
                           backend_options=cfg.solver_options(name),
                           zone_radius_m=cfg.zone_radius_m)


def make_fleet_manager(cfg, plant: Plant, cells: CellGraph, routes=None,
                       controller=None) -> FleetManager:
    """The fleet manager that the planner's parameters ``cfg`` describe (the node and bag
    replay build theirs here), with ``controller`` or the one ``cfg.solver`` names."""
    ctl = controller if controller is not None else planner_controller(cfg.solver, cfg,
                                                                       plant, cells)
    return FleetManager(cells, cfg.planning, ctl, cfg.agv_ids, routes=routes,
                        detours=cfg.detours, off_plant_tolerance_m=cfg.off_plant_tolerance_m)
