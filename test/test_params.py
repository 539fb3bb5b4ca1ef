"""The planner's parameters: every planner option reachable by name, checked at the edge."""

from __future__ import annotations

import argparse

import pytest

from agv_fleet_manager.control.detours import DetourPolicy
from agv_fleet_manager.control.params import (
    add_cli_options,
    cli_planner_values,
    parse_backend_options,
    planner_config_from_params,
    planner_settings,
    solver_options,
)

IDS = ["agv01", "agv02"]


def test_split_backends_are_valid_solvers_and_unknown_ones_are_refused():
    cfg = planner_config_from_params({"solver": "highs+split", "split_workers": 3}, fleet_ids=IDS)
    assert cfg.solver == "highs+split"
    assert cfg.solver_options("highs+split") == {"workers": 3}
    with pytest.raises(ValueError, match="'nope\\+split' is unknown; known: .*highs\\+split"):
        planner_config_from_params({"solver": "nope+split"}, fleet_ids=IDS)


def test_backend_options_are_parsed_and_scoped_to_their_backend():
    assert parse_backend_options("mock=true, num_reads=128, beta=0.5, mode=fast") == {
        "mock": True, "num_reads": 128, "beta": 0.5, "mode": "fast"}
    assert solver_options("qpu", "qpu.mock=true, sa.num_reads=8") == {"mock": True}
    assert solver_options("sa", "qpu.mock=true, sa.num_reads=8") == {"num_reads": 8}
    assert solver_options("sa+split", "num_reads=8", 2) == {"inner_options": {"num_reads": 8},
                                                             "workers": 2}
    cfg = planner_config_from_params({"solver": "qpu", "backend_options": "qpu.mock=true"},
                                     fleet_ids=IDS)
    assert cfg.solver_options("qpu") == {"mock": True}
    for bad in ("mock", "=1", "a=1,a=2", "9x=1"):
        with pytest.raises(ValueError, match="backend_options"):
            parse_backend_options(bad)


def test_detours_default_on_and_their_settings_reach_the_policy():
    cfg = planner_config_from_params({}, fleet_ids=IDS)
    assert cfg.detours == DetourPolicy()
    cfg = planner_config_from_params({"maneuver_after_steps": 0, "priority_by": "wait",
                                      "stuck_steps": 5}, fleet_ids=IDS)
    assert (cfg.detours.maneuver_after_steps, cfg.detours.priority_by,
            cfg.detours.stuck_steps) == (0, "wait", 5)
    assert planner_config_from_params({"detours": False}, fleet_ids=IDS).detours is None
    with pytest.raises(ValueError, match="priority_by must be 'wait' or 'age', got 'fast'"):
        planner_config_from_params({"priority_by": "fast"}, fleet_ids=IDS)
    with pytest.raises(ValueError, match="'maneuver_radius' = 0 is out of range"):
        planner_config_from_params({"maneuver_radius": 0}, fleet_ids=IDS)


def test_command_line_options_are_the_node_parameters():
    ap = argparse.ArgumentParser()
    add_cli_options(ap)
    args = ap.parse_args(["--detours", "off", "--maneuver-after-steps", "50",
                          "--backend-options", "qpu.mock=true", "--split-workers", "2"])
    values = cli_planner_values(args)
    assert values == {"detours": False, "maneuver_after_steps": 50,
                      "backend_options": "qpu.mock=true", "split_workers": 2}
    policy, options, workers = planner_settings(values)
    assert policy is None and options == "qpu.mock=true" and workers == 2
    policy, _, _ = planner_settings(cli_planner_values(ap.parse_args(["--wait-gain", "0.2"])))
    assert policy == DetourPolicy(wait_gain=0.2)
