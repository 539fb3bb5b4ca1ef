#!/usr/bin/env python3
"""Plants with a two-way single-lane aisle and dead-end station spurs (issue 13), in the
in-process simulator: the plant's loop fleet, and the same AGVs on random station-to-station
tasks, for each controller. Measures and prints; never fails on a result.

    .venv/bin/python benchmarks/block_plants.py [--duration 1000]
        [--controllers conventional,highs]
        [--out out/results/block_plants.json]

With ``--ros`` the loop fleets also run through the ROS 2 nodes in separate processes
(``agv-fleet demo``: planner node, mock AGVs, lockstep clock, the monitor's own safety
check), for the same controllers.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agv_fleet_manager.control.detours import DetourPolicy  # noqa: E402
from agv_fleet_manager.control.factory import make_controller  # noqa: E402
from agv_fleet_manager.control.tasks import RandomGoals  # noqa: E402
from agv_fleet_manager.core import CellGraph, PlanningConfig, load_plant  # noqa: E402
from agv_fleet_manager.core.plant_files import find_plant  # noqa: E402
from agv_fleet_manager.sim.simulator import Simulator  # noqa: E402
from benchmarks.common import machine  # noqa: E402

PLANTS = ("two_way_aisle", "station_spur")


def run(plant_name: str, controller: str, mode: str, duration_s: float, seed: int) -> dict:
    plant = load_plant(find_plant(plant_name))
    cfg = PlanningConfig(speed_mps=plant.params.speed_mps,
                         safety_distance_m=plant.params.safety_distance_m)
    cells = CellGraph(plant, cfg.cell_length_m)
    ctl = make_controller(controller, plant, cells, cfg, seed=seed)
    if mode == "loops":
        sim = Simulator(plant, cells, cfg, ctl, detours=DetourPolicy())
    else:
        starts = {f.agv_id: f.start for f in plant.fleet}
        goals = sorted(set(plant.stations.values()) | set(starts.values()))
        sim = Simulator(plant, cells, cfg, ctl, starts=starts,
                        tasks=RandomGoals(goals, seed), detours=DetourPolicy())
    t0 = time.perf_counter()
    r = sim.run(duration_s)
    stuck = sum(a.has_task and a.still_steps >= 60 for a in sim.agvs)
    return {"plant": plant_name, "controller": controller, "mode": mode, "seed": seed,
            "duration_s": r.duration_s, "working_rate": round(r.working_rate, 4),
            "laps_per_h": round(r.throughput_laps_per_h, 1), "tasks_done": r.tasks_done,
            "collisions": r.collisions, "near_misses": r.near_misses,
            "deadlocks": r.deadlocks, "stuck_at_end": stuck,
            "validator_rejections": r.validator_rejections,
            "latency_ms": {k: round(v, 2) for k, v in r.latency_ms.items()},
            "wall_s": round(time.perf_counter() - t0, 1)}


def run_ros(plant_name: str, controller: str, duration_s: float, seed: int) -> dict:
    """The plant's loop fleet through the ROS nodes (``agv-fleet demo``)."""
    from agv_fleet_manager.ros.demo import run_demo

    r = run_demo(plant=plant_name, solver=controller, duration_s=duration_s, seed=seed,
                 figure=str(Path("out/figures") / f"ros_{plant_name}_{controller}.png"))
    return {"plant": plant_name, "controller": controller, "mode": "loops (ROS nodes)",
            "seed": seed, "duration_s": duration_s,
            "working_rate": round(r["working_rate"], 4), "collisions": r["collisions"],
            "safety_violations": r["safety_violations"], "cycles": r["cycles"],
            "fallbacks": r["fallbacks"], "processes": r["processes"],
            "solve_latency_ms": {k: round(v, 2) for k, v in r["solve_latency_ms"].items()},
            "wall_s": round(r["wall_s"], 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=1000.0)
    ap.add_argument("--controllers", default="conventional,highs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ros", action="store_true", help="also through the ROS nodes")
    ap.add_argument("--out", default="out/results/block_plants.json")
    a = ap.parse_args()
    rows = []
    for plant in PLANTS:
        for mode in ("loops", "tasks"):
            for ctl in a.controllers.split(","):
                r = run(plant, ctl, mode, a.duration, a.seed)
                rows.append(r)
                print(f"{plant:>14} {mode:>5} {ctl:>12}: working {100 * r['working_rate']:5.1f} %"
                      f", laps/h {r['laps_per_h']:6.1f}, tasks {r['tasks_done']:4d}, "
                      f"collisions {r['collisions']}, deadlocks (60 s stops) {r['deadlocks']}, "
                      f"stuck at end {r['stuck_at_end']}, p99 {r['latency_ms']['p99']} ms",
                      flush=True)
        if a.ros:
            for ctl in a.controllers.split(","):
                r = run_ros(plant, ctl, a.duration, a.seed)
                rows.append(r)
                print(f"{plant:>14} ROS loops {ctl:>12}: working {100 * r['working_rate']:5.1f} "
                      f"%, collisions {r['collisions']}, safety violations "
                      f"{r['safety_violations']}, fallbacks {r['fallbacks']}", flush=True)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": machine(), "command": " ".join(sys.argv),
                               "duration_s": a.duration, "runs": rows}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
