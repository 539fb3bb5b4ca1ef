"""``agv-fleet-demo``: the whole fleet as real ROS 2 nodes in separate processes.

Starts ``fleet_monitor``, one ``mock_agv`` process per AGV (or ``--agvs-per-process``),
``task_dispatcher`` (the paper's four loops), ``planner`` and the lockstep ``sim_clock``, all
on ``use_sim_time`` over loopback DDS on a private ``ROS_DOMAIN_ID``; runs ``--duration`` s
of plant time from the first plan; then prints the working rate, collisions and the minimum
distance the monitor measured itself from the AGV states it observed, the planning latency,
and writes the waiting-time map (the paper's Fig. 3).

Plant time runs faster than real time because the clock is lockstep: it advances as soon as
the AGVs have reported each instant and the planner has published each cycle (see
:mod:`agv_fleet_manager.ros.sim_clock_node`). On a ROS install, ``launch/fleet.launch.py``
starts the same nodes.

With ``--transport vda5050`` the AGVs are mock VDA 5050 vehicles instead (one process each,
:mod:`agv_fleet_manager.vda5050.mock_vehicle`) on a Mosquitto broker started for the run
(loopback, a free port, a generated password file), and the ``vda5050_bridge`` node
stands between them and the planner. That run is on wall time, with no ``sim_clock``: the
vehicles drive and report on their own clocks (VDA 5050 has no lockstep), so ``--duration``
is wall seconds.

    agv-fleet-demo --duration 1000 --solver sa
    agv-fleet-demo --duration 300 --solver sa --transport vda5050 --vda-version 3.0
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
import time
from pathlib import Path

from ..control.params import add_cli_options, cli_planner_values
from .processes import (
    Fleet,
    JsonLines,
    agv_groups,
    free_domain_id,
    prepare_run,
    start_clock,
    start_nodes,
    start_vda_nodes,
    wait_event,
)

TRANSPORTS = ("dds", "vda5050")
#: the planner over VDA 5050 (wall time): a plan up to 1 s late is still handed out. Under the
#: DDS protocol the AGVs drive their timed commands on, so a late plan would contradict where
#: they are (0.25 s); a VDA 5050 vehicle stops at the end of its base and the bridge stitches
#: the late plan there, so dropping it only costs every vehicle a cycle at its base end.
VDA_PLANNER_PARAMS = {"late_tolerance_s": 1.0}


def run_demo(*, plant: str = "paper", solver: str = "sa", duration_s: float = 1000.0,
             step_s: float = 0.5, agvs_per_process: int = 1, seed: int = 0,
             domain_id: int | None = None, figure: str | None = None,
             log_dir: str | None = None, timeout_s: float = 3600.0,
             progress=None, planner_params: dict | None = None, transport: str = "dds",
             vda_version: str = "2.1", state_period_s: float = 0.1) -> dict:
    """Run the demo; returns the monitor's final report plus run facts. ``planner_params``:
    more parameters of the planner node (name -> value). ``domain_id`` None:
    ``$ROS_DOMAIN_ID`` if set, else one on which no other nodes run (:func:`free_domain_id`).
    ``figure``: where to write the waiting-time map (default: in the log folder).
    ``transport``: 'dds' (mock AGVs, lockstep clock) or 'vda5050' (mock VDA 5050 vehicles of
    version ``vda_version`` reporting every ``state_period_s``, Mosquitto, the bridge; wall
    time).

    Raises:
        RuntimeError: ROS not importable, a node died, or no report within ``timeout_s``.
    """
    from ..core.plant import load_plant
    from .config import resolve_plant_file

    plant_path = resolve_plant_file(plant)
    pl = load_plant(plant_path)
    if not pl.fleet:
        raise RuntimeError(f"plant {pl.name!r} has no fleet section to run")
    agv_ids = [f.agv_id for f in pl.fleet]
    if domain_id is None:
        v = os.environ.get("ROS_DOMAIN_ID", "")
        domain_id = int(v) if v.isdigit() and int(v) <= 232 else free_domain_id()
    if transport not in TRANSPORTS:
        raise ValueError(f"transport {transport!r}; use one of {', '.join(TRANSPORTS)}")
    env, logs = prepare_run(domain_id, log_dir, "agv_fleet_demo_")
    fleet = Fleet(log_dir=logs)
    t_wall = time.monotonic()
    common = dict(plant=str(plant_path), agv_ids=agv_ids, solver=solver,
                  duration_s=duration_s, seed=seed, timeout_s=timeout_s, progress=progress,
                  planner_params=planner_params)
    broker = None
    try:
        if transport == "vda5050":
            broker = _start_broker(logs)
            report = _run_vda_nodes(fleet, env, broker=broker, version=vda_version,
                                    state_period_s=state_period_s, **common)
        else:
            report = _run_nodes(fleet, env, step_s=step_s, agvs_per_process=agvs_per_process,
                                **common)
    finally:
        fleet.stop()
        if broker is not None:
            broker.stop()
    wall = time.monotonic() - t_wall
    fig = Path(figure).resolve() if figure else logs / f"waiting_{solver}.png"
    how = "ROS nodes" if transport == "dds" else f"VDA 5050 {vda_version}"
    _waiting_figure(pl, report, fig, f"Waiting time, {pl.name}, {solver} ({how}), "
                    f"{duration_s:.0f} s")
    report.update(wall_s=wall, figure=str(fig), log_dir=str(logs), solver=solver,
                  plant=pl.name, processes=len(fleet.procs) + (broker is not None),
                  domain_id=domain_id, safety_distance_m=pl.params.safety_distance_m,
                  agv_length_m=pl.params.agv_length_m, duration_s=duration_s,
                  transport=transport, vda_version=vda_version if broker else None)
    return report


def _start_broker(logs: Path):
    """Mosquitto for one run: loopback, a free port, users 'fleet' and 'vehicle' with fresh
    random passwords."""
    from ..vda5050.broker import BrokerError, MosquittoBroker

    users = {"fleet": secrets.token_hex(12), "vehicle": secrets.token_hex(12)}
    try:
        return MosquittoBroker(logs / "mosquitto", users).start()
    except BrokerError as exc:
        raise RuntimeError(str(exc)) from None


def _run_vda_nodes(fleet: Fleet, env: dict, *, broker, version: str, state_period_s: float,
                   plant: str, agv_ids: list[str], solver: str, duration_s: float, seed: int,
                   timeout_s: float, progress, planner_params: dict | None) -> dict:
    """Start the VDA 5050 fleet (wall time, no clock); the monitor's final report."""
    mon = start_vda_nodes(fleet, env, plant=plant, agv_ids=agv_ids, solver=solver,
                          duration_s=duration_s, seed=seed, broker=broker, version=version,
                          state_period_s=state_period_s,
                          planner_params={**VDA_PLANNER_PARAMS, **(planner_params or {})})
    lines = JsonLines(mon.popen.stdout)
    deadline = time.monotonic() + timeout_s
    wait_event(lines, fleet, lambda e: e.get("event") == "watching", timeout_s,
               "the monitor to see every vehicle through the bridge")
    return _final_report(lines, fleet, deadline, duration_s, progress)


def _run_nodes(fleet: Fleet, env: dict, *, plant: str, agv_ids: list[str], solver: str,
               duration_s: float, step_s: float, agvs_per_process: int, seed: int,
               timeout_s: float, progress, planner_params: dict | None) -> dict:
    """Start the nodes, then the clock once the monitor sees every AGV; the final report."""
    mon = start_nodes(fleet, env, plant=plant, agv_ids=agv_ids, solver=solver,
                      duration_s=duration_s, agvs_per_process=agvs_per_process, seed=seed,
                      planner_params=planner_params)
    lines = JsonLines(mon.popen.stdout)
    deadline = time.monotonic() + timeout_s
    wait_event(lines, fleet, lambda e: e.get("event") == "watching", timeout_s,
               "the monitor to see every AGV")
    n_sim = len(agv_groups(agv_ids, agvs_per_process)) + 3  # + planner, dispatcher, monitor
    start_clock(fleet, env, plant=plant, n_sim_nodes=n_sim, step_s=step_s)
    return _final_report(lines, fleet, deadline, duration_s, progress)


def _final_report(lines: JsonLines, fleet: Fleet, deadline: float, duration_s: float,
                  progress) -> dict:
    """Wait for the monitor's final report, telling ``progress`` every tenth of the way."""
    marks = [0.1]
    t0 = []

    def tick(ev):
        if progress and ev.get("event") == "status" and ev.get("cycle"):
            t0[:] = t0 or [ev["t"] - 3.0]  # plant time (or wall time) of the first cycle
            if (ev["t"] - t0[0]) / (duration_s + 3.0) >= marks[0]:
                progress(ev["t"] - t0[0], duration_s)
                marks[0] += 0.1

    return wait_event(lines, fleet, lambda e: e.get("event") == "report" and e.get("final"),
                      max(1.0, deadline - time.monotonic()), "the final report",
                      on_event=tick)


def _waiting_figure(pl, report: dict, path: Path, title: str) -> None:
    import numpy as np

    from ..core.cells import CellGraph
    from ..sim.figures import waiting_map

    cells = CellGraph(pl, pl.params.speed_mps * 1.0)
    waiting_map(cells, np.asarray(report["waiting_s_per_cell"]), path, title=title)


def format_report(r: dict) -> str:
    w = r["window_s"]
    lat = r["solve_latency_ms"]
    me, ml, gap = r["min_euclid_m"], r["min_lane_m"], r.get("min_gap_m")
    span = f"plant time [{w[0]:.0f}, {w[1]:.0f}] s"
    if r.get("transport") == "vda5050":
        span = f"{w[1] - w[0]:.0f} s of wall time from the first motion command"
        how = [f"agv-fleet demo over VDA 5050 {r['vda_version']}: plant {r['plant']}, solver "
               f"{r['solver']}, {r['duration_s']:.0f} s (wall time: the vehicles' own clocks) "
               f"in {r['wall_s']:.1f} s wall with start and stop",
               f"  {r['processes']} processes (mosquitto, mock VDA 5050 vehicles, "
               f"vda5050_bridge, planner, task_dispatcher, fleet_monitor) on 127.0.0.1, "
               f"ROS_DOMAIN_ID {r['domain_id']}"]
    else:
        how = [f"agv-fleet demo: plant {r['plant']}, solver {r['solver']}, "
               f"{r['duration_s']:.0f} s plant time in {r['wall_s']:.1f} s wall "
               f"({r['duration_s'] / max(r['wall_s'], 1e-9):.2g}x real time)",
               f"  {r['processes']} processes (sim_clock, planner, task_dispatcher, mock AGVs, "
               f"fleet_monitor) on ROS_DOMAIN_ID {r['domain_id']}, loopback DDS"]
    lines = [
        *how,
        f"  working rate {100 * r['working_rate']:.1f} % (waiting {100 * r['waiting_rate']:.1f}"
        f" %) over {span}, {r['agv_steps']} AGV-steps",
        f"  collisions (bodies overlapping) {r['collisions']}, safety-distance violations "
        f"{r['safety_violations']}; closest two AGVs: centres "
        f"{'-' if me is None else f'{me:.2f}'} m apart in the plane, bodies "
        f"{'-' if gap is None else f'{gap:.2f}'} m apart, "
        f"{'-' if ml is None else f'{ml:.2f}'} m along lanes (safety distance "
        f"{r['safety_distance_m']} m between centres, AGV length {r['agv_length_m']} m; "
        f"measured by the monitor over {r['instants_checked']} instants)",
        f"  planning latency (planner's solve, wall): p50 {lat['p50']:.1f} ms, p99 "
        f"{lat['p99']:.1f} ms, max {lat['max']:.1f} ms; {r['cycles']} cycles, "
        f"{r['fallbacks']} fallbacks, backends {r['backends']}",
        f"  waiting-time map: {r['figure']}",
        f"  node logs: {r['log_dir']}",
    ]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="agv-fleet-demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--plant", default="paper", help="plant file or shipped name")
    ap.add_argument("--solver", default="sa", help="planner solver, or conventional")
    ap.add_argument("--duration", type=float, default=1000.0,
                    help="plant time to run from the first plan (s)")
    ap.add_argument("--step", type=float, default=0.5, help="lockstep clock step (s)")
    ap.add_argument("--agvs-per-process", type=int, default=1,
                    help="mock AGVs per process (1: one process each)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--domain-id", type=int, default=None,
                    help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else one with no nodes on it)")
    ap.add_argument("--figure", default=None,
                    help="waiting-time map PNG path (default: in the log folder)")
    ap.add_argument("--log-dir", default=None, help="folder for the nodes' logs")
    ap.add_argument("--timeout", type=float, default=3600.0, help="give up after (wall s)")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    ap.add_argument("--transport", choices=TRANSPORTS, default="dds",
                    help="dds: mock AGVs on DDS, lockstep clock; vda5050: mock VDA 5050 "
                    "vehicles on a Mosquitto broker through the vda5050_bridge, wall time")
    ap.add_argument("--vda-version", choices=("2.1", "3.0"), default="2.1",
                    help="with --transport vda5050: the protocol version")
    ap.add_argument("--state-period", type=float, default=0.1,
                    help="with --transport vda5050: longest time between two state messages "
                    "of a vehicle (s)")
    add_cli_options(ap.add_argument_group("planner (the planner node's parameters of the same "
                                          "names)"))
    return ap


def main(argv=None) -> int:
    """Entry point of ``agv-fleet-demo`` (and ``agv-fleet demo``): 0 when the monitor saw
    no collision and no safety-distance violation, 1 when it did, 2 on a setup error."""
    args = build_parser().parse_args(argv)

    def progress(t, total):
        print(f"  {'wall' if args.transport == 'vda5050' else 'plant'} time {t:.0f} / "
              f"{total:.0f} s", file=sys.stderr, flush=True)

    try:
        r = run_demo(plant=args.plant, solver=args.solver, duration_s=args.duration,
                     step_s=args.step, agvs_per_process=args.agvs_per_process,
                     seed=args.seed, domain_id=args.domain_id, figure=args.figure,
                     log_dir=args.log_dir, timeout_s=args.timeout,
                     progress=None if args.json else progress,
                     planner_params=cli_planner_values(args), transport=args.transport,
                     vda_version=args.vda_version, state_period_s=args.state_period)
    except (RuntimeError, ValueError) as exc:
        print(f"agv-fleet-demo: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        r = dict(r)
        r.pop("waiting_s_per_cell", None)
        print(json.dumps(r, indent=2))
    else:
        print(format_report(r))
    return 1 if r["collisions"] or r["safety_violations"] else 0


if __name__ == "__main__":
    sys.exit(main())
