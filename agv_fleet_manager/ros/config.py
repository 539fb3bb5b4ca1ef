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
              "station; 'goals': one task per AGV, to its entry of 'goals' (one-shot)", "str"),
    ParamSpec("seed", 0, "seed of the random tasks", "int", (0, _I32)),
    ParamSpec("agv_ids", [], "AGVs to dispatch; empty: the plant file's fleet (mode 'goals': "
              "the AGVs of 'goals')", "str_list"),
    ParamSpec("goals", [], "mode 'goals': 'AGV=GOAL' per AGV, GOAL a station of the plant or "
              "a node that has a station", "str_list"),
    ParamSpec("wait_for_subscribers", 0, "mode 'goals': send once /tasks has this many "
              "readers (the planner, the monitor), in acknowledged batches", "int",
              (0, 10000)),
    ParamSpec("match_timeout_s", 120.0, "longest wait (wall s) for those readers, then send "
              "anyway", "float", (0.0, 3600.0)),
    ParamSpec("send_rate_hz", 10.0, "mode 'goals': tasks sent per second of wall time at most "
              "(a planner adopts one in tens of ms on a large grid, and the topic queues only "
              "100); 0: all at once", "float", (0.0, 100000.0)),
    ParamSpec("via", "topic", "mode 'goals': 'topic' (/tasks) or 'service' "
              "(/planner/submit_tasks in batches of 'batch', each answered: a planner busy "
              "with many AGVs takes one /tasks sample per round of its callbacks, one batch "
              "per call)", "str"),
    ParamSpec("batch", 100, "mode 'goals' via 'service': tasks per call", "int", (1, 100000)),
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
    ParamSpec("sync_commands", False, "at a cycle, also wait for every route command the "
              "planner announced and each commanded AGV's state after it (deterministic "
              "lockstep)", "bool"),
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
    ParamSpec("emit_commands", True, "print every RouteCommand as a JSON line", "bool"),
    ParamSpec("watch_commands", True, "subscribe to the route commands (counts, the violations'"
              " context, the window from the first motion command); false: the window starts "
              "at the first cycle that planned every AGV (fewer subscriptions, large fleets)",
              "bool"),
    ParamSpec("goals", [], "'AGV=GOAL' per AGV (GOAL a plant node or station): report when "
              "each came to rest at its goal for good (one-shot sum of costs, makespan)",
              "str_list"),
    ParamSpec("stop_at_goals", False, "with 'goals': the final report as soon as every AGV "
              "stands at its goal at one instant", "bool"),
    ParamSpec("state_writers", True, "make each AGV's state writer at start, for the "
              "'publish_state' command (tests; matching takes a while); false: when asked "
              "(large fleets)", "bool"),
    ParamSpec("substeps", 1, "contact is also checked at substeps - 1 points between two "
              "consecutive checked instants (straight-line motion between reports; 1: only "
              "at the reported instants)", "int", (1, 100)),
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


def parse_goals(entries: Sequence[str], where: str = "parameter 'goals'"
                ) -> tuple[tuple[str, str], ...]:
    """``'AGV=GOAL'`` entries as ``((agv, goal), ...)`` in the given order.

    Raises:
        ValueError: an entry without ``=``, an empty or invalid AGV id or goal, or an AGV
            given twice (the entry is named).
    """
    out: list[tuple[str, str]] = []
    for e in entries:
        agv, eq, goal = (s.strip() for s in e.partition("="))
        if not eq or not agv or not goal:
            raise ValueError(f"{where}: {e!r} is not 'AGV=GOAL' (e.g. 'agv01=dock1')")
        out.append((agv, goal))
    check_agv_ids([a for a, _ in out], where)
    return tuple(out)


@dataclass(frozen=True)
class DispatcherConfig:
    plant_file: str
    mode: str
    seed: int
    agv_ids: tuple[str, ...]
    arrival_tolerance_m: float
    agv_topic_prefix: str
    goals: tuple[tuple[str, str], ...] = ()  # mode 'goals': (AGV, station or node)
    wait_for_subscribers: int = 0
    match_timeout_s: float = 120.0
    send_rate_hz: float = 10.0
    via: str = "topic"  # mode 'goals': 'topic' or 'service'
    batch: int = 100


DISPATCH_MODES = ("loops", "random", "goals")


def dispatcher_config_from_params(values: Mapping[str, Any],
                                  fleet_ids: Sequence[str] = ()) -> DispatcherConfig:
    """Raises: TypeError, ValueError (parameter, value, fix)."""
    p = read_params(DISPATCHER_PARAMS, values)
    if p["mode"] not in DISPATCH_MODES:
        raise ValueError(f"parameter 'mode' = {p['mode']!r}; use 'loops' or 'random' or "
                         "'goals'")
    if p["via"] not in ("topic", "service"):
        raise ValueError(f"parameter 'via' = {p['via']!r}; use 'topic' or 'service'")
    goals = parse_goals(p["goals"])
    if p["mode"] == "goals":
        if not goals:
            raise ValueError("mode 'goals' needs parameter 'goals': 'AGV=GOAL' per AGV")
        named = [a for a, _ in goals]
        ids = check_agv_ids(p["agv_ids"] or named)
        extra = sorted(set(ids) - set(named))
        if extra:
            raise ValueError(f"AGV(s) {extra} of parameter 'agv_ids' have no entry in "
                             "parameter 'goals'; add 'AGV=GOAL' for each")
        goals = tuple(g for g in goals if g[0] in ids)
    elif goals:
        raise ValueError(f"parameter 'goals' is only for mode 'goals' (mode is "
                         f"{p['mode']!r}); set mode 'goals' or leave 'goals' empty")
    else:
        ids = check_agv_ids(p["agv_ids"] or tuple(fleet_ids))
    return DispatcherConfig(p["plant_file"], p["mode"], p["seed"], ids,
                            p["arrival_tolerance_m"], p["agv_topic_prefix"].rstrip("/"),
                            goals, p["wait_for_subscribers"], p["match_timeout_s"],
                            p["send_rate_hz"], p["via"], p["batch"])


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
    sync_commands: bool = False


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
                       p["agv_topic_prefix"].rstrip("/"), p["sync_commands"])


@dataclass(frozen=True)
class MonitorConfig:
    plant_file: str
    agv_ids: tuple[str, ...]
    dt_s: float
    duration_s: float
    emit_states: bool
    agv_topic_prefix: str
    emit_commands: bool = True
    goals: tuple[tuple[str, str], ...] = ()  # (AGV, node or station)
    stop_at_goals: bool = False
    substeps: int = 1
    watch_commands: bool = True
    state_writers: bool = True


def monitor_config_from_params(values: Mapping[str, Any],
                               fleet_ids: Sequence[str] = ()) -> MonitorConfig:
    """Raises: TypeError, ValueError (parameter, value, fix)."""
    p = read_params(MONITOR_PARAMS, values)
    goals = parse_goals(p["goals"])
    ids = check_agv_ids(p["agv_ids"] or tuple(a for a, _ in goals) or tuple(fleet_ids))
    if goals:
        missing = sorted(set(ids) - {a for a, _ in goals})
        if missing:
            raise ValueError(f"parameter 'goals' has no entry for AGV(s) {missing[:10]}; "
                             "give 'AGV=GOAL' for every watched AGV or leave 'goals' empty")
        goals = tuple(g for g in goals if g[0] in ids)
    if p["stop_at_goals"] and not goals:
        raise ValueError("parameter 'stop_at_goals' is true but 'goals' is empty; give "
                         "'AGV=GOAL' per AGV")
    return MonitorConfig(p["plant_file"], ids, p["dt_s"], p["duration_s"], p["emit_states"],
                         p["agv_topic_prefix"].rstrip("/"), p["emit_commands"], goals,
                         p["stop_at_goals"], p["substeps"], p["watch_commands"],
                         p["state_writers"])


# ---------------------------------------------------------------------------------------------
# VDA 5050 master bridge

BRIDGE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("plant_file", "paper", "plant YAML/.map file, or a shipped plant name", "str"),
    ParamSpec("agv_ids", [], "AGVs to bridge; empty: the plant file's fleet", "str_list"),
    ParamSpec("agv_topic_prefix", "/agv", "topics are <prefix>/<id>/state|route_command",
              "str"),
    ParamSpec("frame_id", "map", "frame of the published poses", "str"),
    ParamSpec("broker_url", "mqtt://127.0.0.1:1883", "MQTT broker: mqtt://[user@]host[:port] "
              "or mqtts://... (TLS); no password here", "str"),
    ParamSpec("username", "", "broker login ('' : the URL's user, else none)", "str"),
    ParamSpec("password_file", "", "file holding the broker password (first line)", "str"),
    ParamSpec("password_env", "VDA5050_MQTT_PASSWORD", "environment variable with the broker "
              "password (used when password_file is '')", "str"),
    ParamSpec("ca_file", "", "TLS: CA certificate that signs the broker's (PEM)", "str"),
    ParamSpec("cert_file", "", "TLS: this client's certificate (PEM), with key_file", "str"),
    ParamSpec("key_file", "", "TLS: this client's private key (PEM)", "str"),
    ParamSpec("interface_name", "", "topics' interfaceName; '': uagv (2.1), vda5050 (3.0)",
              "str"),
    ParamSpec("major_version", 2, "VDA 5050 major version: 2 (speaks 2.1) or 3 (3.0)", "int",
              (2, 3)),
    ParamSpec("manufacturer", "", "the vehicles' manufacturer; '' with serial_numbers empty: "
              "any", "str"),
    ParamSpec("serial_numbers", [], "serialNumber per AGV of agv_ids; empty: found from the "
              "vehicles' messages (serialNumber = AGV id)", "str_list"),
    ParamSpec("map_id", "", "mapId of the orders' nodes; '': the plant's name", "str"),
    ParamSpec("period_s", 3.0, "the planner's period: a command's cells up to stamp + this are "
              "released (the base)", "float", (0.1, 600.0)),
    ParamSpec("publish_period_s", 0.1, "AgvStates of every AGV at each multiple of this (s of "
              "the node clock); must divide 1 s", "float", (0.01, 1.0)),
    ParamSpec("stale_after_s", 1.0, "a vehicle with no state for this long is an obstacle (s)",
              "float", (0.05, 600.0)),
    ParamSpec("resend_after_s", 1.0, "an order or instant action not confirmed by the "
              "vehicle's state after this is sent again (s)", "float", (0.05, 600.0)),
    ParamSpec("allowed_deviation_m", 0.3, "allowedDeviationXY of every order node (m; more than"
              " half a cell, so a new order can start where a vehicle stopped)", "float",
              (0.0, 10.0)),
    ParamSpec("station_type", "floor", "stationType of the pick and drop node actions ('' : "
              "left out; VDA 5050 2.1 requires it for a pick)", "str"),
    ParamSpec("load_type", "EPAL", "loadType of the pick and drop node actions ('' : left out;"
              " VDA 5050 2.1 requires it for a pick)", "str"),
    ParamSpec("request_factsheet", True, "send the instant action factsheetRequest to each "
              "vehicle when it comes online (its factsheet is logged and checked against the "
              "plant file)", "bool"),
)


@dataclass(frozen=True)
class BridgeConfig:
    plant_file: str
    agv_ids: tuple[str, ...]
    agv_topic_prefix: str
    frame_id: str
    broker_url: str
    username: str | None
    password_file: str
    password_env: str
    ca_file: str | None
    cert_file: str | None
    key_file: str | None
    interface: str | None
    version: str  # "2.1" | "3.0"
    manufacturer: str
    serials: dict | None  # AGV id -> serialNumber; None: found from the vehicles' messages
    map_id: str
    period_s: float
    publish_period_s: float
    stale_after_s: float
    resend_after_s: float
    allowed_deviation_m: float
    station_type: str = "floor"
    load_type: str = "EPAL"
    request_factsheet: bool = True


def bridge_config_from_params(values: Mapping[str, Any],
                              fleet_ids: Sequence[str] = ()) -> BridgeConfig:
    """Raises: TypeError, ValueError (parameter, value, fix)."""
    from ..vda5050.endpoint import parse_broker_url
    from ..vda5050.protocol import topic

    p = read_params(BRIDGE_PARAMS, values)
    ids = check_agv_ids(p["agv_ids"] or tuple(fleet_ids))
    version = {2: "2.1", 3: "3.0"}[p["major_version"]]
    opt = {k: p[k] or None for k in ("ca_file", "cert_file", "key_file")}
    try:
        url = parse_broker_url(p["broker_url"], **opt)
    except ValueError as exc:
        raise ValueError(f"parameter 'broker_url': {exc}") from None
    if url.password is not None:
        raise ValueError(f"parameter 'broker_url' {url.url!r} carries a password; put it in "
                         "the file of 'password_file' or the variable of 'password_env'")
    serials = p["serial_numbers"]
    if serials and len(serials) != len(ids):
        raise ValueError(f"parameter 'serial_numbers' has {len(serials)} entries for "
                         f"{len(ids)} AGVs {list(ids)[:10]}; give one per AGV, or none to "
                         "find them from the vehicles' messages")
    if serials and not p["manufacturer"]:
        raise ValueError("parameter 'serial_numbers' is set but 'manufacturer' is ''; name "
                         "the vehicles' manufacturer")
    for a, s in zip(ids, serials or ids):
        try:  # manufacturer, serial and interface as topic levels
            topic(version, p["manufacturer"] or "m", s, "state", p["interface_name"] or None)
        except ValueError as exc:
            raise ValueError(f"AGV {a}: {exc} (parameters 'manufacturer', 'serial_numbers', "
                             "'interface_name')") from None
    per_s = 1.0 / p["publish_period_s"]
    if abs(per_s - round(per_s)) > 1e-6:
        raise ValueError(f"parameter 'publish_period_s' = {p['publish_period_s']} does not "
                         "divide 1 s; use 0.1, 0.2, 0.25, 0.5 or 1.0 (the fleet monitor "
                         "counts working steps at whole seconds)")
    return BridgeConfig(
        p["plant_file"], ids, p["agv_topic_prefix"].rstrip("/"), p["frame_id"],
        p["broker_url"], p["username"] or url.username, p["password_file"], p["password_env"],
        opt["ca_file"], opt["cert_file"], opt["key_file"], p["interface_name"] or None, version,
        p["manufacturer"], dict(zip(ids, serials)) if serials else None, p["map_id"],
        p["period_s"], p["publish_period_s"], p["stale_after_s"], p["resend_after_s"],
        p["allowed_deviation_m"], p["station_type"], p["load_type"], p["request_factsheet"])


def bridge_password(cfg: BridgeConfig, environ: Mapping[str, str]) -> str | None:
    """The broker password: the first line of ``password_file``, else ``$password_env``,
    else None (no password).

    Raises:
        ValueError: the password file cannot be read or is empty.
    """
    if cfg.password_file:
        try:
            text = Path(cfg.password_file).read_text(encoding="utf-8")
        except OSError as exc:
            raise ValueError(f"parameter 'password_file' {cfg.password_file!r}: cannot read "
                             f"it ({exc.strerror}); give a readable file with the password"
                             ) from None
        first = text.splitlines()[0].strip() if text.strip() else ""
        if not first:
            raise ValueError(f"parameter 'password_file' {cfg.password_file!r} is empty; put "
                             "the broker password on its first line")
        return first
    return environ.get(cfg.password_env) or None if cfg.password_env else None
