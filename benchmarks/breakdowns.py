#!/usr/bin/env python3
"""AGVs that break down between two cycles, with another AGV's command about to take it near
them (issue 15 item 2; ``agv_fleet_manager/control/hazard.py``): the same runs with the
planner's out-of-cycle holds on (as shipped) and off. Measures and prints; never fails on
a number.

    .venv/bin/python benchmarks/breakdowns.py [--agvs 20] [--trials 20] [--rate-hz 1]
        [--solver greedy] [--period 3.0] [--json out/results/breakdowns.json]

One trial, in-process on a simulated clock (as ``benchmarks/soak.py``): the planner node's
cycle (:class:`~agv_fleet_manager.control.report_cycle.ReportCycle`) on the ``node_load``
warehouse (``--agvs`` AGVs, each with one far goal), the AGV emulator (mock AGV motion,
reports at ``--rate-hz`` with 10 % jitter from random phases), a cycle every ``--period``
s whose commands are delivered SOLVE_S later; each state report goes to the planner as it
is sent, and the holds the planner asks for then are delivered at once. From BREAK_FROM_S
on, every half second, the first AGV driving between two cells with another AGV whose
command takes it within the safety distance of the first one's cell in the next 3 s (and
that is not that close yet) breaks down (the emulator's ``breakdown`` fault: it stops
where it is, reports STATUS_ERROR and takes no command) and stays broken. The other arm
replays the trial (same seed, same AGV broken at the same instant) with the holds off.

Safety: the emulator's independent check of the true bodies every 0.1 s: centres closer
than the safety distance (a breach) and bodies touching (a contact), counted in samples,
and the least centre distance of the run.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agv_fleet_manager.control.factory import make_fleet_manager, planner_controller  # noqa: E402
from agv_fleet_manager.control.messages import StateReport, TaskSpec, command_cell_at  # noqa: E402
from agv_fleet_manager.control.params import planner_config_from_params  # noqa: E402
from agv_fleet_manager.control.report_cycle import ReportCycle  # noqa: E402
from agv_fleet_manager.core.cells import CellGraph  # noqa: E402
from agv_fleet_manager.core.clearance import plane_conflicts  # noqa: E402
from agv_fleet_manager.core.plant import load_plant  # noqa: E402
from agv_fleet_manager.core.routes import RouteDatabase  # noqa: E402
from agv_fleet_manager.ros.mock_vehicle import MockAgv  # noqa: E402
from agv_fleet_manager.sim.emulator import Emulator  # noqa: E402
from benchmarks import node_load_parts as parts  # noqa: E402
from benchmarks.common import machine, write_json  # noqa: E402

STEP_S = 0.02  # the simulated clock's step
SOLVE_S = 0.3  # a cycle's commands are delivered this long after its instant
BREAK_FROM_S = 12.0  # no breakdown before this (every AGV has its task and drives)
LOOK_S = (1.0, 2.0, 3.0)  # "about to come near": within these seconds of the command
CHECK_EVERY = 5  # steps between safety checks (0.1 s)


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agvs", type=int, default=20)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--rate-hz", type=float, default=1.0)
    ap.add_argument("--solver", default="greedy")
    ap.add_argument("--period", type=float, default=3.0)
    ap.add_argument("--duration", type=float, default=30.0, help="simulated s per trial")
    ap.add_argument("--json")
    return ap.parse_args(argv)


def _setup(n: int, seed: int, rate_hz: float, solver: str, period_s: float, holds: bool):
    with tempfile.TemporaryDirectory() as tmp:
        plant_file, starts, goals = parts.warehouse_case(n, seed, Path(tmp))
        plant = load_plant(plant_file)
    ids = list(starts)
    cfg = planner_config_from_params({"plant_file": str(plant_file), "agv_ids": ids,
                                      "solver": solver, "period_s": period_s, "seed": seed},
                                     plant.params, ids)
    cells = CellGraph(plant, cfg.planning.cell_length_m)
    fm = make_fleet_manager(cfg, plant, cells, RouteDatabase(cells),
                            planner_controller(solver, cfg, plant, cells))
    if not holds:  # the same planner without its out-of-cycle holds
        fm._stopped = lambda v, now_s: None
    for agv, g in goals.items():
        if fm.set_task(TaskSpec(f"goal-{agv}", agv, (g,), loop=False)) is not None:
            raise RuntimeError(f"task for {agv} refused")
    pp = plant.params
    emu = Emulator(cells, {a: cells.node_cell[starts[a]] for a in ids}, pp.speed_mps, MockAgv,
                   dict.fromkeys(ids, rate_hz), 0.1, pp.safety_distance_m,
                   {a: plant.footprint(a) for a in ids}, 0.0, seed)
    return cfg, fm, ReportCycle(fm), emu


def _about_to_come_near(fm, emu, near, t: float) -> tuple[str, str] | None:
    """(AGV driving between two cells, AGV whose command takes it near the first one's cell
    within LOOK_S, not near it yet), the first such pair, or None."""
    ptr, idx = near
    tracks = fm.tracker.tracks
    for x, u in emu.units.items():
        v = u.vehicle
        if u.mover is not None or getattr(v, "target", None) is None:
            continue
        zone = set(idx[ptr[v.cell]:ptr[v.cell + 1]].tolist())
        for y, tr in tracks.items():
            if y == x or tr.command is None:
                continue
            if command_cell_at(tr.command, t) in zone:
                continue
            if any(command_cell_at(tr.command, t + d) in zone for d in LOOK_S):
                return x, y
    return None


def trial(n: int, seed: int, rate_hz: float = 1.0, solver: str = "greedy",
          period_s: float = 3.0, duration_s: float = 30.0, holds: bool = True,
          breakdown: tuple[str, float] | None = None) -> dict:
    """One run; ``breakdown`` (AGV, instant) replays a trial's breakdown, else it is picked
    as the module says."""
    cfg, fm, rc, emu = _setup(n, seed, rate_hz, solver, period_s, holds)
    pc = plane_conflicts(fm.cells, cfg.planning.safety_distance_m)
    T = cfg.planning.period_s
    pending: list = []
    sent_holds = 0
    broke = None
    k = 0
    t = 0.0
    try:
        while t < duration_s:
            t = round(k * STEP_S, 6)
            k += 1
            if broke is None and t >= BREAK_FROM_S and k % 25 == 0:
                if breakdown is not None:
                    if t >= breakdown[1] - 1e-9:
                        broke = (breakdown[0], t, "")
                else:
                    pair = _about_to_come_near(fm, emu, (pc.near_ptr, pc.near_idx), t)
                    broke = (pair[0], t, pair[1]) if pair else None
                if broke is not None:
                    emu.set_faults(broke[0], {"breakdown": True}, t)
            for st in emu.due(t):
                q = (0.0, 0.0, math.sin(0.5 * st.yaw), math.cos(0.5 * st.yaw))
                fm.report_state(StateReport(st.agv_id, st.stamp_s, st.x, st.y, st.speed_mps,
                                            st.status, q), now_s=t)
                for c in fm.take_holds():
                    sent_holds += 1
                    emu.on_command(c.agv_id, c, t)
            if t > 0 and abs(t / T - round(t / T)) < 1e-9:
                res = rc.run(t, cfg, clock=lambda t=t: t + SOLVE_S, wait=False)
                if res.commands:
                    rc.handed_out(res, t + SOLVE_S)
                    pending.append((t + SOLVE_S, res.commands))
            for when, cmds in [p for p in pending if p[0] <= t + 1e-9]:
                pending.remove((when, cmds))
                for c in cmds:
                    emu.on_command(c.agv_id, c, t)
            if k % CHECK_EVERY == 0:
                emu.check(t)
    finally:
        fm.shutdown()
    m = emu.metrics
    return {"seed": seed, "holds_on": holds,
            "breakdown": None if broke is None else {"agv": broke[0], "t_s": broke[1],
                                                     "coming": broke[2]},
            "holds_sent": sent_holds, "min_centre_m": round(m.min_centre_m, 3),
            "breach_samples": m.near, "contact_samples": m.contacts,
            "refused": m.refused, "checks": m.checks,
            "safety_distance_m": cfg.planning.safety_distance_m}


def pair(n: int, seed: int, **kw) -> tuple[dict, dict]:
    """(holds on, holds off) for one trial: the second replays the first's breakdown."""
    on = trial(n, seed, holds=True, **kw)
    b = on["breakdown"]
    off = trial(n, seed, holds=False, breakdown=(b["agv"], b["t_s"]) if b else (
        "", math.inf), **kw)
    return on, off


def _totals(runs: list[dict]) -> dict:
    done = [r for r in runs if r["breakdown"] is not None]
    return {"trials_with_a_breakdown": len(done),
            "with_a_breach": sum(r["breach_samples"] > 0 for r in done),
            "with_a_contact": sum(r["contact_samples"] > 0 for r in done),
            "least_centre_m": min((r["min_centre_m"] for r in done), default=None),
            "holds_sent": sum(r["holds_sent"] for r in done),
            "safety_distance_m": runs[0]["safety_distance_m"] if runs else None}


def main(argv=None) -> int:
    a = parse_args(argv)
    print(f"machine: {machine()}")
    kw = {"rate_hz": a.rate_hz, "solver": a.solver, "period_s": a.period,
          "duration_s": a.duration}
    on_runs, off_runs = [], []
    for s in range(a.trials):
        on, off = pair(a.agvs, s, **kw)
        on_runs.append(on)
        off_runs.append(off)
        b = on["breakdown"]
        print(f"trial {s}: " + (f"{b['agv']} broke down at {b['t_s']:.2f} s ({b['coming']} "
                                "was coming)" if b else "no breakdown picked")
              + f"; holds on: least {on['min_centre_m']} m, breach/contact samples "
              f"{on['breach_samples']}/{on['contact_samples']}, {on['holds_sent']} held; "
              f"off: least {off['min_centre_m']} m, {off['breach_samples']}/"
              f"{off['contact_samples']}", flush=True)
    out = {"machine": machine(), "args": vars(a),
           "totals": {"holds_on": _totals(on_runs), "holds_off": _totals(off_runs)},
           "runs": {"holds_on": on_runs, "holds_off": off_runs}}
    for arm, tot in out["totals"].items():
        print(f"{arm}: {tot}")
    if a.json:
        write_json(Path(a.json), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
