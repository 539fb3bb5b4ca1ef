#!/usr/bin/env python3
"""Scale (issue 7): planning latency per cycle, memory and throughput for 10 .. 10 000 AGVs on
generated warehouses (lifelong: a new pick location on every arrival), and the exact optimum
of ~100 000-binary instances. Measures, prints and saves JSON; never fails on a time.

    .venv/bin/python benchmarks/scale.py [--sizes 10,100,1000,5000,10000]
        [--backends greedy,highs+split,sa+split] [--cycles 25 | --cycles 100,100,100,25,25]
        [--out docs/results/scale.json]
    .venv/bin/python benchmarks/scale.py --sizes '' --exact-100k [--out ...] [--merge]

Each size gets a warehouse with about 12 aisle nodes per AGV (one-way aisles, shelf blocks).
Latency is the planner's whole cycle (build + solve + validate) and is split into its parts.
The default 25 cycles simulate 75 s, longer than the simulator's deadlock timeout (60 s
without moving while holding a task), so a deadlock that is never resolved is counted.
Memory is the process's peak resident size after the run (it only grows: sizes run in order).

``--exact-100k`` builds two instances of about ``--exact-binaries`` binaries and solves them
exactly with ``highs+split`` (frontier DP on small components, HiGHS on the rest) within the
per-cycle time limit, and with the DP off for comparison:
the paper's solver-study setting (pairs of AGVs meeting at crossings,
:func:`benchmarks.common.crossing_instance`) and a busy warehouse snapshot (AGVs 2 m apart,
each on its shortest path to one of 64 random pick locations). The proof of optimality is the
backend's own (every component closed by the DP or proven optimal by HiGHS); as an
independent check the monolithic HiGHS model of the whole instance is solved too and its
objective compared, and the plan goes through the validator.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shlex
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agv_fleet_manager.control.detours import DetourPolicy  # noqa: E402
from agv_fleet_manager.control.factory import make_controller  # noqa: E402
from agv_fleet_manager.core import (  # noqa: E402
    AgvSnapshot,
    CellGraph,
    FleetSnapshot,
    PlanningConfig,
    PlanValidator,
    build_problem,
)
from agv_fleet_manager.core.generators import warehouse_plant  # noqa: E402
from agv_fleet_manager.core.routes import RouteDatabase  # noqa: E402
from agv_fleet_manager.sim.scenarios import separated_starts  # noqa: E402
from agv_fleet_manager.sim.simulator import RandomGoals, Simulator  # noqa: E402
from agv_fleet_manager.solvers import get_backend  # noqa: E402
from benchmarks.common import crossing_instance, machine, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEADLOCK_TIMEOUT_S = 60.0  # the simulator's default: a task held this long without moving


class Timed:
    """Records the planner's per-cycle timing parts and outcome."""

    def __init__(self, inner):
        self.inner, self.name, self.parts, self.vars, self.optimal = inner, inner.name, [], [], []

    def plan(self, snap):
        plan = self.inner.plan(snap)
        self.parts.append(plan.timing_s)
        self.vars.append(plan.info.get("num_variables", 0))
        self.optimal.append(plan.info.get("optimal"))
        return plan


def warehouse_for(n_agvs: int):
    k = max(2, int(math.ceil(math.sqrt(12 * n_agvs / 13.0))))
    k += k % 2
    return warehouse_plant(k, k, 8, 3)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


HEAD = (f"{'AGVs':>6} {'backend':>12} {'cells':>7} {'binaries':>9} {'p50 ms':>8} "
        f"{'p99 ms':>8} {'build':>7} {'solve':>7} {'valid.':>7} {'tasks/h':>8} "
        f"{'coll.':>5} {'dead.':>5} {'RSS MB':>7} {'setup s':>7}")


def row(r: dict) -> str:
    return (f"{r['agvs']:6d} {r['backend']:>12} {r['cells']:7d} {r['binaries']:9d} "
            f"{r['p50_ms']:8.1f} {r['p99_ms']:8.1f} {r['build_ms']:7.1f} {r['solve_ms']:7.1f} "
            f"{r['validate_ms']:7.1f} {r['tasks_per_h']:8.0f} {r['collisions']:5d} "
            f"{r['deadlocks']:5d} {r['peak_rss_mb']:7.0f} {r['setup_s']:7.1f}")


def run_size(n: int, backends: list[str], cycles: int, seed: int, time_limit_s: float,
             cfg: PlanningConfig, detours: bool = False):
    """One warehouse of ``n`` AGVs, every backend on it: one record per backend
    (``detours``: with the coordination rules, the planner node's default)."""
    t0 = time.perf_counter()
    plant = warehouse_for(n)
    cells = CellGraph(plant, cfg.cell_length_m)
    cells.balls(cfg.footprint_radius)
    routes = RouteDatabase(cells)
    picks = sorted(v for v, d in plant.graph.nodes(data=True) if d["pick"])
    starts = separated_starts(plant, n, 2.0, seed)
    setup = time.perf_counter() - t0
    for name in backends:
        ctl = Timed(make_controller(name, plant, cells, cfg, seed=seed,
                                    time_limit_s=time_limit_s))
        sim = Simulator(plant, cells, cfg, ctl, starts=starts,
                        tasks=RandomGoals(picks, seed), routes=routes,
                        deadlock_timeout_s=DEADLOCK_TIMEOUT_S,
                        detours=DetourPolicy() if detours else None)
        w0 = time.perf_counter()
        res = sim.run(cycles * cfg.period_s)
        wall = time.perf_counter() - w0
        # A stall episode (60 s without moving while holding a task) that has not ended by
        # the end of the run: an unresolved deadlock as far as this run can tell.
        stuck = int(round(DEADLOCK_TIMEOUT_S / cfg.dt_s))
        unresolved = sum(a.has_task and a.still_steps >= stuck for a in sim.agvs)
        tot = np.array([p["total"] for p in ctl.parts]) * 1e3
        part = {k: float(np.median([p[k] for p in ctl.parts]) * 1e3)
                for k in ("build", "solve", "validate")}
        yield {
            "agvs": n, "backend": name + (" + rules" if detours else ""), "detours": detours,
            "plant": plant.name, "cells": cells.num_cells,
            "nodes": plant.graph.number_of_nodes(), "binaries": int(np.mean(ctl.vars)),
            "binaries_max": int(np.max(ctl.vars)), "cycles": len(tot),
            "p50_ms": float(np.median(tot)), "p99_ms": float(np.percentile(tot, 99)),
            "max_ms": float(tot.max()), "build_ms": part["build"], "solve_ms": part["solve"],
            "validate_ms": part["validate"],
            "optimal_cycles": sum(o is True for o in ctl.optimal),
            "peak_rss_mb": peak_rss_mb(), "tasks_per_h": res.throughput_tasks_per_h,
            "tasks_done": res.tasks_done, "working_rate": res.working_rate,
            "collisions": res.collisions, "near_misses": res.near_misses,
            "deadlocks": res.deadlocks, "unresolved_deadlocks": unresolved,
            "min_distance_m": res.min_distance_m,
            "fallbacks": res.fallbacks, "validator_rejections": res.validator_rejections,
            "simulated_s": res.duration_s, "wall_s": wall, "setup_s": setup,
        }
        close = getattr(getattr(ctl.inner, "backend", None), "close", None)
        if close:
            close()


# -- exact optimum of ~100 000 binaries -----------------------------------------------------


def warehouse_snapshot(n_binaries: int, seed: int, cfg: PlanningConfig, n_goals: int = 64):
    """A busy warehouse snapshot of about ``n_binaries`` binaries (K + 1 per AGV): AGVs 2 m
    apart, each on its shortest path to one of ``n_goals`` random pick locations (few
    destinations keep the route database small: it holds one shortest-path tree each)."""
    n = int(round(n_binaries / (cfg.horizon_steps + 1)))
    plant = warehouse_for(n)
    cells = CellGraph(plant, cfg.cell_length_m)
    db = RouteDatabase(cells)
    rng = np.random.default_rng(seed)
    picks = sorted(v for v, d in plant.graph.nodes(data=True) if d["pick"])
    picks = [picks[i] for i in sorted(rng.choice(len(picks), min(n_goals, len(picks)),
                                                 replace=False))]
    look = cfg.horizon_steps + int(round(cfg.follower_lookahead_m / cfg.cell_length_m)) + 1
    agvs = []
    for aid, node in separated_starts(plant, n, 2.0, seed).items():
        goal = picks[int(rng.integers(len(picks)))]
        while goal == node:
            goal = picks[int(rng.integers(len(picks)))]
        agvs.append(AgvSnapshot(aid, db.shortest(node, goal)[:look]))
    snap = FleetSnapshot(tuple(agvs))
    return cells, snap, {"plant": plant.name, "agvs": n, "cells": cells.num_cells}


def exact_run(kind: str, n_binaries: int, seed: int, cfg: PlanningConfig,
              time_limit_s: float, check_limit_s: float) -> dict:
    t0 = time.perf_counter()
    if kind == "crossings":
        p, info = crossing_instance(n_binaries, seed, cfg)
        cells, snap = p.cells, p.snapshot
        info = {"grid": info["grid"], "agvs": p.num_agvs, "pairs": info["pairs"]}
    else:
        cells, snap, info = warehouse_snapshot(n_binaries, seed, cfg)
    t1 = time.perf_counter()
    p = build_problem(cells, snap, cfg)
    build = time.perf_counter() - t1
    setup = t1 - t0
    comps = p.component_agvs()
    csz = np.bincount(p.components)
    out = {"instance": kind, "seed": seed, **info, "binaries": p.num_variables,
           "conflict_pairs": len(p.conflicts), "cliques": len(p.res_ptr) - 1,
           "components": len(comps), "components_multi": int((csz > 1).sum()),
           "largest_component_agvs": int(csz.max()), "setup_s": setup, "build_s": build}
    runs = {}
    for label, opts, limit in (("highs+split", {}, time_limit_s),
                               ("highs+split (DP off)", {"dp_max_states": 0}, check_limit_s)):
        be = get_backend("highs+split", **opts)
        try:
            t = time.perf_counter()
            r = be.solve(p, time_limit_s=limit, seed=0)
            dt = time.perf_counter() - t
        finally:
            be.close()
        runs[label] = {"solve_s": dt, "objective": r.objective, "optimal": bool(r.optimal),
                       "feasible": bool(r.feasible), "status": r.status,
                       "dp_components": r.info.get("dp", 0),
                       "ilp_calls": r.info.get("solver_calls", 0),
                       "parallel": r.info.get("parallel", False)}
        if label == "highs+split":
            val = PlanValidator(cells, cfg.safety_distance_m, cfg.speed_mps, cfg.dt_s)
            out["validator_ok"] = bool(val.validate(snap, p.trajectories(r.choice)).ok)
    t = time.perf_counter()
    mono = get_backend("highs").solve(p, time_limit_s=check_limit_s, seed=0)
    runs["highs (monolithic check)"] = {
        "solve_s": time.perf_counter() - t, "objective": mono.objective,
        "optimal": bool(mono.optimal), "feasible": bool(mono.feasible), "status": mono.status}
    out["runs"] = runs
    out["matches_monolithic"] = bool(abs(runs["highs+split"]["objective"] - mono.objective)
                                     < 1e-6 * max(1.0, abs(mono.objective)))
    out["peak_rss_mb"] = peak_rss_mb()
    return out


def print_exact(e: dict) -> None:
    print(f"{e['instance']}: {e['binaries']} binaries, {e['agvs']} AGVs, "
          f"{e['conflict_pairs']} conflict pairs, {e['components_multi']} conflicting "
          f"components (largest {e['largest_component_agvs']} AGVs); build {e['build_s']:.2f} s")
    for k, r in e["runs"].items():
        print(f"  {k:>26}: {r['solve_s']:7.2f} s  objective {r['objective']:.1f}  "
              f"optimal {r['optimal']}  ({r['status']})")
    print(f"  same objective as monolithic: {e['matches_monolithic']}; "
          f"validator: {e.get('validator_ok')}", flush=True)


# -- tables for docs/results.md (benchmarks/report.py) --------------------------------------


def table(data: dict) -> str:
    """The scale records as a markdown table."""
    L = ["| AGVs | backend | cells | binaries | p50 ms | p99 ms | build / solve / validate ms "
         "(median) | peak RSS MB | tasks/h | collisions | stall episodes / unresolved | "
         "cycles (optimal) |",
         "|---:|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---|"]
    for r in data["records"]:
        opt = f" ({r['optimal_cycles']})" if r["optimal_cycles"] else ""
        L.append(f"| {r['agvs']} | `{r['backend']}` | {r['cells']} | {r['binaries']} | "
                 f"{r['p50_ms']:.1f} | {r['p99_ms']:.1f} | {r['build_ms']:.1f} / "
                 f"{r['solve_ms']:.1f} / {r['validate_ms']:.1f} | {r['peak_rss_mb']:.0f} | "
                 f"{r['tasks_per_h']:.0f} | {r['collisions']} | {r['deadlocks']} / "
                 f"{r.get('unresolved_deadlocks', '?')} | "
                 f"{r['cycles']}{opt} |")
    return "\n".join(L)


def exact_table(data: dict) -> str:
    """The ~100 000-binary exact runs as a markdown table."""
    L = ["| instance | binaries | AGVs | conflicting components (largest, AGVs) | build s | "
         "solver | solve s | objective | proven optimal |",
         "|---|---:|---:|---|---:|---|---:|---:|---|"]
    for e in data.get("exact", []):
        for k, r in e["runs"].items():
            L.append(f"| {e['instance']} | {e['binaries']} | {e['agvs']} | "
                     f"{e['components_multi']} ({e['largest_component_agvs']}) | "
                     f"{e['build_s']:.2f} | `{k}` | {r['solve_s']:.3f} | {r['objective']:.1f} | "
                     f"{'yes' if r['optimal'] else 'no'} ({r['status']}) |")
    return "\n".join(L)


def targets(data: dict, backend: str = "highs+split") -> list[str]:
    """Issue 7's targets against the records of ``backend`` (exact), as markdown bullets."""
    rec = {r["agvs"]: r for r in data["records"] if r["backend"] == backend}

    def verdict(ok):
        return "met" if ok else "**not met**"

    out = []
    if 1000 in rec:
        v = rec[1000]["p99_ms"]
        out.append(f"- 1 000 AGVs, p99 planning latency under 100 ms (`{backend}`): "
                   f"{v:.1f} ms, {verdict(v < 100)}")
    if 10000 in rec:
        v = rec[10000]["p50_ms"]
        out.append(f"- 10 000 AGVs, median under 1 s (`{backend}`): {v / 1e3:.3f} s, "
                   f"{verdict(v < 1000)}")
    for e in data.get("exact", []):
        r = e["runs"][backend]
        ok = r["optimal"] and r["solve_s"] < 3.0 and e["matches_monolithic"]
        out.append(f"- exact optimum of {e['binaries']} binaries within T = 3 s "
                   f"({e['instance']}): solve {r['solve_s']:.3f} s (model build "
                   f"{e['build_s']:.2f} s more), proven optimal {r['optimal']}, "
                   f"{verdict(ok)}")
    if data["records"]:
        coll = sum(r["collisions"] for r in data["records"])
        episodes = sum(r["deadlocks"] for r in data["records"])
        # Older records have no 'unresolved_deadlocks': count their stall episodes instead.
        dead = sum(r.get("unresolved_deadlocks", r["deadlocks"]) for r in data["records"])
        rej = sum(r["validator_rejections"] for r in data["records"])
        short = min(r["simulated_s"] for r in data["records"]) < DEADLOCK_TIMEOUT_S
        per = {}
        for r in data["records"]:
            c, d = per.get(r["backend"], (0, 0))
            per[r["backend"]] = (c + r["collisions"],
                                 d + r.get("unresolved_deadlocks", r["deadlocks"]))
        by = "; ".join(f"`{b}` {c}/{d}" for b, (c, d) in per.items())
        out.append(f"- zero collisions and zero unresolved deadlocks in every run "
                   f"({len(data['records'])} runs): {coll} collisions, {dead} unresolved "
                   f"deadlocks (collisions/unresolved per backend: {by}; stall episodes, "
                   f"an AGV with a task {DEADLOCK_TIMEOUT_S:g} s without moving: {episodes} "
                   f"in all, unresolved = not ended when the run did), "
                   f"{rej} plans rejected by the validator, "
                   + ("not shown: some runs are shorter than the deadlock timeout "
                      f"({DEADLOCK_TIMEOUT_S:g} s)" if short and coll == 0 and dead == 0
                      else verdict(coll == 0 and dead == 0)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--sizes", default="10,100,1000,5000,10000")
    ap.add_argument("--backends", default="greedy,highs+split,sa+split")
    ap.add_argument("--cycles", default="25",
                    help="planning cycles per run: one number, or one per size (comma list)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--detours", action="store_true",
                    help="with the coordination rules (detours, standoffs, maneuvers), as the "
                    "planner node runs by default; without: the paper's model alone")
    ap.add_argument("--time-limit", type=float, default=2.5,
                    help="solver time limit per cycle, s (default 2.5, inside T = 3 s)")
    ap.add_argument("--exact-100k", action="store_true",
                    help="also solve ~100 000-binary instances exactly (see above)")
    ap.add_argument("--exact-binaries", type=int, default=100_000)
    ap.add_argument("--exact-check-limit", type=float, default=300.0,
                    help="time limit of the monolithic HiGHS check, s")
    ap.add_argument("--out", type=Path, default=None, help="write JSON here")
    ap.add_argument("--merge", action="store_true",
                    help="keep the records of --out that this run does not repeat")
    a = ap.parse_args(argv)
    cfg = PlanningConfig()
    sizes = [int(x) for x in a.sizes.split(",") if x.strip()]
    cycles = [int(x) for x in a.cycles.split(",")]
    if len(cycles) == 1:
        cycles = cycles * len(sizes)
    if len(cycles) != len(sizes):
        ap.error(f"--cycles: give one number or one per size ({len(sizes)}), got {a.cycles!r}")
    backends = [b.strip() for b in a.backends.split(",") if b.strip()]
    command = shlex.join(["benchmarks/scale.py", *(sys.argv[1:] if argv is None else argv)])
    run = {"command": command, "load_average_at_start": list(os.getloadavg())}
    data = {"runs": [run], "machine": machine(),
            "config": {"period_s": cfg.period_s, "horizon_steps": cfg.horizon_steps,
                       "safety_distance_m": cfg.safety_distance_m,
                       "cycles": dict(zip(sizes, cycles)),
                       "time_limit_s": a.time_limit, "seed": a.seed},
            "records": [], "exact": []}
    old = json.loads(a.out.read_text()) if a.merge and a.out and a.out.exists() else None
    wall0 = time.perf_counter()

    def save():
        if a.out is None:
            return
        run["wall_s"] = time.perf_counter() - wall0
        d = dict(data)
        if old is not None:
            d["runs"] = old.get("runs", []) + data["runs"]
            d["config"] = dict(data["config"], cycles={**old["config"].get("cycles", {}),
                                                       **data["config"]["cycles"]})
            mine = {(r["agvs"], r["backend"]) for r in data["records"]}
            d["records"] = sorted([r for r in old.get("records", [])
                                   if (r["agvs"], r["backend"]) not in mine]
                                  + data["records"], key=lambda r: r["agvs"])
            kinds = {e["instance"] for e in data["exact"]}
            d["exact"] = [e for e in old.get("exact", []) if e["instance"] not in kinds] \
                + data["exact"]
        d["wall_s"] = sum(r.get("wall_s", 0.0) for r in d["runs"])
        write_json(a.out, d)

    if sizes:
        print(HEAD)
    for n, cyc in zip(sizes, cycles):
        for rec in run_size(n, backends, cyc, a.seed, a.time_limit, cfg, a.detours):
            data["records"].append(rec)
            print(row(rec), flush=True)
            save()
    if a.exact_100k:
        for kind in ("crossings", "warehouse"):
            e = exact_run(kind, a.exact_binaries, a.seed, cfg, a.time_limit,
                          a.exact_check_limit)
            data["exact"].append(e)
            print_exact(e)
            save()
    save()


if __name__ == "__main__":
    main()
