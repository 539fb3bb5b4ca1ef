"""``agv-fleet record``: run the demo fleet (:mod:`agv_fleet_manager.ros.demo`) plus a
``bag_recorder`` node (:mod:`agv_fleet_manager.ros.recorder_node`) and write every fleet
topic to a rosbag2 bag (MCAP by default, sqlite3 on request).

Faults for test bags: ``kill_agv_at_s`` kills one mock AGV process at that plant time (it
goes silent); ``restart_planner_at_s`` kills the planner there and starts a new one.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from .io import STORAGES, BagError


def _planner_meta(solver: str, seed: int) -> dict:
    import yaml

    from ..ros import env as ros_env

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
    """Record ``duration_s`` of plant time of the demo into ``bag``; returns run facts."""
    from ..core.plant import load_plant
    from ..ros import demo
    from ..ros import env as ros_env
    from ..ros.config import resolve_plant_file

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
    env, logs = demo.prepare_run(domain_id, log_dir, "agv_fleet_record_")
    fleet = demo.Fleet(log_dir=logs)
    sim = demo.ros_params(use_sim_time=True, plant_file=str(plant_path))
    meta = _planner_meta(solver, seed)
    meta_file = logs / "bag_meta.json"
    meta_file.write_text(json.dumps(meta))
    events: list[dict] = []
    t_wall = time.monotonic()
    try:
        fleet.start("bag_recorder", ros_env.node_command(
            "recorder_node", *sim, *demo.ros_params(
                bag_path=str(bag), storage=storage, meta_file=str(meta_file))), env)
        mon = demo.start_nodes(fleet, env, plant=str(plant_path), agv_ids=agv_ids,
                               solver=solver, duration_s=duration_s, agvs_per_process=1,
                               seed=seed)
        lines = demo.JsonLines(mon.popen.stdout)
        demo.wait_event(lines, fleet, lambda e: e.get("event") == "watching", timeout_s,
                        "the monitor to see every AGV")
        n_sim = len(agv_ids) + 4  # + planner, dispatcher, monitor, recorder
        demo.start_clock(fleet, env, plant=str(plant_path), n_sim_nodes=n_sim, step_s=step_s)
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
                        "planner_node", *demo._pf("planner"), *sim,
                        *demo.ros_params(solver=solver, seed=seed)), env)
                events.append({"what": what, "plant_t": ev["t"]})

        report = demo.wait_event(lines, fleet, lambda e: (e.get("event") == "report"
                                 and e.get("final")) or (e.get("event") == "status"
                                 and e.get("t", 0) >= duration_s + 3.0), timeout_s,
                                 "the final report",
                                 on_event=on_event)
    finally:
        fleet.stop()
    if report.get("event") != "report":
        report = {}
    return {"bag": str(bag), "plant": pl.name, "solver": solver, "seed": seed,
            "duration_s": duration_s, "wall_s": time.monotonic() - t_wall, "events": events,
            "collisions": report.get("collisions"), "cycles": report.get("cycles"),
            "log_dir": str(logs)}
