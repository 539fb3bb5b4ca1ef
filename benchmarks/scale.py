#!/usr/bin/env python3
"""Scale: planning latency per cycle, memory and throughput for 10 .. 10 000 AGVs on generated
warehouses (lifelong: a new pick location on every arrival). Measures and prints; never fails
on a time.

    .venv/bin/python benchmarks/scale.py [--sizes 10,100,1000,5000,10000]
        [--backends greedy,highs+split,sa+split] [--cycles 10]

Each size gets a warehouse with about 12 aisle nodes per AGV (one-way aisles, shelf blocks).
Latency is the planner's whole cycle (build + solve + validate) and is split into its parts.
Memory is the process's peak resident size after the run (it only grows: sizes run in order).
"""

from __future__ import annotations

import argparse
import math
import resource
import time

import numpy as np

from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.core import CellGraph, PlanningConfig
from agv_fleet_manager.core.routes import RouteDatabase
from agv_fleet_manager.core.warehouse import warehouse_plant
from agv_fleet_manager.sim.scenarios import separated_starts
from agv_fleet_manager.sim.simulator import RandomGoals, Simulator


class Timed:
    """Records the planner's per-cycle timing parts."""

    def __init__(self, inner):
        self.inner, self.name, self.parts, self.vars = inner, inner.name, [], []

    def plan(self, snap):
        plan = self.inner.plan(snap)
        self.parts.append(plan.timing_s)
        self.vars.append(plan.info.get("num_variables", 0))
        return plan


def warehouse_for(n_agvs: int):
    k = max(2, int(math.ceil(math.sqrt(12 * n_agvs / 13.0))))
    k += k % 2
    return warehouse_plant(k, k, 8, 3)


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--sizes", default="10,100,1000,5000,10000")
    ap.add_argument("--backends", default="greedy,highs+split,sa+split")
    ap.add_argument("--cycles", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    cfg = PlanningConfig()
    print(f"{'AGVs':>6} {'backend':>12} {'cells':>7} {'binaries':>9} {'p50 ms':>8} "
          f"{'p99 ms':>8} {'build':>7} {'solve':>7} {'valid.':>7} {'tasks/h':>8} "
          f"{'coll.':>5} {'dead.':>5} {'RSS MB':>7} {'setup s':>7}")
    for n in (int(x) for x in a.sizes.split(",")):
        t0 = time.perf_counter()
        plant = warehouse_for(n)
        cells = CellGraph(plant, cfg.cell_length_m)
        cells.balls(cfg.footprint_radius)
        routes = RouteDatabase(cells)
        picks = sorted(v for v, d in plant.graph.nodes(data=True) if d["pick"])
        starts = separated_starts(plant, n, 2.0, a.seed)
        setup = time.perf_counter() - t0
        for name in a.backends.split(","):
            ctl = Timed(make_controller(name, plant, cells, cfg, seed=a.seed, time_limit_s=2.5))
            sim = Simulator(plant, cells, cfg, ctl, starts=starts,
                            tasks=RandomGoals(picks, a.seed), routes=routes)
            res = sim.run(a.cycles * cfg.period_s)
            tot = np.array([p["total"] for p in ctl.parts]) * 1e3
            part = {k: np.median([p[k] for p in ctl.parts]) * 1e3
                    for k in ("build", "solve", "validate")}
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(f"{n:6d} {name:>12} {cells.num_cells:7d} {int(np.mean(ctl.vars)):9d} "
                  f"{np.median(tot):8.1f} {np.percentile(tot, 99):8.1f} {part['build']:7.1f} "
                  f"{part['solve']:7.1f} {part['validate']:7.1f} "
                  f"{res.throughput_tasks_per_h:8.0f} {res.collisions:5d} {res.deadlocks:5d} "
                  f"{rss:7.0f} {setup:7.1f}", flush=True)
            close = getattr(getattr(ctl.inner, "backend", None), "close", None)
            if close:
                close()


if __name__ == "__main__":
    main()
