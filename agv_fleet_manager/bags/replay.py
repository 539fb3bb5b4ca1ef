"""``agv-fleet replay BAG``: rerun the planner offline on a recorded bag and compare.

The bag's inputs (AGV states, tasks; cycle instants from the recorded route commands) are
fed in time order to the planner logic in-process: a :class:`FleetTracker` and a
:class:`PlanningCycle` around the same controller, solver, seed and parameters as recorded.
Those come from the bag's ``/bag/meta`` topic (std_msgs/String, JSON, written by the
``bag_recorder`` node). Each cycle's plan is turned into commands exactly as the planner node
does and compared with the recorded ``/agv/<id>/route_command`` messages of that cycle.

A planner restart shows in the bag as a ``/planner/status`` message with cycle 0; replay then
starts a new tracker and controller too (the new planner saw the transient-local tasks but
only the states published after it started).

The same replay through live topics, with a real planner node, is
:func:`agv_fleet_manager.ros.live_bags.replay_live`; it uses :func:`recorded_planner`,
:func:`compare_commands` and :func:`check_commands` from here.
"""

from __future__ import annotations

import json
import math
import reprlib
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from .io import BagError, read_bag

META_TOPIC = "/bag/meta"
TASK_TOPIC = "/tasks"
STATUS_TOPIC = "/planner/status"
EPS = 1e-6


def _s(t) -> float:
    return float(t.sec) + float(t.nanosec) * 1e-9


@dataclass
class CycleResult:
    epoch: int  # 0, then +1 at each planner restart
    cycle: int
    t_s: float
    same: bool
    validation_ok: bool
    solve_s: float
    fallback: str
    recorded_fallback: str
    differences: list[str] = field(default_factory=list)
    compared: bool = True  # False: no recorded commands to compare with (see note)
    note: str = ""


@dataclass
class ReplayResult:
    bag: str
    plant: str
    solver: str
    seed: int
    cycles: list[CycleResult]
    wall_s: float
    skipped: list[str] = field(default_factory=list)

    @property
    def same(self) -> int:
        return sum(c.compared and c.same for c in self.cycles)

    @property
    def different(self) -> int:
        return sum(c.compared and not c.same for c in self.cycles)

    @property
    def all_valid(self) -> bool:
        return all(c.validation_ok for c in self.cycles)


def _cmd_key(c):
    """What a command decides: hold flag and the timed cells."""
    return (bool(c.hold), tuple((round(w.stamp_s, 6), int(w.cell)) for w in c.waypoints))


def _short(value, n: int = 80) -> str:
    """``value`` for a message, shortened (a corrupt bag may hold anything)."""
    r = reprlib.Repr()
    r.maxstring = r.maxother = n
    r.maxlevel = 3
    return r.repr(value)


def _recorded_meta(bag, msgs) -> dict:
    """The recorder's JSON object on ``/bag/meta``, its fields' types checked."""
    meta_msgs = [m for m in msgs if m.topic == META_TOPIC]
    try:
        meta = json.loads(meta_msgs[0].data.data)
    except (IndexError, ValueError, RecursionError) as exc:
        raise BagError(f"{bag}: {META_TOPIC} does not hold the recorder's JSON "
                       f"({type(exc).__name__}: {_short(str(exc), 200)})") from None
    if not isinstance(meta, dict):
        raise BagError(f"{bag}: {META_TOPIC} holds {_short(meta)}, not the recorder's JSON "
                       "object")
    if not isinstance(meta.get("plant"), str) or not meta["plant"]:
        raise BagError(f"{bag}: {META_TOPIC}: 'plant' = {_short(meta.get('plant'))} is not "
                       "the name of the plant it was recorded on")
    for key, kind in (("plant_file", str), ("planner", dict)):
        if key in meta and not isinstance(meta[key], kind):
            raise BagError(f"{bag}: {META_TOPIC}: {key!r} = {_short(meta[key])} is not "
                           f"{'a string' if kind is str else 'an object'}")
    prefix = meta.get("planner", {}).get("agv_topic_prefix", "/agv")
    if not isinstance(prefix, str):
        raise BagError(f"{bag}: {META_TOPIC}: planner 'agv_topic_prefix' = {_short(prefix)} "
                       "is not a string")
    return meta


def load_inputs(bag: str | Path, plant: str | None = None):
    """(meta, plant, plant path, messages) of a recorded fleet bag; checks it fits ``plant``
    (a name or file; None: the one recorded).

    Raises:
        BagError: the bag is unusable (unreadable, a recorder's field missing or of the
            wrong type, recorded on another plant than ``plant``, or its plant is not here).
        PlantFileError: the plant file (given, or recorded and found) does not load.
    """
    from ..core.plant import PlantFileError, load_plant
    from ..core.plant_files import find_plant as resolve_plant_file

    msgs = list(read_bag(bag, require=[META_TOPIC, TASK_TOPIC, STATUS_TOPIC]))
    meta = _recorded_meta(bag, msgs)
    recorded = meta["plant"]
    if plant:
        plant_path = resolve_plant_file(plant)
    else:
        plant_path = Path(meta.get("plant_file", ""))
        try:
            found = bool(meta.get("plant_file")) and plant_path.is_file()
        except (OSError, ValueError):  # a name too long, or with a NUL byte
            found = False
        if not found:  # recorded elsewhere: the shipped plant of that name
            try:
                plant_path = resolve_plant_file(recorded.removesuffix("_plant"))
            except PlantFileError as exc:
                raise BagError(f"{bag}: recorded on plant {recorded!r} "
                               f"({_short(meta.get('plant_file', ''))}), which is not here "
                               f"({exc.problem}); give the plant to replay on") from None
    pl = load_plant(plant_path)
    if pl.name != recorded:
        raise BagError(f"{bag}: recorded on plant {recorded!r}, but replay was given plant "
                       f"{pl.name!r} ({plant_path}); replay it on the plant it was recorded on")
    ids = {f.agv_id for f in pl.fleet}
    prefix = meta.get("planner", {}).get("agv_topic_prefix", "/agv")
    for m in msgs:
        if m.topic.startswith(prefix + "/"):
            a = m.topic[len(prefix) + 1:].split("/")[0]
            if a not in ids:
                raise BagError(f"{bag}: topic {m.topic!r} is for AGV {a!r}, not in plant "
                               f"{pl.name!r}'s fleet {sorted(ids)}: wrong plant?")
    if not any(m.topic.endswith("/route_command") for m in msgs):
        raise BagError(f"{bag}: no route commands recorded; nothing to compare with")
    return meta, pl, plant_path, msgs


@dataclass
class Epoch:
    """One planner's lifetime in a bag (a restart starts a new one)."""

    index: int
    start_ns: int  # bag time of its first status (cycle 0)
    start_s: float  # its clock then (plant time; 0 before the first /clock)
    cmds: dict = field(default_factory=lambda: defaultdict(list))  # cycle -> [CommandSpec]
    status: dict = field(default_factory=dict)  # cycle -> PlannerStatus message


@dataclass
class BagInputs:
    """A fleet bag split into what the planner heard and what it decided."""

    meta: dict
    plant: object
    plant_path: Path
    epochs: list[Epoch]
    # in bag order: (bag time, AGV, StateReport, message) and (bag time, TaskSpec, message)
    states: list[tuple[int, str, object, object]]
    tasks: list[tuple[int, object, object]]
    clock_s: list[float]  # recorded /clock values, sorted, unique


def parse_bag(bag: str | Path, plant: str | None = None, prefix: str | None = None
              ) -> BagInputs:
    """Read a fleet bag into :class:`BagInputs`.

    Raises:
        BagError, PlantFileError: see :func:`load_inputs`.
    """
    from ..control.messages import CommandSpec, StateReport, TaskSpec, WaypointSpec

    meta, pl, plant_path, msgs = load_inputs(bag, plant)
    prefix = prefix or meta.get("planner", {}).get("agv_topic_prefix", "/agv")
    epochs: list[Epoch] = []
    for m in msgs:
        if m.topic == STATUS_TOPIC and int(m.data.cycle) == 0:
            epochs.append(Epoch(len(epochs), m.timestamp_ns, _s(m.data.header.stamp)))
    if not epochs:
        raise BagError(f"{bag}: no planner start (status with cycle 0) recorded")
    starts = [e.start_ns for e in epochs]

    def epoch_of(t_ns: int) -> Epoch | None:
        k = None
        for i, s in enumerate(starts):
            if s <= t_ns:
                k = i
        return None if k is None else epochs[k]

    states, tasks, clock = [], [], set()
    for m in msgs:
        if m.topic == TASK_TOPIC:
            d = m.data
            tasks.append((m.timestamp_ns, TaskSpec(d.task_id, d.agv_id, tuple(d.stations),
                                                   bool(d.loop), d.route), d))
        elif m.topic == "/clock":
            clock.add(_s(m.data.clock))
        elif m.topic.endswith("/state"):
            d, q = m.data, m.data.pose.orientation
            a = m.topic[len(prefix) + 1:].split("/")[0]
            states.append((m.timestamp_ns, a, StateReport(
                d.agv_id, _s(d.header.stamp), float(d.pose.position.x),
                float(d.pose.position.y), float(d.speed_mps), int(d.status),
                (float(q.x), float(q.y), float(q.z), float(q.w)), d.task_id), d))
        elif (e := epoch_of(m.timestamp_ns)) is None:
            continue
        elif m.topic.endswith("/route_command"):
            d = m.data
            wps = tuple(WaypointSpec(_s(w.stamp), float(w.position.x), float(w.position.y),
                                     int(w.cell)) for w in d.waypoints)
            e.cmds[int(d.plan_id)].append(CommandSpec(
                d.agv_id, int(d.plan_id), _s(d.header.stamp), wps, _s(d.valid_for),
                bool(d.hold), d.header.frame_id))
        elif m.topic == STATUS_TOPIC and int(m.data.cycle) > 0:
            e.status[int(m.data.cycle)] = m.data
    return BagInputs(meta, pl, plant_path, epochs, states, tasks, sorted(clock))


def recorded_inputs(st) -> dict[str, tuple[float | None, str]] | None:
    """AGV -> (newest state stamp heard or None, task id) from a status message; None when
    the bag's planner did not publish its inputs."""
    ids = list(getattr(st, "input_agvs", []) or [])
    if not ids:
        return None
    stamps = list(st.input_state_stamps_s)
    return {a: (None if t < 0 else float(t), k)
            for a, t, k in zip(ids, stamps, st.input_task_ids)}


class InputFeed:
    """Which recorded states and tasks a planner of one epoch is given, in order.

    With the inputs the planner published in its status (``input_*`` fields), exactly what
    it had heard: an AGV's states up to the stamp it reported, and from its first report in
    this epoch on (a restarted planner hears an AGV only once DDS has matched them); each
    task once it shows in the inputs. Bags without those fields: everything stamped up to the
    cycle instant (and every task recorded by then).
    """

    def __init__(self, data: BagInputs, epoch: Epoch):
        self.data, self.epoch = data, epoch
        self._fed_state: dict[str, float] = {}
        self._si = 0
        self._ti = 0
        self._prev_t = epoch.start_s - EPS
        self._by_agv: dict[str, list] = defaultdict(list)  # bag order per AGV
        for e in data.states:
            self._by_agv[e[1]].append(e)
        self._ptr: dict[str, int] = {}

    def due(self, t: float, st, task_of) -> tuple[list, list]:
        """(task entries, state entries) of :class:`BagInputs` to give, in this order, before
        the cycle at instant ``t`` whose recorded status is ``st``; ``task_of(agv)`` is the
        task id the planner holds now."""
        inputs = recorded_inputs(st) if st is not None else None
        tasks, states = [], []
        if inputs is None:
            t_ns = int(round(t * 1e9))
            while self._ti < len(self.data.tasks) and (
                    self.data.tasks[self._ti][0] <= max(t_ns, self.epoch.start_ns)):
                tasks.append(self.data.tasks[self._ti])
                self._ti += 1
            while self._si < len(self.data.states):
                entry = self.data.states[self._si]
                if entry[0] < self.epoch.start_ns:
                    self._si += 1
                    continue
                if entry[2].stamp_s > t + EPS:
                    break
                states.append(entry)
                self._si += 1
            return tasks, states
        for a, (_, task_id) in inputs.items():
            if task_id and task_of(a) != task_id:
                found = [e for e in self.data.tasks
                         if e[1].agv_id == a and e[1].task_id == task_id]
                if not found:
                    raise BagError(f"{self.data.plant_path}: the planner had task {task_id!r} "
                                   f"for {a}, but the bag has no such task message")
                tasks.append(found[-1])
        for a, (stamp, _) in inputs.items():
            if stamp is None:
                continue
            lo = self._fed_state.get(a, self._prev_t)
            mine, i = self._by_agv.get(a, []), self._ptr.get(a, 0)
            while i < len(mine) and mine[i][2].stamp_s <= stamp + EPS:
                e = mine[i]
                if e[2].stamp_s > lo + EPS and e[0] >= self.epoch.start_ns:
                    states.append(e)
                i += 1
            self._ptr[a] = i
            self._fed_state[a] = max(lo, stamp)
        self._prev_t = t
        return tasks, states


def recorded_planner(bag, plant):
    """(bag inputs, planner parameters, planner config, cells) as recorded in ``bag``.

    Raises:
        BagError: see :func:`load_inputs`; also recorded planner parameters that are refused.
        PlantFileError: see :func:`load_inputs`.
    """
    from ..control.params import planner_config_from_params
    from ..core.cells import CellGraph

    data = parse_bag(bag, plant)
    params = dict(data.meta.get("planner", {}))
    params["plant_file"] = str(data.plant_path)
    try:
        cfg = planner_config_from_params(params, data.plant.params,
                                         [f.agv_id for f in data.plant.fleet])
    except (TypeError, ValueError) as exc:
        raise BagError(f"{bag}: the planner parameters recorded on {META_TOPIC} are refused: "
                       f"{exc}") from None
    return data, params, cfg, CellGraph(data.plant, cfg.planning.cell_length_m)


def replay(bag: str | Path, plant: str | None = None, progress=None) -> ReplayResult:
    """Replay ``bag`` offline; see the module doc."""
    from ..core.routes import RouteDatabase

    t_wall = time.perf_counter()
    data, params, cfg, cells = recorded_planner(bag, plant)
    pl = data.plant
    routes = RouteDatabase(cells)

    results: list[CycleResult] = []
    skipped: list[str] = []
    for ep in data.epochs:
        _replay_epoch(data, ep, cfg, cells, routes, results, skipped, progress)
    return ReplayResult(str(bag), pl.name, cfg.solver, cfg.seed, results,
                        time.perf_counter() - t_wall, skipped)


def _replay_epoch(data: BagInputs, ep: Epoch, cfg, cells, routes, results: list[CycleResult],
                  skipped: list[str], progress) -> None:
    """Replay one epoch (one planner's lifetime in the bag) with a fresh planner; append each
    cycle's result to ``results`` (and pass it to ``progress``) or why it was skipped to
    ``skipped``."""
    from ..control.factory import make_fleet_manager
    from ..control.task_desk import TaskDesk

    manager = make_fleet_manager(cfg, data.plant, cells, routes)  # a fresh planner per epoch
    desk = TaskDesk(manager)
    feed = InputFeed(data, ep)

    def task_of(a):
        tr = manager.tracker.tracks.get(a)
        return tr.task.task_id if tr is not None and tr.task is not None else ""

    try:
        for cycle in sorted(set(ep.cmds) | set(ep.status)):
            res = _replay_cycle(manager, desk, feed, task_of, ep, cycle, cfg, cells)
            if isinstance(res, str):
                skipped.append(f"epoch {ep.index} cycle {cycle}: {res}")
                continue
            results.append(res)
            if progress:
                progress(results[-1])
    finally:
        manager.shutdown()


def _replay_cycle(manager, desk, feed: InputFeed, task_of, ep: Epoch, cycle: int, cfg,
                  cells) -> CycleResult | str:
    """Feed the inputs due at one recorded cycle, plan it, build its commands as the node
    does, compare them with the recorded ones, and hand out what the AGVs were told.

    Returns:
        The cycle's result, or why it was skipped.
    """
    from ..control.messages import build_commands

    rec = ep.cmds.get(cycle)
    st = ep.status.get(cycle)
    t = getattr(st, "cycle_instant_s", 0.0) if st is not None else 0.0
    t = t or (rec[0].stamp_s if rec else None)
    if t is None:
        return "its instant is not recorded"
    _feed(desk, *feed.due(t, st, task_of), t)
    desk.step(t, desk.unavailable(t, cfg.stale_after_s))  # as the node does, each cycle
    if st is not None and not st.agv_count:
        return "no plan: no AGV state"
    out = manager.plan_cycle(t, cycle, stale_after_s=cfg.stale_after_s,
                             deadline_s=cfg.deadline_s,
                             require_all=cfg.require_all_agvs).outcome
    if out is None:
        return "no plan: no usable AGV state"
    cmds = [c for c in build_commands(out.plan, t, cells, cfg.planning.dt_s,
                                      cfg.command_validity_s, cycle, cfg.frame_id)
            if not manager.is_ghost(c.agv_id)]  # the node publishes none for those either
    got = {c.agv_id for c in rec or ()}
    if cycle == max(set(ep.cmds) | set(ep.status)) and got < {c.agv_id for c in cmds}:
        return ("the bag ends before this cycle's commands were all recorded (the recorder "
                f"stopped: {len(got)} of {len(cmds)})")
    note, diffs = "", []
    if st is not None and st.backend == "previous":  # the node's late plan
        manager.discard()
        note = "ready late, not published by the planner: replayed and discarded"
    elif rec:
        diffs = compare_commands(rec, cmds)
        manager.hand_out(out.plan, rec)  # what the AGVs were actually told
    else:
        manager.hand_out(out.plan, cmds)
        note = ("published, but not in the bag (the recorder had not matched the "
                "planner's publishers yet): nothing to compare")
    return CycleResult(
        ep.index, cycle, t, not diffs, bool(out.validation_ok), out.solve_wall_s,
        out.fallback, "" if st is None else st.fallback, diffs,
        compared=not note, note=note)


def check_commands(cmds, cells, cfg) -> tuple[bool, str]:
    """Independent safety check of one cycle's received route commands: every AGV's timed
    cells as a plan for :class:`~agv_fleet_manager.core.validator.PlanValidator` (moves
    along lanes within the speed limit; the safety distance at every step and half step)."""
    import numpy as np

    from ..core.types import AgvSnapshot, FleetSnapshot
    from ..core.validator import PlanValidator

    if not cmds:
        return True, "no commands"
    lens = {len(c.waypoints) for c in cmds}
    if len(lens) != 1 or 0 in lens:
        return False, f"commands of one cycle have {sorted(lens)} waypoints"
    traj = np.array([[w.cell for w in c.waypoints] for c in cmds], dtype=np.int64)
    snap = FleetSnapshot(tuple(AgvSnapshot(c.agv_id, tuple(int(x) for x in row), True)
                               for c, row in zip(cmds, traj)))
    v = PlanValidator(cells, cfg.safety_distance_m, cfg.speed_mps, cfg.dt_s)
    res = v.validate(snap, traj, allow_preexisting=True)
    return res.ok, res.summary()


def _feed(desk, tasks, states, t_s: float) -> None:
    """The inputs due at instant ``t_s``, as the node takes them: tasks through the desk."""
    for _, task, _ in tasks:
        desk.submit(task, t_s)
    for _, a, r, _ in states:
        desk.manager.report_state(r, a)


def compare_commands(recorded, replayed) -> list[str]:
    """Per AGV, where the recorded and the replayed commands decide differently."""
    mine = {c.agv_id: _cmd_key(c) for c in replayed}
    theirs = {c.agv_id: _cmd_key(c) for c in recorded}
    return [f"{a}: recorded {theirs.get(a)} replayed {mine.get(a)}"
            for a in sorted(set(mine) | set(theirs)) if mine.get(a) != theirs.get(a)]


def format_result(r: ReplayResult, verbose: bool = False) -> str:
    lines = [f"replay {r.bag}: plant {r.plant}, solver {r.solver}, seed {r.seed}"]
    for c in r.cycles:
        lines.append(f"  epoch {c.epoch} cycle {c.cycle:3d} t={c.t_s:8.2f} s  "
                     f"{('same' if c.same else 'DIFFERENT') if c.compared else '-'}  validator "
                     f"{'ok' if c.validation_ok else 'FAILED'}  solve {1e3 * c.solve_s:7.1f} ms"
                     + (f"  fallback: {c.fallback}" if c.fallback else "")
                     + (f"  recorded fallback: {c.recorded_fallback}"
                        if c.recorded_fallback else ""))
        if c.note:
            lines.append(f"      {c.note}")
        if verbose:
            lines += [f"      {d}" for d in c.differences]
    lines += [f"  skipped: {s}" for s in r.skipped]
    n = len(r.cycles)
    solve = [c.solve_s for c in r.cycles] or [math.nan]
    lines.append(f"  {n} cycles: {r.same} same, {r.different} different, "
                 f"{n - r.same - r.different} not compared; validator "
                 f"{'ok on all' if r.all_valid else 'FAILED on some'}; solve max "
                 f"{1e3 * max(solve):.1f} ms; replay {r.wall_s:.2f} s wall")
    return "\n".join(lines)
