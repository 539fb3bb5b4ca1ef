#!/usr/bin/env python3
"""The paper's Table 1 (Ohzeki et al. 2019): working rate of the fleet on the paper plant
under each controller, ``--runs`` runs of ``--duration`` s from the plant's start positions;
runs differ only by the solver seed (1..runs).

    .venv/bin/python benchmarks/working_rates.py                       # 10 x 1000 s
    .venv/bin/python benchmarks/working_rates.py --quick --out DIR     # 2 x 60 s smoke check
    .venv/bin/python benchmarks/working_rates.py --controllers conventional,sa --runs 3

Working rate = 100 % − waiting rate (share of AGV-steps standing still while having a task).
``qpu`` is dwave-system's MockDWaveSampler (simulated annealing on the embedded problem), not
QPU physics. ``gurobi+`` / ``highs+`` turn on the paper's priority rule
(``PlanningConfig(priority_rule=True)``: more followers → higher weight). A controller whose
runs are all identical is marked deterministic: its spread is zero by construction, not by
measurement. Measures and writes JSON; plotting is in benchmarks/figures.py.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import PAPER_PLANT, machine, write_json  # noqa: E402

#: our controller → (backend or 'conventional', priority rule, backend options, paper row)
CONTROLLERS = {
    "conventional": ("conventional", False, None, "conventional"),
    "sa": ("sa", False, None, None),
    "qpu": ("qpu", False, {"mock": True}, "D-Wave 2000Q"),
    "da": ("da", False, None, "Digital Annealer"),
    "gurobi": ("gurobi", False, None, "Gurobi"),
    "gurobi+": ("gurobi", True, None, "Gurobi +"),
    "highs": ("highs", False, None, "Gurobi"),
    "highs+": ("highs", True, None, "Gurobi +"),
}
#: the paper's working rates (%): mean, std, max (None where it gives none)
PAPER = {"conventional": (80.0, None, None), "D-Wave 2000Q": (94.2, 1.2, 96.0),
         "Digital Annealer": (93.4, 1.2, 94.0), "Gurobi": (93.0, None, None),
         "Gurobi +": (96.0, None, None)}


def run_one(task):
    """One simulation; returns its metrics (and the waiting time per cell)."""
    name, seed, duration, plant_path = task
    from agv_fleet_manager.control.factory import make_controller
    from agv_fleet_manager.core import CellGraph, PlanningConfig, load_plant
    from agv_fleet_manager.sim.simulator import Simulator

    backend, prio, opts, _ = CONTROLLERS[name]
    plant = load_plant(plant_path)
    cfg = PlanningConfig(speed_mps=plant.params.speed_mps,
                         safety_distance_m=plant.params.safety_distance_m, priority_rule=prio)
    cells = CellGraph(plant, cfg.cell_length_m)
    ctl = make_controller(backend, plant, cells, cfg, seed=seed, backend_options=opts)
    t0 = time.perf_counter()
    res = Simulator(plant, cells, cfg, ctl).run(duration)
    d = res.as_dict()
    d.update(name=name, seed=seed, wall_s=round(time.perf_counter() - t0, 2),
             waiting_s_per_cell=res.waiting_s_per_cell.round(3).tolist())
    return d


def summarise(runs: list[dict]) -> dict:
    w = np.array([100 * r["working_rate"] for r in runs])
    same = all(r["waiting_s_per_cell"] == runs[0]["waiting_s_per_cell"]
               and r["working_rate"] == runs[0]["working_rate"] for r in runs)
    return {"runs": len(runs), "mean": float(w.mean()), "std": float(w.std(ddof=1))
            if len(w) > 1 else 0.0, "max": float(w.max()), "min": float(w.min()),
            "deterministic": bool(same and len(runs) > 1),
            "collisions": int(sum(r["collisions"] for r in runs)),
            "near_misses": int(sum(r["near_misses"] for r in runs)),
            "fallbacks": int(sum(r["fallbacks"] for r in runs)),
            "p50_ms": float(np.median([r["latency_ms"]["p50"] for r in runs])),
            "wall_s_per_run": float(np.mean([r["wall_s"] for r in runs]))}


def table(result) -> str:
    lines = ["| controller | runs | working % (mean ± sd) | max % | paper (mean ± sd, max) "
             "| collisions | p50 ms/cycle | note |", "|---|--:|--:|--:|--:|--:|--:|---|"]
    for name, s in result["summary"].items():
        paper_row = CONTROLLERS[name][3]
        if paper_row:
            m, sd, mx = PAPER[paper_row]
            ptxt = f"{m:.1f}" + (f" ± {sd:.1f}" if sd else "") + (f", max {mx:.0f}" if mx else "")
            ptxt = f"{paper_row}: {ptxt}"
        else:
            ptxt = "—"
        note = "deterministic: every run identical" if s["deterministic"] else ""
        lines.append(f"| {name} | {s['runs']} | {s['mean']:.1f} ± {s['std']:.1f} | "
                     f"{s['max']:.1f} | {ptxt} | {s['collisions']} | {s['p50_ms']:.1f} | "
                     f"{note} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--runs", type=int, default=None, help="runs per controller (10)")
    ap.add_argument("--runs-for", default="",
                    help="per-controller run counts overriding --runs, e.g. qpu=3,da=3")
    ap.add_argument("--duration", type=float, default=None,
                    help="plant seconds per run (1000)")
    ap.add_argument("--processes", type=int, default=2, help="worker processes (<= 2 here)")
    ap.add_argument("--plant", type=Path, default=PAPER_PLANT)
    ap.add_argument("--out", type=Path, default=Path("out/results"))
    ap.add_argument("--first-seed", type=int, default=1, help="seeds first..first+runs-1")
    ap.add_argument("--append", action="store_true",
                    help="merge into an existing working_rates.json of the same plant and "
                         "duration (runs of the same controller and seed are replaced)")
    ap.add_argument("--quick", action="store_true", help="2 runs x 60 s unless given")
    a = ap.parse_args(argv)
    quick = (2, 60.0) if a.quick else (10, 1000.0)  # explicit flags win over --quick
    a.runs = quick[0] if a.runs is None else a.runs
    a.duration = quick[1] if a.duration is None else a.duration
    names = [n for n in a.controllers.split(",") if n]
    bad = set(names) - set(CONTROLLERS)
    if bad:
        ap.error(f"unknown controller(s) {sorted(bad)}; known: {', '.join(CONTROLLERS)}")
    runs_for = {n: a.runs for n in names}
    for item in filter(None, a.runs_for.split(",")):
        n, _, k = item.partition("=")
        if n not in runs_for or not k.isdigit() or int(k) < 1:
            ap.error(f"--runs-for: expected NAME=N for a chosen controller, got {item!r}")
        runs_for[n] = int(k)
    tasks = [(n, s, a.duration, str(a.plant)) for n in names
             for s in range(a.first_seed, a.first_seed + runs_for[n])]
    t0 = time.perf_counter()
    if a.processes > 1:
        with Pool(a.processes) as pool:
            runs = pool.map(run_one, tasks, chunksize=1)
    else:
        runs = [run_one(t) for t in tasks]
    commands = [" ".join(["benchmarks/working_rates.py", *(argv or sys.argv[1:])])]
    wall = round(time.perf_counter() - t0, 1)
    old = a.out / "working_rates.json"
    if a.append and old.exists():
        prev = json.loads(old.read_text())
        if prev["duration_s"] != a.duration or prev["plant"] != str(a.plant):
            ap.error(f"--append: {old} has another plant or duration")
        new = {(r["name"], r["seed"]) for r in runs}
        runs = [r for r in prev["runs_detail"] if (r["name"], r["seed"]) not in new] + runs
        names = list(dict.fromkeys([*prev["summary"], *names]))
        commands = prev.get("commands", [prev.get("command", "")]) + commands
        wall += prev["wall_s"]
    by = {n: sorted((r for r in runs if r["name"] == n), key=lambda r: r["seed"])
          for n in names}
    runs_for = {n: len(rs) for n, rs in by.items()}
    result = {"benchmark": "working_rates", "plant": str(a.plant), "runs": runs_for,
              "duration_s": a.duration, "quick": a.quick, "machine": machine(),
              "commands": commands, "wall_s": wall,
              "summary": {n: summarise(rs) for n, rs in by.items()},
              "paper": {k: dict(zip(("mean", "std", "max"), v)) for k, v in PAPER.items()},
              "runs_detail": [r for n in names for r in by[n]]}
    path = write_json(a.out / "working_rates.json", result)
    print(table(result))
    print(f"\n{runs_for} run(s) x {a.duration:.0f} s per controller; {result['wall_s']:.0f} s "
          f"wall; written {path}")
    return result


if __name__ == "__main__":
    main()
