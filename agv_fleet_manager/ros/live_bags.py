"""Bags with live ROS 2 nodes, as separate processes (the offline side, which needs no ROS,
is :mod:`agv_fleet_manager.bags`).

:func:`record_demo` (``agv-fleet record``): runs the demo fleet (:mod:`.demo`) plus a
``bag_recorder`` node (:mod:`.recorder_node`) and writes every fleet topic to a rosbag2 bag
(MCAP by default, sqlite3 on request). Faults for test bags: ``kill_agv_at_s`` kills one mock
AGV process at that plant time (it goes silent); ``restart_planner_at_s`` kills the planner
there and starts a new one.

:func:`replay_live` (``agv-fleet replay BAG --live``): reruns a recorded bag through a live
``planner`` node fed by a ``replay_driver`` node (:mod:`.replay_driver_node`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import yaml

from ..bags.io import STORAGES, BagError
from ..bags.replay import (
    CycleResult,
    Epoch,
    ReplayResult,
    check_commands,
    compare_commands,
    recorded_planner,
)
from ..control.messages import CommandSpec, WaypointSpec
from ..core.plant import load_plant
from . import env as ros_env
from . import processes
from .config import resolve_plant_file


def _planner_meta(solver: str, seed: int) -> dict:
    params: dict = {}
    f = ros_env.params_file("planner")
    if f is not None:
        params = dict(yaml.safe_load(f.read_text())["planner"]["ros__parameters"])
    params.update(solver=solver, seed=int(seed))
    params.pop("plant_file", None)
    return {"planner": params}


def record_demo(bag: str | Path, *, plant: str = "paper", solver: str = "sa",
                duration_s: float = 60.0, seed: int = 0, storage: str = "mcap",
                step_s: float = 0.5, kill_agv: str | None = None,
                kill_agv_at_s: float | None = None,
                restart_planner_at_s: float | None = None, domain_id: int | None = None,
                timeout_s: float = 600.0, log_dir: str | None = None) -> dict:
    """Record ``duration_s`` of plant time of the demo into ``bag``; returns run facts.

    Raises:
        RuntimeError: ROS not importable, a node died, or no report within ``timeout_s``.
        BagError: ``storage`` unknown, or ``bag`` exists already.
        ValueError: ``kill_agv`` is not in the plant's fleet.
    """
    bag, plant_path, pl, agv_ids, kill_agv = _record_inputs(bag, plant, storage, kill_agv,
                                                            kill_agv_at_s)
    env, logs = processes.prepare_run(domain_id, log_dir, "agv_fleet_record_")
    fleet = processes.Fleet(log_dir=logs)
    sim = processes.ros_params(use_sim_time=True, plant_file=str(plant_path))
    meta = _planner_meta(solver, seed)
    meta_file = logs / "bag_meta.json"
    meta_file.write_text(json.dumps(meta))
    events: list[dict] = []
    t_wall = time.monotonic()
    try:
        fleet.start("bag_recorder", ros_env.node_command(
            "recorder_node", *sim, *processes.ros_params(
                bag_path=str(bag), storage=storage, meta_file=str(meta_file))), env)
        mon = processes.start_nodes(fleet, env, plant=str(plant_path), agv_ids=agv_ids,
                               solver=solver, duration_s=duration_s, agvs_per_process=1,
                               seed=seed)
        lines = processes.JsonLines(mon.popen.stdout)
        processes.wait_event(lines, fleet, lambda e: e.get("event") == "watching", timeout_s,
                        "the monitor to see every AGV")
        n_sim = len(agv_ids) + 4  # + planner, dispatcher, monitor, recorder
        processes.start_clock(fleet, env, plant=str(plant_path), n_sim_nodes=n_sim, step_s=step_s)
        on_event = _fault_injector(fleet, env, sim, solver=solver, seed=seed,
                                   kill_agv=kill_agv, kill_agv_at_s=kill_agv_at_s,
                                   restart_planner_at_s=restart_planner_at_s, events=events)
        report = processes.wait_event(lines, fleet, _recording_done(duration_s), timeout_s,
                                      "the final report", on_event=on_event)
    finally:
        fleet.stop()
    if report.get("event") != "report":
        report = {}
    return {"bag": str(bag), "plant": pl.name, "solver": solver, "seed": seed,
            "duration_s": duration_s, "wall_s": time.monotonic() - t_wall, "events": events,
            "collisions": report.get("collisions"), "cycles": report.get("cycles"),
            "log_dir": str(logs)}


def _recording_done(duration_s: float):
    """The end of :func:`record_demo`'s run, as a predicate on monitor events: the monitor's
    final report, or, when it cannot give one (a killed AGV never reports the window's end),
    the first planner status after the monitor's window: ``duration_s`` from the first motion
    command (the monitor's own rule). Not from plant time 0: a planner that has not heard
    every AGV yet when the clock starts holds them all for its first cycles."""
    first_motion: list[float] = []

    def done(ev: dict) -> bool:
        kind = ev.get("event")
        if kind == "report" and ev.get("final"):
            return True
        if kind == "command" and not ev.get("hold") and not first_motion:
            first_motion.append(float(ev["t"]))
        return (kind == "status" and bool(first_motion)
                and ev.get("t", 0.0) > first_motion[0] + duration_s + 1e-6)

    return done


def _record_inputs(bag: str | Path, plant: str, storage: str, kill_agv: str | None,
                   kill_agv_at_s: float | None):
    """Check :func:`record_demo`'s arguments: (the bag's absolute path, the plant file, the
    plant, its fleet's AGV ids, the AGV to kill: ``kill_agv``, default the fleet's last).

    Raises:
        BagError: ``storage`` unknown, or ``bag`` exists already.
        ValueError: ``kill_agv`` is not in the plant's fleet.
    """
    if storage not in STORAGES:
        raise BagError(f"storage must be one of {STORAGES}, got {storage!r}")
    bag = Path(bag).resolve()
    if bag.exists():
        raise BagError(f"{bag}: exists already; choose a new bag path")
    plant_path = resolve_plant_file(plant)
    pl = load_plant(plant_path)
    agv_ids = [f.agv_id for f in pl.fleet]
    if kill_agv_at_s is not None:
        kill_agv = kill_agv or agv_ids[-1]
        if kill_agv not in agv_ids:
            raise ValueError(f"kill_agv {kill_agv!r} is not in the fleet {agv_ids}")
    return bag, plant_path, pl, agv_ids, kill_agv


def _fault_injector(fleet: processes.Fleet, env: dict, sim: list[str], *, solver: str, seed: int,
                    kill_agv: str | None, kill_agv_at_s: float | None,
                    restart_planner_at_s: float | None, events: list[dict]):
    """The monitor-event callback of :func:`record_demo` that injects its faults once the
    plant time reaches them: kills mock AGV ``kill_agv``'s process (it goes silent), or kills
    the planner and starts a new one; each fault done is appended to ``events``."""
    todo = []
    if kill_agv_at_s is not None:
        todo.append((kill_agv_at_s, "kill_agv"))
    if restart_planner_at_s is not None:
        todo.append((restart_planner_at_s, "restart_planner"))
    todo.sort()

    def on_event(ev):
        if not todo or ev.get("event") != "status" or "t" not in ev:
            return
        if ev["t"] >= todo[0][0]:
            _, what = todo.pop(0)
            if what == "kill_agv":
                fleet.get(f"mock_agv_{kill_agv}").popen.kill()
                fleet.procs = [p for p in fleet.procs if p.name != f"mock_agv_{kill_agv}"]
            else:
                p = fleet.get("planner")
                p.popen.kill()
                p.popen.wait(timeout=10)
                fleet.procs.remove(p)
                fleet.start("planner", ros_env.node_command(
                    "planner_node", *processes.params_file_args("planner"), *sim,
                    *processes.ros_params(solver=solver, seed=seed)), env)
            events.append({"what": what, "plant_t": ev["t"]})

    return on_event


def replay_live(bag: str | Path, plant: str | None = None, *, domain_id: int | None = None,
                timeout_s: float = 600.0, progress=None, log_dir: str | None = None
                ) -> ReplayResult:
    """Replay ``bag`` through live topics: per planner epoch, a fresh ``planner`` node
    (``use_sim_time``, the recorded parameters) and a ``replay_driver`` node that feeds it
    the recorded inputs in lockstep (:mod:`agv_fleet_manager.ros.replay_driver_node`). Each
    cycle's received commands are compared with the recorded ones and checked with the
    independent validator; solve time is the planner's reported one.

    Raises:
        RuntimeError: ROS not importable, a node died, or no answer within ``timeout_s``.
        BagError: the bag cannot be replayed.
    """
    t_wall = time.perf_counter()
    data, params, cfg, cells = recorded_planner(bag, plant)
    pl = data.plant
    env, logs = processes.prepare_run(domain_id, log_dir, "agv_fleet_replay_")
    pfile = logs / "planner_params.yaml"
    pfile.write_text(yaml.safe_dump({"planner": {"ros__parameters": {
        **{k: v for k, v in params.items() if v is not None and v != []},
        "use_sim_time": True}}}))
    results: list[CycleResult] = []
    skipped: list[str] = []
    deadline = time.monotonic() + timeout_s
    for ep in data.epochs:
        fleet = processes.Fleet(log_dir=logs)
        try:
            fleet.start(f"planner_{ep.index}", ros_env.node_command(
                "planner_node", "--params-file", str(pfile)), env)
            drv = fleet.start(f"replay_driver_{ep.index}", ros_env.node_command(
                "replay_driver_node", *processes.ros_params(
                    bag_path=str(Path(bag).resolve()), plant_file=str(data.plant_path),
                    epoch=ep.index)), env, pipe=True)
            lines = processes.JsonLines(drv.popen.stdout)
            for ev in _cycle_events(lines, fleet, deadline, bag, ep.index, timeout_s, logs):
                res = _live_cycle(ev, ep, cells, cfg)
                if isinstance(res, str):
                    skipped.append(f"epoch {ep.index} cycle {ev['cycle']}: {res}")
                    continue
                results.append(res)
                if progress:
                    progress(results[-1])
        finally:
            fleet.stop()
    return ReplayResult(str(bag), pl.name, cfg.solver, cfg.seed, results,
                        time.perf_counter() - t_wall, skipped)


def _cycle_events(lines: processes.JsonLines, fleet: processes.Fleet, deadline: float,
                  bag: str | Path, epoch: int, timeout_s: float, logs: Path):
    """The replay driver's ``cycle`` events of one epoch, until its ``done`` event.

    Raises:
        RuntimeError: past ``deadline`` (``time.monotonic()``), the driver ended first, or
            it reported an error.
    """
    while True:
        left = deadline - time.monotonic()
        try:
            ev = lines.get(timeout_s=max(0.1, left))
        except Exception:  # noqa: BLE001 - queue.Empty: out of time
            raise RuntimeError(f"live replay of {bag} took longer than {timeout_s} s"
                               f" (logs in {logs})") from None
        if ev is None:
            dead = [f"{p.name} (exit {p.popen.poll()}): {processes.log_tail(p.log, 5)}"
                    for p in fleet.dead()]
            raise RuntimeError(f"the replay driver ended without finishing epoch "
                               f"{epoch}; {dead or 'no process died'} (logs in "
                               f"{logs})")
        if ev.get("event") == "error":
            raise RuntimeError(f"live replay of {bag}, epoch {epoch}: "
                               f"{ev['error']} (logs in {logs})")
        if ev.get("event") == "done":
            return
        if ev.get("event") == "cycle":
            yield ev


def _live_cycle(ev: dict, ep: Epoch, cells, cfg) -> CycleResult | str:
    """One cycle event of the replay driver: the planner's received commands, compared with
    the recorded ones (``ep.cmds``) and checked with the independent validator.

    Returns:
        The cycle's result, or why it was skipped.
    """
    cycle, t, st = ev["cycle"], ev["t"], ev["status"]
    got = [CommandSpec(c["agv_id"], c["plan_id"], c["stamp_s"],
                       tuple(WaypointSpec(w[0], w[1], w[2], int(w[3]))
                             for w in c["waypoints"]),
                       c["valid_for_s"], c["hold"], c["frame_id"])
           for c in ev["commands"]]
    rec = ep.cmds.get(cycle)
    if not st["agv_count"]:
        return "no plan: no AGV state"
    if cycle == max(set(ep.cmds) | set(ep.status)) and (
            {c.agv_id for c in rec or ()} < {c.agv_id for c in got}):
        return ("the bag ends before this cycle's commands were all recorded (the recorder "
                "stopped)")  # as the offline replay skips it
    ok, summary = check_commands(got, cells, cfg.planning)
    note, diffs = "", []
    if st["backend"] == "previous":
        note = "ready late, not published by the planner"
    elif rec:
        diffs = compare_commands(rec, got)
    else:
        note = "no recorded commands to compare with"
    if not ok:
        note = (note + "; " if note else "") + f"validator: {summary}"
    return CycleResult(
        ep.index, cycle, t, not diffs, ok, float(st["solve_time_s"]),
        st["fallback"], ep.status[cycle].fallback if cycle in ep.status else "",
        diffs, compared=bool(rec) and st["backend"] != "previous", note=note)
