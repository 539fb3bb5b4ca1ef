"""Shared fixtures and instance generators for the tests."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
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
from agv_fleet_manager.core.conflicts import check_separated
from agv_fleet_manager.sim.instances import grid_plant_dict  # noqa: F401 (tests import it here)

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config/plants/paper_plant.yaml"
SHARED = ROOT.parent / "shared"


#: a MovingAI-style octile map with two rows of shelves, and (start, goal) per AGV on it: two
#: pairs crossing it head-on and one AGV parked on its goal (the one-shot tests, in-process,
#: by hand and through ROS nodes)
GRID_MAP = """type octile
height 5
width 8
map
........
.@@.@@..
........
.@@.@@..
........
"""
GRID_PAIRS = [("0,0", "7,4"), ("7,4", "0,0"), ("0,4", "7,0"), ("7,0", "0,4"), ("3,2", "3,2")]


def greedy_manager(plant, ids):
    """(fleet manager with the planner's defaults and the greedy controller, cells) for
    ``plant`` and AGVs ``ids``."""
    from agv_fleet_manager.control.factory import make_fleet_manager, planner_controller
    from agv_fleet_manager.control.params import planner_config_from_params

    cfg = planner_config_from_params({"plant_file": plant.name, "solver": "greedy",
                                      "agv_ids": ids}, plant.params, ids)
    cells = CellGraph(plant, cfg.planning.cell_length_m)
    return make_fleet_manager(cfg, plant, cells, RouteDatabase(cells),
                              planner_controller("greedy", cfg, plant, cells)), cells


@pytest.fixture(scope="session")
def paper_plant():
    return load_plant(PAPER)


@pytest.fixture(scope="session")
def config():
    return PlanningConfig()


@pytest.fixture(scope="session")
def paper_cells(paper_plant, config):
    return CellGraph(paper_plant, config.cell_length_m)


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
        try:  # separated, fixed obstacles too (the problem would tolerate those)
            check_separated(cells, np.array([a.cell for a in agvs]), config.safety_distance_m,
                            tuple(a.agv_id for a in agvs))
            build_problem(cells, snap, config)
        except UnsafeSnapshotError:
            continue
        return cells, snap, config
    return None


# Test layers (markers registered in pytest.ini). Every test module has a layer; the tables
# below name the tests of a module that belong elsewhere, and the slow ones (over about 2 s
# here: `pytest --durations=0`). A slow test of a unit module leaves the unit layer, so that
# `pytest -m unit` stays fast; a slow test of another layer stays in it and is also `slow`.
# A name in the tables is a test function (every parametrisation) or one item (`name[id]`).
LAYERS = ("unit", "logic", "sim", "dds", "bags", "mqtt")
MODULE_LAYERS = {
    "test_annealers.py": ("unit",),
    "test_bags_io.py": ("bags",),
    "test_bags_replay.py": ("bags",),
    "test_cdr.py": ("unit",),
    "test_executor.py": ("unit",),
    "test_benchmarks_quick.py": ("sim",),
    "test_assignment.py": ("unit",),
    "test_clearance.py": ("unit",),
    "test_cli.py": ("unit",),
    "test_cli_bad_input.py": ("unit",),
    "test_decompose.py": ("unit",),
    "test_detours.py": ("unit",),
    "test_emulator.py": ("unit",),
    "test_faults.py": ("dds",),
    "test_fleet.py": ("sim",),
    "test_maneuver.py": ("unit",),
    "test_params.py": ("unit",),
    "test_optimising.py": ("unit",),
    "test_plant.py": ("unit",),
    "test_problem.py": ("unit",),
    "test_property.py": ("unit",),
    "test_ros_blocks.py": ("dds",),
    "test_ros_integration.py": ("dds",),
    "test_ros_logic.py": ("logic",),
    "test_tracking_chain.py": ("logic",),
    "test_sim.py": ("sim",),
    "test_solvers.py": ("unit",),
    "test_structure.py": ("unit",),
    "test_task_board.py": ("unit",),
    "test_task_desk.py": ("sim",),
    "test_task_interface.py": ("dds",),
    "test_report_faults.py": ("unit",),
    "test_report_cycle.py": ("unit",),
    "test_hazard.py": ("unit",),
    "test_hazard_loop.py": ("sim",),
    "test_validator.py": ("unit",),
    "test_vda5050.py": ("unit",),
    "test_vda5050_mqtt.py": ("mqtt",),
    "test_vda5050_bridge.py": ("mqtt", "dds"),
    "test_warehouse.py": ("unit",),
}
TEST_LAYERS = {
    "test_bags_replay.py": {
        "test_live_replay_gives_safe_plans": ("bags", "dds"),
        "test_record_sqlite3_then_replay": ("bags", "dds"),
    },
    "test_cli.py": {"test_simulate_json": ("sim",)},
    "test_cli_bad_input.py": {
        "test_qpu_on_its_mock_plans_without_falling_back": ("sim",),
        "test_json_stdout_is_only_json_even_with_a_banner_printing_backend": ("sim",),
    },
    "test_detours.py": {
        name: ("sim",) for name in (
            "test_head_on_standoff_in_two_way_corridor_is_resolved",
            "test_without_detours_the_standoff_stays",
            "test_parked_agv_on_the_path_moves_aside_and_returns",
            "test_parked_agv_is_bypassed_on_a_loop",
            "test_lifelong_two_way_warehouse_keeps_finishing_tasks",
            "test_agv_back_from_giving_way_does_not_push_out_the_one_it_gave_way_to",
            "test_movingai_one_shot_small_all_reach_with_detours",
            "test_movingai_lifelong_mode_keeps_finishing_tasks",
        )
    },
    "test_maneuver.py": {
        "test_maneuver_resolves_knots_in_the_simulator": ("sim",),
        "test_an_agv_pushed_out_of_its_goal_again_and_again_counts_the_time_away": ("sim",),
    },
    "test_warehouse.py": {"test_lifelong_and_one_shot": ("sim",)},
}
SLOW = {
    # every fault test: each fault's window (about 10 s) is paid by the first test using it
    "test_faults.py": {"*"},
    "test_bags_replay.py": {"test_live_replay_gives_safe_plans",
                            "test_record_sqlite3_then_replay"},
    # the three that share the module's benchmark run (its fixture, about 3 s)
    "test_benchmarks_quick.py": {"test_working_rates_json", "test_tts_json",
                                 "test_figures_and_page"},
    "test_detours.py": {"test_qubo_ground_state_is_ilp_optimum_with_negative_gains[1]",
                        "test_lifelong_two_way_warehouse_keeps_finishing_tasks",
                        "test_movingai_one_shot_small_all_reach_with_detours"},
    "test_problem.py": {"test_qubo_ground_state_equals_ilp_optimum[1]",
                        "test_qubo_ground_state_equals_ilp_optimum[4]",
                        "test_qubo_ground_state_equals_ilp_optimum[5]"},
    "test_property.py": {"test_every_backend_plan_passes_the_validator"},
    "test_clearance.py": {"test_no_backend_brings_bodies_closer_than_the_safety_distance"},
    "test_ros_blocks.py": {"test_two_way_aisle_keeps_moving_through_the_nodes"},
    "test_vda5050_mqtt.py": {
        "test_a_vehicle_process_takes_orders_over_the_broker_drives_and_reports",
        "test_tls_with_a_throwaway_ca",
        "test_broker_restart_mid_run_the_vehicle_ends_its_base_and_reconnects"},
    "test_ros_integration.py": {"test_every_agv_receives_commands_and_moves",
                                "test_killing_the_planner_stops_every_agv_within_its_"
                                "command_validity"},
}


def _named(table: dict, item):
    """The entry of ``table`` for this item: by item name (with its parameters), else by
    test function."""
    if item.name in table:
        return table[item.name]
    return table.get(getattr(item, "originalname", item.name))


def _in(names: set, item) -> bool:
    """``"*"`` in ``names``: every test of the module."""
    return "*" in names or item.name in names or getattr(item, "originalname",
                                                          item.name) in names


def pytest_collection_modifyitems(config, items):
    """Put every test in its layer (before ``-m`` selects); a test module missing from
    MODULE_LAYERS gets a warning (once) and no layer."""
    unknown: set[str] = set()
    for item in items:
        module = item.path.name
        if any(item.get_closest_marker(m) for m in (*LAYERS, "slow")):
            continue  # marked in its file
        layers = _named(TEST_LAYERS.get(module, {}), item) or MODULE_LAYERS.get(module)
        if layers is None:
            if module not in unknown:
                unknown.add(module)
                item.warn(pytest.PytestWarning(
                    f"{module} has no test layer: add it to MODULE_LAYERS in test/conftest.py"))
            continue
        slow = _in(SLOW.get(module, set()), item)
        if slow:
            item.add_marker("slow")
            layers = tuple(m for m in layers if m != "unit")
        for m in layers:
            item.add_marker(m)
