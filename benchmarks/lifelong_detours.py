#!/usr/bin/env python3
"""Lifelong throughput with and without detours (issue 7, part 3) on a generated warehouse.
Measures and prints; never fails on a result.

    .venv/bin/python benchmarks/lifelong_detours.py [--agvs 60] [--duration 900]
        [--backend highs+split] [--two-way] [--out out/results/lifelong_detours.json]

The warehouse comes from :func:`core.warehouse.warehouse_plant` (one-way aisles); with
``--two-way`` every aisle is made two-way, which is where head-on standoffs happen. Grid
semantics as in ``movingai.py`` (1 m cells at 1 m/s, one AGV per cell); each AGV gets a new
pick location on every arrival.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agv_fleet_manager.control.detours import DetourPolicy
from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.core import CellGraph
from agv_fleet_manager.core.generators import warehouse_plant
from agv_fleet_manager.sim.scenarios import separated_starts
from agv_fleet_manager.sim.simulator import RandomGoals, Simulator
from benchmarks.movingai import movingai_config


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--agvs", type=int, default=60)
    ap.add_argument("--duration", type=float, default=900.0, help="simulated seconds")
    ap.add_argument("--backend", default="highs+split")
    ap.add_argument("--aisles", type=int, default=6, help="aisles each way (even)")
    ap.add_argument("--two-way", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/results/lifelong_detours.json")
    a = ap.parse_args(argv)
    plant = warehouse_plant(a.aisles, a.aisles, 8, 2)
    if a.two_way:
        g = plant.graph
        for u, v in list(g.edges):
            g.add_edge(v, u, **g.edges[u, v])
    plant = dataclasses.replace(plant, params=dataclasses.replace(plant.params,
                                                                  agv_length_m=0.5))
    cfg = movingai_config(3, 1)
    cells = CellGraph(plant, cfg.cell_length_m)
    picks = sorted(n for n, d in plant.graph.nodes(data=True) if d["pick"])
    starts = separated_starts(plant, a.agvs, 1.0, seed=a.seed)
    rows = []
    for label, pol in (("off", None), ("on", DetourPolicy())):
        ctl = make_controller(a.backend, plant, cells, cfg, seed=a.seed)
        sim = Simulator(plant, cells, cfg, ctl, starts=starts,
                        tasks=RandomGoals(picks, a.seed), detours=pol)
        r = sim.run(a.duration)
        stuck = sum(x.still_steps >= 60 for x in sim.agvs)
        row = {"detours": label, "agvs": a.agvs, "two_way": a.two_way,
               "cells": cells.num_cells, "tasks_done": r.tasks_done,
               "throughput_tasks_per_h": round(r.throughput_tasks_per_h, 1),
               "collisions": r.collisions, "near_misses": r.near_misses,
               "stall_episodes": r.deadlocks, "stuck_at_end": stuck,
               "validator_rejections": r.validator_rejections,
               "latency_ms": {k: round(v, 1) for k, v in r.latency_ms.items()},
               "wall_s": round(r.wall_s, 1)}
        rows.append(row)
        print(json.dumps(row), flush=True)
        close = getattr(getattr(ctl, "backend", None), "close", None)
        if close:
            close()
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
