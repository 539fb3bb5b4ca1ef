"""Pure planning core: plant, discretisation, routes, problem (ILP/QUBO), validator.

Imports nothing from the other sub-packages (DESIGN.md §5)."""

from .cells import CellGraph, CellId, CellLocation
from .movingai import load_movingai_map
from .plant import load_plant, plant_from_dict
from .plant_model import FleetEntry, Plant, PlantFileError, PlantParams, Route
from .problem import RouteProblem, UnsafeSnapshotError, build_problem
from .routes import NoRouteError, RouteDatabase
from .types import AgvId, AgvSnapshot, Candidate, FleetSnapshot, Plan, PlanningConfig
from .validator import PlanValidator, ValidationResult, Violation

__all__ = [
    "AgvId", "AgvSnapshot", "Candidate", "CellGraph", "CellId", "CellLocation", "FleetEntry",
    "FleetSnapshot", "NoRouteError", "Plan", "PlanValidator", "PlanningConfig", "Plant",
    "PlantFileError", "PlantParams", "Route", "RouteDatabase", "RouteProblem",
    "UnsafeSnapshotError", "ValidationResult", "Violation", "build_problem",
    "load_movingai_map", "load_plant", "plant_from_dict",
]
