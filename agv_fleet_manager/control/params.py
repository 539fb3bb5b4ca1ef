"""The planner's parameters: one table (name, default, range, doc) and a pure function that
validates a set of values and freezes them into a :class:`PlannerNodeConfig`
(STYLE.md "ROS parameters"). The ``planner`` node declares them (descriptors with ranges) and
validates changes with it; offline bag replay rebuilds the recorded planner from it.

:class:`ParamSpec` and :func:`read_params` serve every node's table
(:mod:`agv_fleet_manager.ros.config` has the others).
"""

from __future__ import annotations

import math
import reprlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..core.plant import PlantParams
from ..core.types import PlanningConfig
from .detours import DetourPolicy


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
    ParamSpec("merge_zones", True, "one AGV at a time on the approach of a merge or crossing "
              "(off for grids at one cell of separation, where the (t, cell) resources cover "
              "it: MovingAI maps)", "bool"),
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
    ParamSpec("state_sync_timeout_s", 0.5, "at a cycle, wait up to this (wall s; at most "
              "a tenth of period_s unless the clock stands still: lockstep) for every live "
              "AGV's state of that instant", "float",
              (0.0, 10.0), read_only=False),
    ParamSpec("plan_ahead_s", 1.0, "when the clock runs on while the cycle plans (wall "
              "clock, AGVs reporting on their own), plan for this much after the cycle's "
              "instant (rounded up to whole time steps), from each AGV's position predicted "
              "along its command; 0: plan for the instant itself", "float", (0.0, 600.0),
              read_only=False),
    ParamSpec("delivery_margin_s", 0.3, "when the cycle plans ahead (wall clock): the time "
              "route commands take to reach every AGV and be taken (network, adapters, s); "
              "a plan is handed out only by its instant - this + late_tolerance_s (AGVs that "
              "took the new plan beside ones still on the old one would not be safe), and "
              "cycles plan at least this far beyond how long recent ones took", "float",
              (0.0, 60.0), read_only=False),
    ParamSpec("executor_batch_s", -1.0, "the node's executor pauses this long (s) before "
              "each wait, so that one pass over its thousand subscriptions takes every state "
              "that came meanwhile; < 0: 20 us per AGV, at most 50 ms", "float", (-1.0, 1.0)),
    ParamSpec("state_queue_depth", 0, "states kept per AGV until the node takes them "
              "(keep-last); 0: 5, or 1 above 200 AGVs (there the node cannot take "
              "every state, and the newest should win)", "int", (0, 100)),
    ParamSpec("agv_ids", [], "AGVs to plan for; empty: the plant file's fleet", "str_list"),
    ParamSpec("require_all_agvs", True, "move nobody until every AGV in agv_ids has reported "
              "once (an AGV never seen could be anywhere)", "bool", read_only=False),
    ParamSpec("agv_topic_prefix", "/agv", "topics are <prefix>/<id>/state|route_command",
              "str"),
    ParamSpec("frame_id", "map", "frame of poses and waypoints", "str"),
    ParamSpec("zone_radius_m", 3.5, "intersection zone radius of 'conventional' (m)", "float",
              (0.0, 100.0)),
    ParamSpec("backend_options", "", "options of the solver backend, 'key=value' pairs "
              "separated by commas (e.g. 'mock=true' for qpu, 'num_reads=128' for sa); for "
              "NAME+split they go to NAME", "str", read_only=False),
    ParamSpec("split_workers", 0, "worker processes of a NAME+split solver (0: its default)",
              "int", (0, 256), read_only=False),
    ParamSpec("detours", True, "coordination rules for AGVs on task routes: detours, "
              "move-aside, waiting priorities, standoffs/refuges and maneuvers; false: the "
              "paper's one path per AGV (loop routes are never re-routed)", "bool",
              read_only=False),
    ParamSpec("stuck_steps", 2, "steps without moving after which an AGV is offered a way "
              "round what blocks it (detours)", "int", (0, 100000), read_only=False),
    ParamSpec("move_aside", True, "a parked AGV may step aside for another (detours)", "bool",
              read_only=False),
    ParamSpec("priority_by", "age", "waiting priority: 'age' (steps since it last reached a "
              "goal) or 'wait' (steps since it last moved) (detours)", "str", read_only=False),
    ParamSpec("wait_gain", 0.05, "priority added per step of age or wait (detours)", "float",
              (0.0, 10.0), read_only=False),
    ParamSpec("maneuver_after_steps", 120, "an AGV that has come no nearer its goal for this "
              "many steps gets a coordinated maneuver with the AGVs around it; 0: never "
              "(detours)", "int", (0, 1000000), read_only=False),
    ParamSpec("maneuver_radius", 6, "a maneuver's region: cells within this many moves of the "
              "stuck AGVs' ways home (detours)", "int", (1, 1000), read_only=False),
    ParamSpec("maneuver_max_agents", 24, "at most this many AGVs in one maneuver (detours)",
              "int", (2, 1000), read_only=False),
)


# ---------------------------------------------------------------------------------------------
# Validation helpers (value and fix in every message)


def _get(values: Mapping[str, Any], spec: ParamSpec) -> Any:
    v = values.get(spec.name, spec.default)
    if v is None:  # an uninitialised string array
        v = spec.default
    where = f"parameter '{spec.name}'"
    if spec.kind == "float":
        try:
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
        except OverflowError:  # an integer beyond the float range
            ok = False
        if not ok:
            raise TypeError(f"{where} must be a finite number, got {_show(v)}")
        v = float(v)
    elif spec.kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise TypeError(f"{where} must be an integer, got {_show(v)}")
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
            raise ValueError(f"{where} = {_show(v)} is out of range [{lo}, {hi}]")
    return v


def _show(v: Any) -> str:
    """``repr(v)``, shortened (an integer of thousands of digits cannot even be printed)."""
    if isinstance(v, int) and not isinstance(v, bool) and v.bit_length() > 1000:
        return f"an integer of about {int(v.bit_length() * 0.30103)} digits"
    return reprlib.repr(v)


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
    from ..solvers.registry import availability
    from .factory import controller_names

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


def parse_backend_options(text: str, where: str = "parameter 'backend_options'") -> dict:
    """``'key=value, key=value'`` as a dict; values ``true``/``false``, integers and numbers
    become bool, int and float, anything else stays a string. A key ``NAME.key`` (e.g.
    ``qpu.mock=true``) is for backend NAME only (see :func:`solver_options`).

    Raises:
        ValueError: a pair without ``=`` or without a key, or a key given twice.
    """
    out: dict[str, Any] = {}
    for pair in (p.strip() for p in text.split(",")):
        if not pair:
            continue
        key, eq, raw = (s.strip() for s in pair.partition("="))
        if not eq or not all(k.isidentifier() for k in key.split(".", 1)):
            raise ValueError(f"{where}: {pair!r} is not 'key=value' (e.g. 'mock=true'); "
                             "separate pairs with commas")
        if key in out:
            raise ValueError(f"{where}: {key!r} is given twice")
        low = raw.lower()
        if low in ("true", "false"):
            out[key] = low == "true"
            continue
        for conv in (int, float):
            try:
                out[key] = conv(raw)
                break
            except ValueError:
                pass
        else:
            out[key] = raw
    return out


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
    backend_options: tuple[tuple[str, Any], ...] = ()
    split_workers: int = 0
    detours: DetourPolicy | None = DetourPolicy()
    plan_ahead_s: float = 1.0
    delivery_margin_s: float = 0.3

    def solver_options(self, name: str) -> dict[str, Any]:
        """Keyword options for ``get_backend(name, ...)``: ``backend_options`` (for NAME+split
        they go to NAME; ``NAME.key`` ones only to NAME) and the worker count of a
        NAME+split."""
        text = ",".join(f"{k}={v}" for k, v in self.backend_options)
        return solver_options(name, text, self.split_workers)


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
    _check_solver_names(p)
    planning = _planning_config(p, plant_params)
    validity = _check_timing(p, planning)
    ids = _check_agv_addressing(p, fleet_ids)
    options = tuple(sorted(parse_backend_options(p["backend_options"]).items()))
    detours = detour_policy_from_params(p)
    return PlannerNodeConfig(
        plant_file=p["plant_file"], solver=p["solver"], backup_solver=p["backup_solver"],
        planning=planning, time_limit_s=p["time_limit_s"], deadline_s=p["deadline_s"],
        seed=p["seed"], stale_after_s=p["stale_after_s"],
        off_plant_tolerance_m=p["off_plant_tolerance_m"], command_validity_s=validity,
        late_tolerance_s=p["late_tolerance_s"],
        state_sync_timeout_s=p["state_sync_timeout_s"], agv_ids=ids,
        plan_ahead_s=p["plan_ahead_s"], delivery_margin_s=p["delivery_margin_s"],
        require_all_agvs=p["require_all_agvs"],
        agv_topic_prefix=p["agv_topic_prefix"].rstrip("/"), frame_id=p["frame_id"],
        zone_radius_m=p["zone_radius_m"], backend_options=options,
        split_workers=p["split_workers"], detours=detours,
    )


def _check_solver_names(p: Mapping[str, Any]) -> None:
    """Refuse an unknown ``solver``, an unknown ``backup_solver`` and a ``conventional``
    backup (known-ness only; availability is :func:`solver_refusal`)."""
    from .factory import controller_names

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


def _planning_config(p: Mapping[str, Any], plant_params: PlantParams) -> PlanningConfig:
    """The :class:`PlanningConfig` of the parameters (a zero ``safety_distance_m`` takes the
    plant file's); its own refusals are re-raised prefixed with "planner parameters"."""
    safety = p["safety_distance_m"] or plant_params.safety_distance_m
    try:
        return PlanningConfig(dt_s=p["dt_s"], speed_mps=plant_params.speed_mps,
                              horizon_s=p["horizon_s"], period_s=p["period_s"],
                              safety_distance_m=safety, priority_rule=p["priority_rule"],
                              merge_zones=p["merge_zones"])
    except ValueError as exc:
        raise ValueError(f"planner parameters: {exc}") from None


def _check_timing(p: Mapping[str, Any], planning: PlanningConfig) -> float:
    """Check time_limit_s <= deadline_s <= period_s <= command validity <= horizon_s.

    Returns:
        The command validity (s), resolved: 0 in the parameter means the horizon.
    """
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
    if p["plan_ahead_s"] > planning.period_s + 1e-9:
        raise ValueError(
            f"parameter 'plan_ahead_s' = {p['plan_ahead_s']} exceeds 'period_s' = "
            f"{planning.period_s}: the AGVs would run out of their commands before the plan "
            "for them starts; lower plan_ahead_s (1.0 s suits most plants)"
        )
    return validity


def _check_agv_addressing(p: Mapping[str, Any], fleet_ids: Sequence[str]) -> tuple[str, ...]:
    """The checked AGV ids (``agv_ids``, else the plant file's fleet; at least one); also
    refuses an ``agv_topic_prefix`` that does not start with '/'."""
    ids = p["agv_ids"] or tuple(fleet_ids)
    ids = check_agv_ids(ids, "parameter 'agv_ids'")
    if not ids:
        raise ValueError("no AGVs: set parameter 'agv_ids' or use a plant file with a fleet")
    if not p["agv_topic_prefix"].startswith("/"):
        raise ValueError(f"parameter 'agv_topic_prefix' = {p['agv_topic_prefix']!r} must "
                         "start with '/'")
    return ids


# ---------------------------------------------------------------------------------------------
# The same settings for the command line (agv-fleet simulate, agv-fleet demo)

#: Planner parameters that ``agv-fleet simulate`` and ``agv-fleet demo`` take as options
#: (``--backend-options``, ``--detours on|off``, ``--maneuver-after-steps``, ...).
CLI_PLANNER_PARAMS: tuple[str, ...] = (
    "backend_options", "split_workers", "detours", "stuck_steps", "move_aside", "priority_by",
    "wait_gain", "maneuver_after_steps", "maneuver_radius", "maneuver_max_agents",
)


def detour_policy_from_params(p: Mapping[str, Any]) -> DetourPolicy | None:
    """The coordination policy of checked planner parameter values (None: ``detours`` off).

    Raises:
        ValueError: a value the policy refuses (named).
    """
    if not p["detours"]:
        return None
    try:
        return DetourPolicy(
            stuck_steps=p["stuck_steps"], move_aside=p["move_aside"],
            priority_by=p["priority_by"], wait_gain=p["wait_gain"],
            maneuver_after_steps=p["maneuver_after_steps"],
            maneuver_radius=p["maneuver_radius"], maneuver_max_agents=p["maneuver_max_agents"])
    except ValueError as exc:
        raise ValueError(f"planner coordination parameters: {exc}") from None


def add_cli_options(parser, names: Sequence[str] = CLI_PLANNER_PARAMS) -> None:
    """``--name-with-dashes`` options for planner parameters ``names`` (same defaults and
    docs as the node's; booleans take ``on``/``off``)."""
    specs = {s.name: s for s in PLANNER_PARAMS}
    for n in names:
        spec = specs[n]
        flag = "--" + n.replace("_", "-")
        doc = spec.description + f" (default {spec.default!r})"
        if spec.kind == "bool":
            parser.add_argument(flag, choices=("on", "off"), default=None, help=doc)
        else:
            conv = {"int": int, "float": float, "str": str}[spec.kind]
            parser.add_argument(flag, type=conv, default=None, help=doc)


def cli_planner_values(args, names: Sequence[str] = CLI_PLANNER_PARAMS) -> dict[str, Any]:
    """The planner parameters given on the command line (those left out are not in it)."""
    out = {}
    for n in names:
        v = getattr(args, n, None)
        if v is not None:
            out[n] = (v == "on") if v in ("on", "off") else v
    return out


def planner_settings(values: Mapping[str, Any]) -> tuple[DetourPolicy | None, str, int]:
    """(coordination policy, backend options text, split workers) of planner parameter
    ``values`` (only the :data:`CLI_PLANNER_PARAMS` are looked at; defaults filled in).

    Raises:
        TypeError, ValueError: naming the parameter and the bad value.
    """
    specs = [s for s in PLANNER_PARAMS if s.name in CLI_PLANNER_PARAMS]
    p = read_params(specs, values)
    parse_backend_options(p["backend_options"])  # checked here, named in the error
    return detour_policy_from_params(p), p["backend_options"], p["split_workers"]


def solver_options(name: str, backend_options: str, split_workers: int = 0) -> dict[str, Any]:
    """Keyword options for ``get_backend(name, ...)`` (see
    :meth:`PlannerNodeConfig.solver_options`)."""
    base = name.removesuffix("+split")
    opts = {}
    for k, v in parse_backend_options(backend_options).items():
        owner, dot, key = k.rpartition(".")
        if not dot or owner == base:
            opts[key] = v
    if not name.endswith("+split"):
        return opts
    out: dict[str, Any] = {"inner_options": opts} if opts else {}
    if split_workers:
        out["workers"] = split_workers
    return out

