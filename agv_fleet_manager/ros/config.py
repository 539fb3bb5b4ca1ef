"""Node parameters: one table per node (name, default, range, doc) and pure functions that
validate a set of values and freeze them into a config object (STYLE.md "ROS parameters").

Nothing here imports rclpy: the nodes turn :class:`ParamSpec` rows into
``ParameterDescriptor`` s with ``FloatingPointRange`` / ``IntegerRange`` and call the
``*_config_from_params`` functions from their set-parameters callbacks.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.plant import PlantFileError, PlantParams
from ..core.types import PlanningConfig


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter.

    Attributes:
        kind: ``float``, ``int``, ``bool``, ``str`` or ``str_list``.
        range: inclusive ``(lo, hi)`` for numbers (a ROS FloatingPointRange/IntegerRange).
        read_only: fixed after start-up (changing it needs a restart).
    """

    name: str
    default: Any
    description: str
    kind: str
    range: tuple[float, float] | None = None
    read_only: bool = True


_I32 = 2**31 - 1

PLANNER_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("plant_file", "paper", "plant YAML/.map file, or a shipped plant name", "str"),
    ParamSpec("solver", "sa", "solver backend or 'conventional'; can change while running",
              "str", read_only=False),
    ParamSpec("backup_solver", "greedy", "backend used when the solver fails ('' none)",
              "str", read_only=False),
    ParamSpec("dt_s", 1.0, "time step (s); cells are speed x dt long", "float", (0.01, 10.0)),
    ParamSpec("period_s", 3.0, "control period T (s)", "float", (0.01, 600.0)),
    ParamSpec("horizon_s", 5.0, "planning horizon H (s)", "float", (0.01, 600.0)),
    ParamSpec("safety_distance_m", 0.0, "safety distance (m); 0: the plant file's", "float",
              (0.0, 100.0)),
    ParamSpec("priority_rule", False, "the paper's 'Gurobi +' rule: more followers first",
              "bool"),
    ParamSpec("time_limit_s", 1.0, "solver time limit per cycle (s)", "float",
              (0.001, 600.0), read_only=False),
    ParamSpec("deadline_s", 2.0, "wall-clock deadline of a solve (s); then fall back",
              "float", (0.001, 600.0), read_only=False),
    ParamSpec("seed", 0, "base seed; cycle c uses seed + c", "int", (0, _I32)),
    ParamSpec("stale_after_s", 2.0, "an AGV state older than this is stale: a fixed "
              "obstacle (s); younger ones are predicted along the AGV's last command, which "
              "stays valid command_validity_s - period_s beyond the next cycle", "float",
              (0.001, 600.0), read_only=False),
    ParamSpec("off_plant_tolerance_m", 0.5, "a pose farther than this from every lane cell "
              "is off the plant (m)", "float", (0.001, 100.0), read_only=False),
    ParamSpec("command_validity_s", 0.0, "RouteCommand.valid_for (s); 0: the horizon",
              "float", (0.0, 600.0), read_only=False),
    ParamSpec("late_tolerance_s", 0.25, "a plan finished more than this (node clock s) "
              "after its cycle instant is not published: the AGVs have moved on and keep "
              "their previous commands", "float", (0.0, 600.0), read_only=False),
    ParamSpec("state_sync_timeout_s", 0.5, "at a cycle, wait up to this (wall s) for every "
              "live AGV's state of that instant", "float", (0.0, 10.0), read_only=False),
    ParamSpec("agv_ids", [], "AGVs to plan for; empty: the plant file's fleet", "str_list"),
    ParamSpec("require_all_agvs", True, "move nobody until every AGV in agv_ids has reported "
              "once (an AGV never seen could be anywhere)", "bool", read_only=False),
    ParamSpec("agv_topic_prefix", "/agv", "topics are <prefix>/<id>/state|route_command",
              "str"),
    ParamSpec("frame_id", "map", "frame of poses and waypoints", "str"),
    ParamSpec("zone_radius_m", 3.5, "intersection zone radius of 'conventional' (m)", "float",
              (0.0, 100.0)),
)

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


# ---------------------------------------------------------------------------------------------
# Plant files


def resolve_plant_file(name: str) -> Path:
    """A plant file path: an existing path, a shipped plant name (``paper``), or one in the
    package's share directory of a ROS install (ament index).

    Raises:
        PlantFileError: not found anywhere (the message says where it looked).
    """
    from ..cli import find_plant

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
# Validation helpers (value and fix in every message)


def _get(values: Mapping[str, Any], spec: ParamSpec) -> Any:
    v = values.get(spec.name, spec.default)
    if v is None:  # an uninitialised string array
        v = spec.default
    where = f"parameter '{spec.name}'"
    if spec.kind == "float":
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise TypeError(f"{where} must be a finite number, got {v!r}")
        v = float(v)
    elif spec.kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise TypeError(f"{where} must be an integer, got {v!r}")
    elif spec.kind == "bool":
        if not isinstance(v, bool):
            raise TypeError(f"{where} must be true or false, got {v!r}")
    elif spec.kind == "str":
        if not isinstance(v, str):
            raise TypeError(f"{where} must be a string, got {v!r}")
    elif spec.kind == "str_list":
        if isinstance(v, str) or not isinstance(v, Sequence) or not all(
            isinstance(s, str) for s in v
        ):
            raise TypeError(f"{where} must be a list of strings, got {v!r}")
        v = tuple(v)
    if spec.range is not None:
        lo, hi = spec.range
        if not lo <= v <= hi:
            raise ValueError(f"{where} = {v!r} is out of range [{lo}, {hi}]")
    return v


def read_params(specs: Sequence[ParamSpec], values: Mapping[str, Any]) -> dict[str, Any]:
    """Type- and range-checked values for ``specs`` (defaults filled in).

    Raises:
        TypeError, ValueError: naming the parameter and the bad value.
    """
    unknown = set(values) - {s.name for s in specs}
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {sorted(unknown)}; known: {[s.name for s in specs]}"
        )
    return {s.name: _get(values, s) for s in specs}


def check_agv_ids(ids: Sequence[str], where: str = "agv_ids") -> tuple[str, ...]:
    """AGV ids must be non-empty, unique and usable in a topic name."""
    out = []
    for a in ids:
        if not a or not all(c.isalnum() or c == "_" for c in a) or a[0].isdigit():
            raise ValueError(
                f"{where}: {a!r} is not a valid AGV id; use letters, digits and '_' and start "
                "with a letter (it becomes part of a topic name)"
            )
        if a in out:
            raise ValueError(f"{where}: duplicate AGV id {a!r}")
        out.append(a)
    return tuple(out)


def solver_refusal(name: str) -> str:
    """Why ``name`` cannot be used as the planner's solver ('' when it can).

    Unknown names list the known ones; known but unavailable backends give the backend's
    reason (not installed, no licence, ...).
    """
    from ..control.factory import controller_names
    from ..solvers.registry import availability

    known = controller_names()
    if name not in known:
        return f"unknown solver {name!r}; known: {', '.join(known)}"
    if name == "conventional":
        return ""
    try:
        av = availability(name)
    except Exception as exc:  # a backend whose import itself fails
        return f"solver {name!r} is unavailable: {exc}"
    if not av:
        return f"solver {name!r} is unavailable here: {av.reason}"
    return ""


# ---------------------------------------------------------------------------------------------
# Planner


@dataclass(frozen=True)
class PlannerNodeConfig:
    """Everything the planner node needs, frozen (units in the names).

    ``command_validity_s`` is already resolved (0 in the parameter means the horizon).
    """

    plant_file: str
    solver: str
    backup_solver: str
    planning: PlanningConfig
    time_limit_s: float
    deadline_s: float
    seed: int
    stale_after_s: float
    off_plant_tolerance_m: float
    command_validity_s: float
    late_tolerance_s: float
    state_sync_timeout_s: float
    agv_ids: tuple[str, ...]
    require_all_agvs: bool
    agv_topic_prefix: str
    frame_id: str
    zone_radius_m: float


def planner_config_from_params(values: Mapping[str, Any],
                               plant_params: PlantParams = PlantParams(),
                               fleet_ids: Sequence[str] = ()) -> PlannerNodeConfig:
    """Validate the planner's parameter values and freeze them.

    Args:
        values: parameter name → value (missing ones take their defaults).
        plant_params: the plant file's speed and safety distance.
        fleet_ids: the plant file's fleet, used when ``agv_ids`` is empty.

    Raises:
        TypeError, ValueError: with the parameter, the bad value and the fix. The solver
            name is checked for being known here; availability is :func:`solver_refusal`.
    """
    p = read_params(PLANNER_PARAMS, values)
    from ..control.factory import controller_names

    known = controller_names()
    if p["solver"] not in known:
        raise ValueError(f"parameter 'solver' = {p['solver']!r} is unknown; known: "
                         f"{', '.join(known)}")
    if p["backup_solver"] and p["backup_solver"] not in known:
        raise ValueError(f"parameter 'backup_solver' = {p['backup_solver']!r} is unknown; "
                         f"use '' for none or one of: {', '.join(known)}")
    if p["backup_solver"] == "conventional":
        raise ValueError("parameter 'backup_solver' cannot be 'conventional' (it is not a "
                         "solver backend); use e.g. 'greedy'")
    safety = p["safety_distance_m"] or plant_params.safety_distance_m
    try:
        planning = PlanningConfig(dt_s=p["dt_s"], speed_mps=plant_params.speed_mps,
                                  horizon_s=p["horizon_s"], period_s=p["period_s"],
                                  safety_distance_m=safety, priority_rule=p["priority_rule"])
    except ValueError as exc:
        raise ValueError(f"planner parameters: {exc}") from None
    if p["time_limit_s"] > p["deadline_s"]:
        raise ValueError(
            f"parameter 'time_limit_s' = {p['time_limit_s']} exceeds 'deadline_s' = "
            f"{p['deadline_s']}: the solver would always miss its deadline; lower "
            "time_limit_s or raise deadline_s"
        )
    if p["deadline_s"] > p["period_s"]:
        raise ValueError(
            f"parameter 'deadline_s' = {p['deadline_s']} exceeds 'period_s' = "
            f"{p['period_s']}: a plan must be ready before the next cycle"
        )
    validity = p["command_validity_s"] or planning.horizon_s
    if validity < planning.period_s or validity > planning.horizon_s + 1e-9:
        raise ValueError(
            f"parameter 'command_validity_s' = {validity} must lie in [period_s, horizon_s] = "
            f"[{planning.period_s}, {planning.horizon_s}]: a command must last until the next "
            "one and not beyond what was planned"
        )
    ids = p["agv_ids"] or tuple(fleet_ids)
    ids = check_agv_ids(ids, "parameter 'agv_ids'")
    if not ids:
        raise ValueError("no AGVs: set parameter 'agv_ids' or use a plant file with a fleet")
    if not p["agv_topic_prefix"].startswith("/"):
        raise ValueError(f"parameter 'agv_topic_prefix' = {p['agv_topic_prefix']!r} must "
                         "start with '/'")
    return PlannerNodeConfig(
        plant_file=p["plant_file"], solver=p["solver"], backup_solver=p["backup_solver"],
        planning=planning, time_limit_s=p["time_limit_s"], deadline_s=p["deadline_s"],
        seed=p["seed"], stale_after_s=p["stale_after_s"],
        off_plant_tolerance_m=p["off_plant_tolerance_m"], command_validity_s=validity,
        late_tolerance_s=p["late_tolerance_s"],
        state_sync_timeout_s=p["state_sync_timeout_s"], agv_ids=ids,
        require_all_agvs=p["require_all_agvs"],
        agv_topic_prefix=p["agv_topic_prefix"].rstrip("/"), frame_id=p["frame_id"],
        zone_radius_m=p["zone_radius_m"],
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
