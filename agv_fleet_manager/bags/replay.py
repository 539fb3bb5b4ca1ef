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
"""

from __future__ import annotations

import json
import math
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
        return sum(c.same for c in self.cycles)

    @property
    def all_valid(self) -> bool:
        return all(c.validation_ok for c in self.cycles)


def _cmd_key(c):
    """What a command decides: hold flag and the timed cells."""
    return (bool(c.hold), tuple((round(w.stamp_s, 6), int(w.cell)) for w in c.waypoints))


def load_inputs(bag: str | Path, plant: str | None = None):
    """(meta, messages) of a recorded fleet bag; checks it fits ``plant`` (a name or file)."""
    from ..core.plant import load_plant
    from ..ros.config import resolve_plant_file

    msgs = list(read_bag(bag, require=[META_TOPIC, TASK_TOPIC, STATUS_TOPIC]))
    meta_msgs = [m for m in msgs if m.topic == META_TOPIC]
    try:
        meta = json.loads(meta_msgs[0].data.data)
    except (IndexError, ValueError) as exc:
        raise BagError(f"{bag}: {META_TOPIC} does not hold the recorder's JSON ({exc})") \
            from None
    recorded = meta.get("plant")
    plant_path = resolve_plant_file(plant) if plant else Path(meta.get("plant_file", ""))
    if not plant and not plant_path.exists():
        plant_path = resolve_plant_file(recorded.removesuffix("_plant"))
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


def replay(bag: str | Path, plant: str | None = None, progress=None) -> ReplayResult:
    """Replay ``bag`` offline; see the module doc."""
    from ..control.factory import make_controller
    from ..core.cells import CellGraph
    from ..core.routes import RouteDatabase
    from ..ros.config import planner_config_from_params
    from ..ros.planner_logic import (
        CommandSpec,
        FleetTracker,
        PlanningCycle,
        StateReport,
        TaskSpec,
        WaypointSpec,
        build_commands,
    )

    t_wall = time.perf_counter()
    meta, pl, plant_path, msgs = load_inputs(bag, plant)
    params = dict(meta.get("planner", {}))
    params["plant_file"] = str(plant_path)
    fleet_ids = [f.agv_id for f in pl.fleet]
    cfg = planner_config_from_params(params, pl.params, fleet_ids)
    cells = CellGraph(pl, cfg.planning.cell_length_m)
    routes = RouteDatabase(cells)
    prefix = cfg.agv_topic_prefix

    # Inputs and recorded decisions, split into planner epochs (restart: status cycle 0).
    epochs: list[dict] = []
    tasks: list[tuple[int, TaskSpec]] = []
    for m in msgs:
        if m.topic == STATUS_TOPIC and int(m.data.cycle) == 0:
            epochs.append({"start_ns": m.timestamp_ns, "states": [], "cmds": defaultdict(list),
                           "status": {}})
    if not epochs:
        raise BagError(f"{bag}: no planner start (status with cycle 0) recorded")
    starts = [e["start_ns"] for e in epochs]

    def epoch_of(t_ns: int) -> dict | None:
        k = None
        for i, s in enumerate(starts):
            if s <= t_ns:
                k = i
        return None if k is None else epochs[k]

    for m in msgs:
        if m.topic == TASK_TOPIC:
            d = m.data
            tasks.append((m.timestamp_ns, TaskSpec(d.task_id, d.agv_id, tuple(d.stations),
                                                   bool(d.loop), d.route)))
            continue
        e = epoch_of(m.timestamp_ns)
        if m.topic.endswith("/state"):
            d, q = m.data, m.data.pose.orientation
            a = m.topic[len(prefix) + 1:].split("/")[0]
            r = StateReport(d.agv_id, _s(d.header.stamp), float(d.pose.position.x),
                            float(d.pose.position.y), float(d.speed_mps), int(d.status),
                            (float(q.x), float(q.y), float(q.z), float(q.w)), d.task_id)
            for ep in epochs:  # a planner started later still gets it if it was running
                if ep["start_ns"] <= m.timestamp_ns:
                    ep["states"].append((a, r))
            continue
        if e is None:
            continue
        if m.topic.endswith("/route_command"):
            d = m.data
            wps = tuple(WaypointSpec(_s(w.stamp), float(w.position.x), float(w.position.y),
                                     int(w.cell)) for w in d.waypoints)
            e["cmds"][int(d.plan_id)].append(CommandSpec(
                d.agv_id, int(d.plan_id), _s(d.header.stamp), wps, _s(d.valid_for),
                bool(d.hold), d.header.frame_id))
        elif m.topic == STATUS_TOPIC and int(m.data.cycle) > 0:
            e["status"][int(m.data.cycle)] = m.data

    results: list[CycleResult] = []
    skipped: list[str] = []
    for k, ep in enumerate(epochs):
        tracker = FleetTracker(cells, routes, cfg.agv_ids, cfg.planning,
                               cfg.off_plant_tolerance_m)
        ctl = make_controller(cfg.solver, pl, cells, cfg.planning, seed=cfg.seed,
                              time_limit_s=cfg.time_limit_s, backup=cfg.backup_solver or None,
                              zone_radius_m=cfg.zone_radius_m)
        runner = PlanningCycle(ctl, cells, cfg.planning)
        states = ep["states"]
        si = 0
        fed_tasks = 0
        last = max(list(ep["cmds"]) + list(ep["status"]) + [0])
        try:
            for cycle in range(1, last + 1):
                rec = ep["cmds"].get(cycle)
                st = ep["status"].get(cycle)
                if not rec:
                    why = ("no plan: no AGV state" if st is not None and not st.agv_count
                           else "not published (late)" if st is not None else "not recorded")
                    skipped.append(f"epoch {k} cycle {cycle}: {why}")
                    if st is not None and st.agv_count:
                        # the node ran it but discarded it: its controller state moved on;
                        # the instant is unknown here, so replay cannot follow exactly
                        skipped[-1] += " (controller state may diverge from here)"
                    continue
                t = rec[0].stamp_s
                t_ns = int(round(t * 1e9))
                while fed_tasks < len(tasks) and (tasks[fed_tasks][0] <= t_ns
                                                  or tasks[fed_tasks][0] <= ep["start_ns"]):
                    tracker.set_task(tasks[fed_tasks][1])
                    fed_tasks += 1
                while si < len(states) and states[si][1].stamp_s <= t + EPS:
                    tracker.update_state(states[si][1], states[si][0])
                    si += 1
                snap = tracker.snapshot(t, cycle, cfg.stale_after_s)
                if snap.missing and cfg.require_all_agvs:
                    out = runner.hold(snap.snapshot, "missing " + ", ".join(snap.missing))
                else:
                    out = runner.run(snap.snapshot, cfg.deadline_s)
                cmds = build_commands(out.plan, t, cells, cfg.planning.dt_s,
                                      cfg.command_validity_s, cycle, cfg.frame_id)
                mine = {c.agv_id: _cmd_key(c) for c in cmds}
                theirs = {c.agv_id: _cmd_key(c) for c in rec}
                diffs = [f"{a}: recorded {theirs.get(a)} replayed {mine.get(a)}"
                         for a in sorted(set(mine) | set(theirs)) if mine.get(a) != theirs.get(a)]
                tracker.note_commands(rec)  # what the AGVs were actually told
                results.append(CycleResult(
                    k, cycle, t, not diffs, bool(out.validation_ok), out.solve_wall_s,
                    out.fallback, "" if st is None else st.fallback, diffs))
                if progress:
                    progress(results[-1])
        finally:
            runner.shutdown()
    return ReplayResult(str(bag), pl.name, cfg.solver, cfg.seed, results,
                        time.perf_counter() - t_wall, skipped)


def format_result(r: ReplayResult, verbose: bool = False) -> str:
    lines = [f"replay {r.bag}: plant {r.plant}, solver {r.solver}, seed {r.seed}"]
    for c in r.cycles:
        lines.append(f"  epoch {c.epoch} cycle {c.cycle:3d} t={c.t_s:8.2f} s  "
                     f"{'same' if c.same else 'DIFFERENT'}  validator "
                     f"{'ok' if c.validation_ok else 'FAILED'}  solve {1e3 * c.solve_s:7.1f} ms"
                     + (f"  fallback: {c.fallback}" if c.fallback else "")
                     + (f"  recorded fallback: {c.recorded_fallback}"
                        if c.recorded_fallback else ""))
        if verbose:
            lines += [f"      {d}" for d in c.differences]
    lines += [f"  skipped: {s}" for s in r.skipped]
    n = len(r.cycles)
    solve = [c.solve_s for c in r.cycles] or [math.nan]
    lines.append(f"  {n} cycles: {r.same} same, {n - r.same} different; validator "
                 f"{'ok on all' if r.all_valid else 'FAILED on some'}; solve max "
                 f"{1e3 * max(solve):.1f} ms; replay {r.wall_s:.2f} s wall")
    return "\n".join(lines)
