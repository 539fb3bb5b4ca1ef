"""The ``agv_emulator`` node's parameters: one table (:data:`EMULATOR_PARAMS`, in the style of
:mod:`agv_fleet_manager.ros.config`) and a pure function that checks a set of values and
freezes them (:func:`emulator_config_from_params`). No rclpy here.

Faults in a parameter: one entry per AGV, ``'AGV: name=value name=value ...'`` (names and
meanings: :mod:`agv_fleet_manager.sim.emulator`); a value is ``true``/``false``, a number
(``nan`` too), ``x,y`` (a pose in m) or a word (``random``, ``move``, ...). E.g.
``['agv01: drop=0.5 delay_s=1.0', 'agv02: ignore_commands=move', 'agv03: jump=12.5,3.0',
'agv04: share_id=random']``. The JSON-lines protocol on stdin takes the same names
(:mod:`agv_fleet_manager.ros.agv_emulator_node`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..sim.emulator import RATE_RANGE_HZ, Faults, update_faults
from .config import _I32, ParamSpec, check_agv_ids, read_params

EMULATOR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("plant_file", "paper", "plant YAML/.map file, or a shipped plant name", "str"),
    ParamSpec("agv_ids", [], "the AGVs this process emulates; empty: the plant's fleet",
              "str_list"),
    ParamSpec("start_nodes", [], "start plant node per AGV of agv_ids; empty: the plant's "
              "fleet section", "str_list"),
    ParamSpec("rate_hz", 5.0, "state report rate of every AGV (Hz, wall clock unless "
              "use_sim_time)", "float", RATE_RANGE_HZ, read_only=False),
    ParamSpec("agv_rates", [], "'AGV=HZ' per AGV that reports at its own rate", "str_list",
              read_only=False),
    ParamSpec("jitter", 0.1, "each report interval is the period times 1 +- this (uniform)",
              "float", (0.0, 0.9), read_only=False),
    ParamSpec("seed", 0, "seed of the phases, jitter, drops and random places", "int",
              (0, _I32)),
    ParamSpec("faults", [], "'AGV: name=value ...' per faulty AGV (drop, delay_s, future_s, "
              "freeze, bad_pose, ignore_commands, too_fast, off_route, jump, share_id); "
              "setting it replaces every AGV's faults", "str_list", read_only=False),
    ParamSpec("tick_hz", 100.0, "how often due states are sent (Hz): the send-time "
              "resolution", "float", (10.0, 1000.0)),
    ParamSpec("check_hz", 10.0, "independent safety check of the true bodies (Hz; 0: off)",
              "float", (0.0, 100.0)),
    ParamSpec("truth_file", "", "write every body's true pose at each grid instant of the "
              "clock to this file, as JSON lines (empty: off)", "str"),
    ParamSpec("truth_every_s", 0.2, "the grid of truth_file: instants k * this (s)", "float",
              (0.01, 3600.0)),
    ParamSpec("watch_planner", True, "relay /planner/status and /diagnostics as JSON lines "
              "(and pair each plan's input states with its commands for the latency)", "bool"),
    ParamSpec("emit_commands", False, "print every received command as a JSON line", "bool"),
    ParamSpec("agv_topic_prefix", "/agv", "topics are <prefix>/<id>/state|route_command",
              "str"),
    ParamSpec("frame_id", "map", "frame of the published poses", "str"),
)


@dataclass(frozen=True)
class EmulatorConfig:
    plant_file: str
    agv_ids: tuple[str, ...]
    start_nodes: tuple[str, ...]  # one per AGV, or empty: the plant's fleet
    rates_hz: tuple[tuple[str, float], ...]  # per AGV of agv_ids
    jitter: float
    seed: int
    faults: tuple[tuple[str, Mapping[str, Any]], ...]  # (AGV, changes) per entry
    tick_hz: float
    check_hz: float
    truth_file: str
    truth_every_s: float
    watch_planner: bool
    emit_commands: bool
    agv_topic_prefix: str
    frame_id: str


def parse_value(text: str) -> Any:
    """A fault value of a parameter entry: bool, number, ``x,y`` pose or word."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    parts = low.split(",")
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        return text.strip()
    return nums[0] if len(nums) == 1 else nums


def parse_fault_entry(entry: str, where: str = "parameter 'faults'"
                      ) -> tuple[str, dict[str, Any]]:
    """``'AGV: name=value ...'`` as ``(AGV, {name: value})`` (values not yet checked).

    Raises:
        ValueError: no ``AGV:``, or a pair without ``=`` (the entry is named).
    """
    agv, colon, rest = (s.strip() for s in entry.partition(":"))
    if not colon or not agv:
        raise ValueError(f"{where}: {entry!r} is not 'AGV: name=value ...' (e.g. "
                         "'agv01: drop=0.5 delay_s=1.0')")
    out: dict[str, Any] = {}
    for pair in rest.split():
        name, eq, value = pair.partition("=")
        if not eq or not name or not value:
            raise ValueError(f"{where}: {pair!r} in {entry!r} is not name=value (e.g. "
                             "drop=0.5)")
        out[name] = parse_value(value)
    if not out:
        raise ValueError(f"{where}: {entry!r} names no fault; e.g. 'agv01: freeze=true'")
    return agv, out


def parse_rates(entries: Sequence[str], where: str = "parameter 'agv_rates'"
                ) -> dict[str, float]:
    """``'AGV=HZ'`` entries as ``{AGV: Hz}``, each in the rate range."""
    out = {}
    lo, hi = RATE_RANGE_HZ
    for e in entries:
        agv, eq, hz = (s.strip() for s in e.partition("="))
        try:
            v = float(hz)
        except ValueError:
            v = math.nan
        if not eq or not agv or not lo <= v <= hi:
            raise ValueError(f"{where}: {e!r} must be 'AGV=HZ' with HZ in [{lo}, {hi}] "
                             "(e.g. 'agv01=1.0')")
        out[agv] = v
    return out


def check_faults(entries: Sequence[str], ids: Sequence[str]
                 ) -> tuple[tuple[str, Mapping[str, Any]], ...]:
    """Parsed and checked fault entries (each AGV known, each value valid)."""
    out = []
    for e in entries:
        agv, changes = parse_fault_entry(e)
        if agv not in ids:
            raise ValueError(f"parameter 'faults': AGV {agv!r} of {e!r} is not emulated "
                             f"here; emulated: {list(ids)[:20]}")
        try:
            update_faults(Faults(), changes, agv)
        except ValueError as exc:
            raise ValueError(f"parameter 'faults': {exc}") from None
        out.append((agv, changes))
    return tuple(out)


def emulator_config_from_params(values: Mapping[str, Any],
                                fleet_ids: Sequence[str] = ()) -> EmulatorConfig:
    """Check the emulator's parameter values and freeze them.

    Args:
        values: parameter name -> value (missing ones take their defaults).
        fleet_ids: the plant file's fleet, used when ``agv_ids`` is empty.

    Raises:
        TypeError, ValueError: naming the parameter, the bad value and the fix.
    """
    p = read_params(EMULATOR_PARAMS, values)
    ids = check_agv_ids(p["agv_ids"] or tuple(fleet_ids), "parameter 'agv_ids'")
    if not ids:
        raise ValueError("no AGVs to emulate: set parameter 'agv_ids' or use a plant file "
                         "with a fleet section")
    starts = p["start_nodes"]
    if starts and len(starts) != len(ids):
        raise ValueError(f"parameter 'start_nodes' has {len(starts)} entries for {len(ids)} "
                         "AGVs; give one per AGV of 'agv_ids' or none")
    own = parse_rates(p["agv_rates"])
    unknown = sorted(set(own) - set(ids))
    if unknown:
        raise ValueError(f"parameter 'agv_rates' names AGV(s) {unknown[:10]} that are not "
                         f"emulated here; emulated: {list(ids)[:20]}")
    if not p["agv_topic_prefix"].startswith("/"):
        raise ValueError(f"parameter 'agv_topic_prefix' = {p['agv_topic_prefix']!r} must "
                         "start with '/'")
    return EmulatorConfig(
        plant_file=p["plant_file"], agv_ids=ids, start_nodes=tuple(starts),
        rates_hz=tuple((a, own.get(a, p["rate_hz"])) for a in ids), jitter=p["jitter"],
        seed=p["seed"], faults=check_faults(p["faults"], ids), tick_hz=p["tick_hz"],
        check_hz=p["check_hz"], truth_file=p["truth_file"],
        truth_every_s=p["truth_every_s"], watch_planner=p["watch_planner"],
        emit_commands=p["emit_commands"], agv_topic_prefix=p["agv_topic_prefix"].rstrip("/"),
        frame_id=p["frame_id"])
