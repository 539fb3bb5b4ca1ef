#!/usr/bin/env python3
"""What one planning cycle of the ``planner`` node costs, in-process (issue 15 item 5): the
node's own cycle (:class:`~agv_fleet_manager.control.report_cycle.ReportCycle` over the fleet
manager, with the node's parameters) on the ``node_load`` warehouse, fed by the AGV emulator
(:class:`~agv_fleet_manager.sim.emulator.Emulator`, mock AGVs reporting at ``--rate-hz``,
10 % jitter) on a clock that runs on while the cycle plans, as wall time does: the cycle's
clock reads its due instant plus the wall time it has taken. No DDS and no executor: this is
the cycle's share of the node's latency (``benchmarks/node_load.py`` measures the whole), and
it isolates that share for work on it. Measures and prints; never fails on a number.

    .venv/bin/python benchmarks/cycle_cost.py [--agvs 1000] [--rate-hz 1] [--cycles 20]
        [--solver highs+split] [-p NAME=VALUE ...] [--profile] [--gc node|default]
        [--json out.json]

Printed: per cycle, wall ms of the cycle (due instant to commands built: ``ReportCycle.run``)
p50/p90/p99/max after ``--warmup`` cycles; cycles published/late; the state intake's cost
per state (``FleetManager.report_state``); the garbage collector's time within the cycles
(none with ``--gc node``, which pauses it as the node does); with ``--profile``,
cProfile's cumulative time per cycle of the parts named in PARTS.
"""

from __future__ import annotations

import argparse
import cProfile
import math
import pstats
import sys
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agv_fleet_manager.control.collector import (  # noqa: E402
    CollectorTime,
    collector_paused,
    freeze_long_lived,
)
from agv_fleet_manager.control.factory import make_fleet_manager, planner_controller  # noqa: E402
from agv_fleet_manager.control.messages import StateReport, TaskSpec  # noqa: E402
from agv_fleet_manager.control.params import planner_config_from_params  # noqa: E402
from agv_fleet_manager.control.report_cycle import ReportCycle  # noqa: E402
from agv_fleet_manager.core.cells import CellGraph  # noqa: E402
from agv_fleet_manager.core.plant import load_plant  # noqa: E402
from agv_fleet_manager.core.routes import RouteDatabase  # noqa: E402
from agv_fleet_manager.ros.mock_vehicle import MockAgv  # noqa: E402
from agv_fleet_manager.sim.emulator import Emulator  # noqa: E402
from benchmarks import node_load_parts as parts  # noqa: E402
from benchmarks.common import machine, write_json  # noqa: E402

#: (label, function name as cProfile lists it: file suffix, function) -> cumulative s
PARTS = [
    ("cycle (ReportCycle.run)", "report_cycle.py", "run"),
    ("  snapshot: tracker", "tracking.py", "snapshot"),
    ("  snapshot: coordination rules", "coordination.py", "snapshot"),
    ("  snapshot: keep clear of regions", "regions.py", "keep_clear"),
    ("  snapshot: block rule", "fleet.py", "_blocks"),
    ("  controller + validation", "cycle.py", "run"),
    ("    problem build", "problem.py", "build_problem"),
    ("    validation", "validator.py", "validate"),
    ("  commands", "messages.py", "build_commands"),
    ("  command prefix", "report_cycle.py", "_with_prefix"),
    ("  starts where reported", "report_cycle.py", "_starts_where_reported"),
    ("  hand out", "fleet.py", "hand_out"),
    ("state intake (report_state)", "fleet.py", "report_state"),
]


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agvs", type=int, default=1000)
    ap.add_argument("--rate-hz", type=float, default=1.0)
    ap.add_argument("--cycles", type=int, default=20, help="measured cycles")
    ap.add_argument("--warmup", type=int, default=5, help="cycles before measuring")
    ap.add_argument("--solver", default="highs+split")
    ap.add_argument("--period", type=float, default=3.0)
    ap.add_argument("-p", dest="params", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", action="store_true", help="cProfile the measured cycles")
    ap.add_argument("--gc", choices=("node", "default"), default="node",
                    help="node: the collector as the node runs it (long-lived objects frozen "
                    "after the start, off while a cycle runs); default: Python's own")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    a.planner = dict(parts.parse_param(p) for p in a.params)
    return a


class Bench:
    def __init__(self, a, tmp: Path):
        plant_file, starts, goals = parts.warehouse_case(a.agvs, a.seed, tmp)
        self.plant = plant = load_plant(plant_file)
        ids = list(starts)
        params = {"plant_file": str(plant_file), "agv_ids": ids, "solver": a.solver,
                  "period_s": a.period, "seed": a.seed, **a.planner}
        params.setdefault("deadline_s", min(2.0, a.period))  # as node_load.py
        params.setdefault("time_limit_s", min(1.0, params["deadline_s"]))
        self.cfg = cfg = planner_config_from_params(params, plant.params, ids)
        self.cells = cells = CellGraph(plant, cfg.planning.cell_length_m)
        self.fm = make_fleet_manager(cfg, plant, cells, RouteDatabase(cells),
                                     planner_controller(a.solver, cfg, plant, cells))
        for agv, g in goals.items():
            p = self.fm.set_task(TaskSpec(f"goal-{agv}", agv, (g,), loop=False))
            if p is not None:
                raise RuntimeError(f"task refused: {p}")
        self.rc = ReportCycle(self.fm)
        start_cells = {x: cells.node_cell[starts[x]] for x in ids}
        pp = plant.params
        self.emu = Emulator(cells, start_cells, pp.speed_mps, MockAgv,
                            dict.fromkeys(ids, a.rate_hz), 0.1, pp.safety_distance_m,
                            {x: plant.footprint(x) for x in ids}, 0.0, a.seed)
        self.report_s, self.reports = 0.0, 0
        self.collector_s: list[float] = []  # per cycle: the collector's wall time in it
        self.full_collections = 0

    def reports_until(self, t: float) -> None:
        while self.emu.next_due_s() <= t:
            now = self.emu.next_due_s()
            sts = self.emu.due(now)
            t0 = time.perf_counter()
            for st in sts:
                q = (0.0, 0.0, math.sin(0.5 * st.yaw), math.cos(0.5 * st.yaw))
                self.fm.report_state(StateReport(st.agv_id, st.stamp_s, st.x, st.y,
                                                 st.speed_mps, st.status, q), now_s=now)
            self.report_s += time.perf_counter() - t0
            self.reports += len(sts)

    def cycle(self, due: float, gc_as_node: bool = True):
        t0 = time.perf_counter()
        with collector_paused() if gc_as_node else nullcontext(), CollectorTime() as col:
            res = self.rc.run(due, self.cfg, clock=lambda: due + time.perf_counter() - t0,
                              wait=False)
        took = time.perf_counter() - t0
        self.collector_s.append(sum(col.s))  # (0 when paused)
        self.full_collections += col.n[2]
        if res.commands:
            self.rc.handed_out(res, due + took)
        return res, took


def main(argv=None) -> int:
    a = parse_args(argv)
    print(f"machine: {machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        b = Bench(a, Path(tmp))
    if a.gc == "node":
        freeze_long_lived()
    T = a.period
    walls, published, late, commanded = [], 0, 0, []
    prof = cProfile.Profile() if a.profile else None
    pending = None  # (deliver at, commands)
    for k in range(1, a.warmup + a.cycles + 1):
        due = k * T
        if pending is not None:
            b.reports_until(pending[0])
            for c in pending[1]:
                b.emu.on_command(c.agv_id, c, pending[0])
            pending = None
        b.reports_until(due)
        measured = k > a.warmup
        if measured and prof is not None:
            prof.enable()
        res, took = b.cycle(due, a.gc == "node")
        if measured and prof is not None:
            prof.disable()
        if res.commands:
            pending = (due + took, res.commands)
        if measured:
            walls.append(took)
            published += bool(res.commands)
            late += bool(res.not_published)
            commanded.append(len(res.commands))
        if k == a.warmup:
            b.report_s, b.reports = 0.0, 0
            b.collector_s, b.full_collections = [], 0
    w = np.array(walls) * 1e3
    col = np.array(b.collector_s) * 1e3
    out = {"agvs": a.agvs, "rate_hz": a.rate_hz, "solver": a.solver, "params": a.planner,
           "gc": a.gc,
           "cycles": len(walls), "published": published, "late": late,
           "commanded_min": min(commanded), "cycle_ms": {
               q: round(float(np.percentile(w, p)), 1)
               for q, p in (("p50", 50), ("p90", 90), ("p99", 99), ("max", 100))},
           "report_us_per_state": round(1e6 * b.report_s / max(1, b.reports), 1),
           "reports": b.reports,
           "collector_ms_per_cycle": {q: round(float(np.percentile(col, p)), 1)
                                      for q, p in (("p50", 50), ("max", 100))},
           "full_collections": b.full_collections}
    print(f"{a.agvs} AGVs at {a.rate_hz} Hz, solver {a.solver}, params {a.planner}, gc {a.gc}: "
          f"{len(walls)} cycles, published {published}, late {late}, AGVs commanded "
          f"min {min(commanded)}")
    print(f"  cycle wall ms (due -> commands built): {out['cycle_ms']}")
    print(f"  state intake: {out['report_us_per_state']} us per state "
          f"({b.reports} states)")
    print(f"  garbage collector within the cycles: ms per cycle {out['collector_ms_per_cycle']}"
          f", full collections {b.full_collections} in {len(walls)} cycles")
    b.fm.shutdown()
    if prof is not None:
        st = pstats.Stats(prof)
        cum = {}
        for (file, _line, fn), (_cc, _nc, _tt, ct, _callers) in st.stats.items():
            for label, suffix, name in PARTS:
                if fn == name and file.endswith(suffix):
                    cum[label] = cum.get(label, 0.0) + ct
        n = len(walls)
        out["profile_ms_per_cycle"] = {lab: round(1e3 * cum.get(lab, 0.0) / n, 1)
                                       for lab, _, _ in PARTS}
        print("  cProfile, cumulative ms per cycle (profiled, so slower than above):")
        for lab, v in out["profile_ms_per_cycle"].items():
            print(f"    {lab:<38} {v:8.1f}")
        print("  top functions by own time:")
        st.sort_stats("tottime").print_stats(15)
    if a.json:
        write_json(Path(a.json), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
