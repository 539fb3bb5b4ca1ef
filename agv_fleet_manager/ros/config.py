"""Node parameters of the nodes other than the planner (mock AGV, dispatcher, clock, monitor):
one table per node (name, default, range, doc) and pure functions that validate a set of
values and freeze them into a config object (STYLE.md "ROS parameters"). The planner's table
is :mod:`agv_fleet_manager.control.params` (offline replay uses it too).

Nothing here imports rclpy: the nodes turn :class:`ParamSpec` rows into
``ParameterDescriptor`` s with ``FloatingPointRange`` / ``IntegerRange`` and call the
``*_config_from_params`` functions from their set-parameters callbacks.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..control.params import (  # noqa: F401  (the planner's, for the nodes)
    _I32,
    PLANNER_PARAMS,
    ParamSpec,
    PlannerNodeConfig,
    check_agv_ids,
    planner_config_from_params,
    read_params,
    solver_refusal,
)
from ..core.plant import PlantFileError
from ..core.plant_files import find_plant

MOCK_AGV_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("plant_file", "paper", "plant YAML/.map file, or a shipped plant name", "str"),
    ParamSpec("agv_id", "", "the AGV this node simulates (or use agv_ids)", "str"),
    ParamSpec("agv_ids", [], "several AGVs in this process; empty: [agv_id]", "str_list"),
    ParamSpec("start_nodes", [], "start plant node per AGV; empty: the plant's fleet",
              "str_list"),
    ParamSpec("publish_rate_hz", 10.0, "AgvState rate (Hz, node clock)", "float",
              (0.1, 1000.0)),
    ParamSpec("agv_topic_prefix", "/agv", "topics are <prefix>/<id>/state|route_command",
              "str"),
    ParamSpec("frame_id", "map", "frame of poses", "str"),
)

DISPATCHER_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("plant_file", "paper", "plant YAML/.map file, or a shipped plant name", "str"),
    ParamSpec("mode", "loops", "'loops': the plant's fleet routes; 'random': station to "
              "station", "str"),
    ParamSpec("seed", 0, "seed of the random tasks", "int", (0, _I32)),
    ParamSpec("agv_ids", [], "AGVs to dispatch; empty: the plant file's fleet", "str_list"),
    ParamSpec("arrival_tolerance_m", 0.3, "an AGV this close to its station has arrived (m)",
              "float", (0.001, 100.0)),
    ParamSpec("agv_topic_prefix", "/agv", "topics are <prefix>/<id>/state", "str"),
)

CLOCK_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("plant_file", "paper", "plant file (for the default AGV list)", "str"),
    ParamSpec("agv_ids", [], "AGVs whose state to wait for; empty: the plant's fleet",
              "str_list"),
    ParamSpec("step_s", 0.5, "the clock advances in steps of this (s of plant time)",
              "float", (0.001, 60.0)),
    ParamSpec("sync_period_s", 3.0, "at multiples of this, wait for the planner's status "
              "(the planner's period; 0: never)", "float", (0.0, 600.0)),
    ParamSpec("wait_timeout_s", 2.0, "longest wait (wall s) for the AGVs' states of a step, "
              "then advance anyway", "float", (0.001, 600.0)),
    ParamSpec("plan_wait_timeout_s", 5.0, "longest wait (wall s) for the planner's status at "
              "a cycle (more than its deadline_s + state_sync_timeout_s), then advance anyway",
              "float", (0.001, 600.0)),
    ParamSpec("startup_timeout_s", 60.0, "longest wait (wall s) for the nodes at start",
              "float", (0.0, 3600.0)),
    ParamSpec("expected_clock_subscribers", 0, "wait at start until this many /clock "
              "subscribers exist", "int", (0, 10000)),
    ParamSpec("max_real_time_factor", 0.0, "cap plant time / wall time (0: no cap)", "float",
              (0.0, 1e6)),
    ParamSpec("start_time_s", 0.0, "first /clock value (s)", "float", (0.0, 1e9)),
    ParamSpec("end_time_s", 0.0, "stop advancing at this time (s; 0: never)", "float",
              (0.0, 1e9)),
    ParamSpec("agv_topic_prefix", "/agv", "topics are <prefix>/<id>/state", "str"),
)

MONITOR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("plant_file", "paper", "plant YAML/.map file, or a shipped plant name", "str"),
    ParamSpec("agv_ids", [], "AGVs to watch; empty: the plant's fleet", "str_list"),
    ParamSpec("dt_s", 1.0, "time step (s): working rate is measured per step", "float",
              (0.01, 10.0)),
    ParamSpec("duration_s", 0.0, "report and exit this long after the first plan (s; 0: on "
              "'report')", "float", (0.0, 1e9)),
    ParamSpec("emit_states", False, "print every AgvState as a JSON line", "bool"),
    ParamSpec("agv_topic_prefix", "/agv", "topics are <prefix>/<id>/state|route_command",
              "str"),
)

def resolve_plant_file(name: str) -> Path:
    """A plant file path: an existing path, a shipped plant name (``paper``), or one in the
    package's share directory of a ROS install (ament index).

    Raises:
        PlantFileError: not found anywhere (the message says where it looked).
    """
    try:
        return find_plant(name)
    except PlantFileError:
        pass
    stem = name.removesuffix(".yaml")
    stem = stem if stem.endswith("_plant") else f"{stem}_plant"
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory("agv_fleet_manager"))
        for cand in (share / "config/plants" / f"{stem}.yaml", share / "config/plants" / name):
            if cand.exists():
                return cand
    except (ImportError, LookupError, ValueError, OSError):  # no ROS install / index
        pass
    raise PlantFileError(
        name, "file", f"not found (looked in the working directory, the package's "
        f"config/plants and {sys.prefix}/share); give a path or a shipped name like 'paper'"
    )


# ---------------------------------------------------------------------------------------------
# Mock AGV, dispatcher, clock, monitor


@dataclass(frozen=True)
class MockAgvConfig:
    plant_file: str
    agv_ids: tuple[str, ...]
    start_nodes: tuple[str, ...]  # one per AGV, or empty: the plant's fleet
    publish_rate_hz: float
    agv_topic_prefix: str
    frame_id: str


def mock_agv_config_from_params(values: Mapping[str, Any]) -> MockAgvConfig:
    """Raises: TypeError, ValueError (parameter, value, fix)."""
    p = read_params(MOCK_AGV_PARAMS, values)
    ids = p["agv_ids"] or ((p["agv_id"],) if p["agv_id"] else ())
    if not ids:
        raise ValueError("set parameter 'agv_id' (one AGV) or 'agv_ids' (several)")
    if p["agv_ids"] and p["agv_id"] and p["agv_id"] not in p["agv_ids"]:
        raise ValueError(f"parameters 'agv_id' = {p['agv_id']!r} and 'agv_ids' = "
                         f"{list(p['agv_ids'])} disagree; set only one")
    ids = check_agv_ids(ids)
    starts = p["start_nodes"]
    if starts and len(starts) != len(ids):
        raise ValueError(f"parameter 'start_nodes' has {len(starts)} entries for {len(ids)} "
                         "AGVs; give one per AGV or none")
    return MockAgvConfig(p["plant_file"], ids, starts, p["publish_rate_hz"],
                         p["agv_topic_prefix"].rstrip("/"), p["frame_id"])


@dataclass(frozen=True)
class DispatcherConfig:
    plant_file: str
    mode: str
    seed: int
    agv_ids: tuple[str, ...]
    arrival_tolerance_m: float
    agv_topic_prefix: str


def dispatcher_config_from_params(values: Mapping[str, Any],
                                  fleet_ids: Sequence[str] = ()) -> DispatcherConfig:
    p = read_params(DISPATCHER_PARAMS, values)
    if p["mode"] not in ("loops", "random"):
        raise ValueError(f"parameter 'mode' = {p['mode']!r}; use 'loops' or 'random'")
    ids = check_agv_ids(p["agv_ids"] or tuple(fleet_ids))
    return DispatcherConfig(p["plant_file"], p["mode"], p["seed"], ids,
                            p["arrival_tolerance_m"], p["agv_topic_prefix"].rstrip("/"))


@dataclass(frozen=True)
class ClockConfig:
    agv_ids: tuple[str, ...]
    step_s: float
    sync_period_s: float
    wait_timeout_s: float
    plan_wait_timeout_s: float
    startup_timeout_s: float
    expected_clock_subscribers: int
    max_real_time_factor: float
    start_time_s: float
    end_time_s: float
    agv_topic_prefix: str


def clock_config_from_params(values: Mapping[str, Any],
                             fleet_ids: Sequence[str] = ()) -> ClockConfig:
    p = read_params(CLOCK_PARAMS, values)
    if p["sync_period_s"] > 0:
        ratio = p["sync_period_s"] / p["step_s"]
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"parameter 'sync_period_s' = {p['sync_period_s']} must be a "
                             f"multiple of 'step_s' = {p['step_s']}")
    if p["end_time_s"] and p["end_time_s"] <= p["start_time_s"]:
        raise ValueError(f"parameter 'end_time_s' = {p['end_time_s']} must be after "
                         f"'start_time_s' = {p['start_time_s']} (or 0: never stop)")
    ids = check_agv_ids(p["agv_ids"] or tuple(fleet_ids))
    return ClockConfig(ids, p["step_s"], p["sync_period_s"], p["wait_timeout_s"],
                       p["plan_wait_timeout_s"], p["startup_timeout_s"],
                       p["expected_clock_subscribers"], p["max_real_time_factor"],
                       p["start_time_s"], p["end_time_s"],
                       p["agv_topic_prefix"].rstrip("/"))


@dataclass(frozen=True)
class MonitorConfig:
    plant_file: str
    agv_ids: tuple[str, ...]
    dt_s: float
    duration_s: float
    emit_states: bool
    agv_topic_prefix: str


def monitor_config_from_params(values: Mapping[str, Any],
                               fleet_ids: Sequence[str] = ()) -> MonitorConfig:
    p = read_params(MONITOR_PARAMS, values)
    ids = check_agv_ids(p["agv_ids"] or tuple(fleet_ids))
    return MonitorConfig(p["plant_file"], ids, p["dt_s"], p["duration_s"], p["emit_states"],
                         p["agv_topic_prefix"].rstrip("/"))
