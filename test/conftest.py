"""Shared fixtures and instance generators for the tests."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from agv_fleet_manager.core import (
    AgvSnapshot,
    CellGraph,
    FleetSnapshot,
    PlanningConfig,
    RouteDatabase,
    UnsafeSnapshotError,
    build_problem,
    load_plant,
    plant_from_dict,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config/plants/paper_plant.yaml"
SHARED = ROOT.parent / "shared"


@pytest.fixture(scope="session")
def paper_plant():
    return load_plant(PAPER)


@pytest.fixture(scope="session")
def config():
    return PlanningConfig()


@pytest.fixture(scope="session")
def paper_cells(paper_plant, config):
    return CellGraph(paper_plant, config.cell_length_m)


def grid_plant_dict(cols: int, rows: int, spacing: float, rng: random.Random,
                    two_way_p: float = 0.3) -> dict:
    """A small grid plant with random lane directions and some two-way aisles; strongly
    connected is not required (tests only use reachable paths)."""
    nodes = [{"id": f"{x}_{y}", "x": x * spacing, "y": y * spacing}
             for x in range(cols) for y in range(rows)]
    lanes = []
    for x in range(cols):
        for y in range(rows):
            for dx, dy in ((1, 0), (0, 1)):
                if x + dx < cols and y + dy < rows:
                    a, b = f"{x}_{y}", f"{x + dx}_{y + dy}"
                    if rng.random() < 0.5:
                        a, b = b, a
                    lanes.append({"from": a, "to": b, "two_way": rng.random() < two_way_p})
    return {"name": "random_grid", "nodes": nodes, "lanes": lanes}


def random_instance(seed: int, n_agvs: int, cols: int = 3, rows: int = 3, spacing: float = 2.0,
                    config: PlanningConfig | None = None, tries: int = 50):
    """(cells, snapshot, config) with ``n_agvs`` AGVs on random paths, separated at t = 0.

    Returns None when no separated placement was found."""
    rng = random.Random(seed)
    config = config or PlanningConfig()
    plant = plant_from_dict(grid_plant_dict(cols, rows, spacing, rng), source=f"grid{seed}")
    cells = CellGraph(plant, config.cell_length_m)
    routes = RouteDatabase(cells)
    nodes = list(plant.graph.nodes)
    for _ in range(tries):
        agvs = []
        for i in range(n_agvs):
            for _ in range(20):
                a, b = rng.sample(nodes, 2)
                try:
                    path = routes.shortest(a, b)
                except ValueError:
                    continue
                k = rng.randrange(0, max(1, len(path) - 1))
                agvs.append(AgvSnapshot(f"agv{i}", tuple(path[k:]), active=rng.random() > 0.1))
                break
        if len(agvs) != n_agvs:
            continue
        snap = FleetSnapshot(tuple(agvs))
        try:
            build_problem(cells, snap, config)
        except UnsafeSnapshotError:
            continue
        return cells, snap, config
    return None
