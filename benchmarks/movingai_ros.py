#!/usr/bin/env python3
"""MovingAI one-shot benchmark through real ROS 2 nodes, next to the in-process simulator.

The same map, scenario, agents, seed, backend and planning settings run twice:

1. in-process: :func:`benchmarks.movingai.run` (the simulator drives the fleet manager);
2. ROS: the ``planner`` node, mock AGVs (``--agvs-per-process`` per process, each at its
   ``.scen`` start), the ``task_dispatcher`` (mode ``goals``: one task per AGV), the
   ``fleet_monitor`` (the independent check: collisions, arrivals) and the lockstep
   ``sim_clock`` (steps of ``--step`` s, waiting at every cycle for the planner and for every
   AGV to have its command), separate processes over loopback DDS on a private domain
   (:func:`agv_fleet_manager.ros.one_shot.run_one_shot`).

and prints both side by side: success (AGVs at their goal at the end), sum of costs and
makespan (time steps; an AGV's cost is the last time it came to rest at its goal, in the ROS
run counted by the monitor from the first cycle that planned every AGV), collisions (the
simulator's own check; the monitor's, from the AGVs' reported states, with contact also
checked at ``--substeps`` points between reports), wall time, and the ratio of the sums of
costs (ROS / in-process). Measures and prints; never fails on a result.

    .venv/bin/python benchmarks/movingai_ros.py --map PATH.map --scen PATH.scen --agents 400
        [--backend greedy] [--agvs-per-process 50] [--timeout 3000]
        [--out out/results/movingai_ros.json]

A MovingAI ``.map`` carries neither stations nor vehicle parameters, which tasks and the nodes
need: the ROS run loads a plant YAML written from the map into a temporary folder
(:func:`agv_fleet_manager.ros.one_shot.write_grid_plant`: the same graph, the vehicles of
:data:`agv_fleet_manager.core.movingai.MOVINGAI_PARAMS`, a station at each goal). The
MovingAI files are data from elsewhere: pass their paths, never copy them into the
repository.
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agv_fleet_manager.control.params import PLANNER_PARAMS, planner_settings  # noqa: E402
from agv_fleet_manager.core.movingai import MOVINGAI_PARAMS  # noqa: E402
from agv_fleet_manager.ros import one_shot  # noqa: E402
from agv_fleet_manager.sim.scenarios import load_scen  # noqa: E402
from benchmarks import movingai  # noqa: E402
from benchmarks.common import machine, write_json  # noqa: E402


def source_state() -> dict:
    """The commit and a hash of the package's source files as they are now (other people
    may edit the working tree while a long run goes on: compare the hash at start and end)."""
    h = hashlib.sha256()
    for f in sorted((ROOT / "agv_fleet_manager").rglob("*.py")):
        h.update(f.relative_to(ROOT).as_posix().encode())
        h.update(f.read_bytes())
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        commit = ""
    return {"commit": commit, "source_sha256": h.hexdigest()[:16]}


def planner_values(a) -> dict:
    """The planner node's parameters for this run (the in-process run uses the same
    coordination policy, built from them)."""
    return {"dt_s": 1.0, "period_s": float(a.period), "horizon_s": float(a.horizon),
            "safety_distance_m": MOVINGAI_PARAMS.safety_distance_m, "merge_zones": False,
            "time_limit_s": float(a.time_limit), "deadline_s": float(a.period),
            "state_sync_timeout_s": 10.0}


def run_inprocess(a) -> dict:
    policy, _, _ = planner_settings({})  # the planner node's defaults
    r = movingai.run(a.map, a.scen, a.agents, a.backend, True, a.max_time, a.horizon,
                     a.period, 60.0, a.seed, a.time_limit, policy=policy)
    return {"success": r["success"], "sum_of_costs": r["sum_of_costs"],
            "sum_of_costs_reached": r["sum_of_costs_reached"], "makespan": r["makespan"],
            "collisions": r["collisions"], "near_misses": r["near_misses"],
            "wall_s": r["wall_s"], "setup_s": r["setup_s"], "simulated_s": r["simulated_s"],
            "cycles": r["cycles"], "fallbacks": r["fallbacks"], "latency_ms": r["latency_ms"],
            "maneuvers": r["maneuvers"], "not_reached": r["not_reached"]}


def run_ros(a, progress: bool) -> dict:
    pairs = load_scen(a.scen, a.agents)
    starts = {f"a{k:04d}": s for k, (s, _) in enumerate(pairs)}
    goals = {f"a{k:04d}": g for k, (_, g) in enumerate(pairs)}
    t0 = time.monotonic()
    last = [0.0]

    def show(ev):
        if progress and ev["t"] - last[0] >= 25.0:
            last[0] = ev["t"]
            print(f"  ros: plant t={ev['t']:.0f} s, at goal {ev.get('at_goal')}/{a.agents}, "
                  f"wall {time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory(prefix="movingai_ros_") as tmp:
        plant = one_shot.write_grid_plant(a.map, Path(tmp) / "plant.yaml", sorted(set(
            goals.values())))
        r = one_shot.run_one_shot(
            plant=str(plant), starts=starts, goals=goals, solver=a.backend, seed=a.seed,
            step_s=a.step, period_s=float(a.period), agvs_per_process=a.agvs_per_process,
            max_time_s=a.max_time, timeout_s=a.timeout, log_dir=a.log_dir,
            planner_params=planner_values(a), monitor_params={"substeps": a.substeps},
            progress=show)
    every = r["sum_of_costs_s"] is not None
    return {"success": r["at_goal"], "sum_of_costs": r["sum_of_costs_s"],
            "sum_of_costs_reached": r["sum_of_costs_at_goal_s"],
            "makespan": r["makespan_s"], "collisions": r["collisions"],
            "interpolated_collisions": r["interpolated_collisions"],
            "safety_violations": r["safety_violations"], "wall_s": r["wall_s"],
            "startup_s": r["startup_s"], "timed_out": r["timed_out"],
            "cost_origin_s": r["cost_origin_s"], "all_at_goal_s": r["all_at_goal_s"],
            "cycles": r["cycles"], "fallbacks": r["fallbacks"],
            "solve_latency_ms": r["solve_latency_ms"], "backends": r["backends"],
            "processes": r["processes"], "cpu_s": r["cpu_s"],
            "instants_checked": r["instants_checked"], "states": r["states"],
            "min_euclid_m": r["min_euclid_m"], "min_lane_m": r["min_lane_m"],
            "violations": r["violations"][:5], "log_dir": r["log_dir"],
            "domain_id": r["domain_id"], "lockstep_profile": r["lockstep_profile"],
            "udp_receive_buffer_errors_machine": r["udp_receive_buffer_errors"],
            "dds_buffer_bytes": r["dds_buffer_bytes"],
            "first_cycle_without_task": r["first_cycle_without_task"],
            "not_reached": [x for x, s in r["goal_since_s"].items() if s is None][:50],
            "costs_s": r["costs_s"] if every else None}


def fmt(v, nd=1):
    if v is None:
        return "-"
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def table(r: dict) -> str:
    a, b = r["inprocess"], r["ros"]
    rows = [("success (at goal)", f"{a['success']}/{r['agents']}" if a else "-",
             f"{b['success']}/{r['agents']}"),
            ("sum of costs", fmt(a and a["sum_of_costs"], 0), fmt(b["sum_of_costs"], 0)),
            ("makespan", fmt(a and a["makespan"], 0), fmt(b["makespan"], 0)),
            ("collisions", fmt(a and a["collisions"]),
             f"{b['collisions']} (monitor; {b['interpolated_collisions']} between reports)"),
            ("wall s", fmt(a and a["wall_s"]), f"{fmt(b['wall_s'])} (startup "
             f"{fmt(b['startup_s'])})")]
    w = max(len(x[1]) for x in rows) + 2
    out = [f"{'':20s}{'in-process':>{w}s}  ROS nodes"]
    out += [f"{k:20s}{x:>{w}s}  {y}" for k, x, y in rows]
    ratio = r["ratio_sum_of_costs"]
    out.append(f"ratio of sums of costs (ROS / in-process): "
               f"{'-' if ratio is None else f'{ratio:.4f}'}")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--map", required=True, help="MovingAI .map file")
    ap.add_argument("--scen", required=True, help="MovingAI .scen file")
    ap.add_argument("--agents", type=int, default=400, help="first N lines of the .scen")
    ap.add_argument("--backend", default="greedy", help="planner backend (e.g. highs+split)")
    ap.add_argument("--max-time", type=float, default=2000.0, help="plant seconds at most")
    ap.add_argument("--horizon", type=int, default=3, help="horizon in steps")
    ap.add_argument("--period", type=int, default=1, help="steps executed per plan")
    ap.add_argument("--time-limit", type=float, default=1.0,
                    help="solver limit per cycle (s; both runs; the ROS planner's deadline "
                         "is the period)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--step", type=float, default=1.0,
                    help="lockstep clock step (s of plant time; 1 = one state per AGV per "
                         "time step)")
    ap.add_argument("--substeps", type=int, default=4,
                    help="the monitor also checks contact at this many points per interval "
                         "between reports (as the simulator does per step)")
    ap.add_argument("--agvs-per-process", type=int, default=50)
    ap.add_argument("--timeout", type=float, default=3000.0,
                    help="wall seconds for the ROS run (then the monitor's report so far)")
    ap.add_argument("--skip-inprocess", action="store_true",
                    help="only the ROS run (e.g. when the in-process result is known)")
    ap.add_argument("--log-dir", default=None, help="folder for the nodes' logs")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--out", default="out/results/movingai_ros.json")
    a = ap.parse_args(argv)
    if a.agents < 1:
        ap.error(f"--agents must be >= 1, got {a.agents}")
    if a.period > a.horizon:
        ap.error(f"--period {a.period} must not exceed --horizon {a.horizon}")
    src0 = source_state()
    inproc = None
    if not a.skip_inprocess:
        inproc = run_inprocess(a)
        print(f"in-process: {inproc['success']}/{a.agents}, sum of costs "
              f"{inproc['sum_of_costs']}, makespan {inproc['makespan']}, wall "
              f"{inproc['wall_s']} s", file=sys.stderr, flush=True)
    src1 = source_state()
    ros = run_ros(a, a.progress)
    src2 = source_state()
    ratio = None
    if inproc and inproc["sum_of_costs"] and ros["sum_of_costs"] is not None:
        ratio = ros["sum_of_costs"] / inproc["sum_of_costs"]
    specs = {s.name: s.default for s in PLANNER_PARAMS}
    r = {"map": Path(a.map).name, "scen": Path(a.scen).name, "agents": a.agents,
         "backend": a.backend, "seed": a.seed, "horizon_steps": a.horizon,
         "period_steps": a.period, "time_limit_s": a.time_limit, "step_s": a.step,
         "substeps": a.substeps, "agvs_per_process": a.agvs_per_process,
         "planner_params": planner_values(a),
         "coordination_defaults": {k: specs[k] for k in (
             "detours", "stuck_steps", "move_aside", "priority_by", "wait_gain",
             "maneuver_after_steps", "maneuver_radius", "maneuver_max_agents")},
         "inprocess": inproc, "ros": ros, "ratio_sum_of_costs": ratio,
         "within_5_percent": None if ratio is None else abs(ratio - 1.0) <= 0.05,
         "source": {"at_start": src0, "before_ros": src1, "at_end": src2,
                    "unchanged": src0 == src2},
         "command": " ".join(["benchmarks/movingai_ros.py", *(argv or sys.argv[1:])]),
         "machine": machine()}
    print(f"{r['map']} {a.agents} agents, one-shot, backend {a.backend}, seed {a.seed}")
    print(table(r))
    if ros["cpu_s"]:
        top = sorted(ros["cpu_s"].items(), key=lambda kv: -kv[1])[:6]
        print("CPU s per process (ROS run): " + ", ".join(f"{k} {v:.0f}" for k, v in top))
    if ros["lockstep_profile"]:
        print(f"sim_clock: {ros['lockstep_profile']}")
    if not r["source"]["unchanged"]:
        print("note: the package's source changed during the run (see 'source' in the JSON)")
    print(f"wrote {write_json(a.out, r)}")
    return r


if __name__ == "__main__":
    main()
