#!/usr/bin/env python3
"""Planning latency per cycle per backend on the paper plant, and SA tuning.

Snapshots are harvested from a simulation driven by `highs` (the fleet as it really moves),
then every backend plans each snapshot. Per backend it prints the planner's latency per cycle
(build + solve + validate; p50/p99/max) and the backend's solve time, and for sampling
backends the share of cycles whose plan reaches the proven optimum (objective equal to
`highs`'s). Measures and prints; never passes or fails on a time.

    .venv/bin/python benchmarks/latency.py [--duration 1000] [--backends sa,highs,...]
        [--sa-grid]   # also sweep SA reads x sweeps
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from agv_fleet_manager.control.optimising import OptimisingController, SolveOptions
from agv_fleet_manager.core import CellGraph, PlanningConfig, build_problem, load_plant
from agv_fleet_manager.sim.simulator import Simulator
from agv_fleet_manager.solvers import availability, get_backend


class Recorder:
    """Wraps a controller and keeps every snapshot it is asked to plan."""

    def __init__(self, inner):
        self.inner, self.name, self.snaps = inner, inner.name, []

    def plan(self, snap):
        self.snaps.append(snap)
        return self.inner.plan(snap)


def harvest(plant, cells, cfg, duration):
    rec = Recorder(OptimisingController(cells, cfg, get_backend("highs")))
    Simulator(plant, cells, cfg, rec).run(duration)
    return rec.snaps


def measure(cells, cfg, snaps, name, optima, **options):
    backend = get_backend(name, **options)
    planner = OptimisingController(cells, cfg, backend, None, SolveOptions(seed=0))
    total, solve, hits = [], [], 0
    for snap in snaps:
        plan = planner.plan(snap)
        total.append(plan.timing_s["total"])
        solve.append(plan.timing_s["solve"])
        hits += abs(plan.objective - optima[snap.cycle]) < 1e-9
    t, s = np.array(total) * 1e3, np.array(solve) * 1e3
    return {"p50": np.median(t), "p99": np.percentile(t, 99), "max": t.max(),
            "solve_p50": np.median(s), "optimal": hits / len(snaps)}


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--plant", default="config/plants/paper_plant.yaml")
    ap.add_argument("--duration", type=float, default=1000.0)
    ap.add_argument("--backends", default="highs,cpsat,gurobi,sa,exact,greedy")
    ap.add_argument("--sa-grid", action="store_true")
    a = ap.parse_args()
    plant = load_plant(a.plant)
    cfg = PlanningConfig()
    cells = CellGraph(plant, cfg.cell_length_m)
    t0 = time.perf_counter()
    snaps = harvest(plant, cells, cfg, a.duration)
    opt = get_backend("highs")
    optima = {s.cycle: opt.solve(build_problem(cells, s, cfg), time_limit_s=10).objective
              for s in snaps}
    nvars = [build_problem(cells, s, cfg).num_variables for s in snaps]
    print(f"# paper plant, {len(snaps)} cycles ({a.duration:.0f} s), {np.mean(nvars):.0f} "
          f"binaries per cycle on average; {platform.processor() or platform.machine()}, "
          f"harvest {time.perf_counter() - t0:.1f} s")
    print(f"{'backend':>24} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'solve p50':>10} "
          f"{'optimal %':>10}")
    rows = [(n, {}) for n in a.backends.split(",")]
    if a.sa_grid:
        rows += [("sa", {"num_reads": r, "num_sweeps": w, "batch": r})
                 for r in (16, 32, 64) for w in (20, 50, 100)]
    for name, opts in rows:
        av = availability(name)
        label = name + ("" if not opts else f" r{opts['num_reads']} s{opts['num_sweeps']}")
        if not av:
            print(f"{label:>24}  unavailable: {av.reason}")
            continue
        try:
            m = measure(cells, cfg, snaps, name, optima, **opts)
        except Exception as exc:  # noqa: BLE001 - report and go on with the next backend
            print(f"{label:>24}  failed: {exc}")
            continue
        print(f"{label:>24} {m['p50']:8.2f} {m['p99']:8.2f} {m['max']:8.2f} "
              f"{m['solve_p50']:10.2f} {100 * m['optimal']:10.1f}")


if __name__ == "__main__":
    main()
