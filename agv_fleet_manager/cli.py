"""The ``agv-fleet`` command: simulate, compare controllers, check plant files, list backends."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .control.params import add_cli_options
from .core.blocks import check_blocks, find_blocks
from .core.cells import CellGraph
from .core.plant import PlantFileError, check_fleet_starts, load_plant
from .core.plant_files import find_plant
from .core.types import PlanningConfig


def _config(args, plant) -> PlanningConfig:
    return PlanningConfig(
        dt_s=args.dt, speed_mps=plant.params.speed_mps, horizon_s=args.horizon,
        period_s=args.period, safety_distance_m=plant.params.safety_distance_m,
        priority_rule=args.priority_rule,
    )


def _simulate(args, name: str, progress: bool):
    from .control.factory import make_controller
    from .control.params import cli_planner_values, planner_settings, solver_options
    from .sim.simulator import Simulator

    plant = load_plant(find_plant(args.plant))
    cfg = _config(args, plant)
    cells = CellGraph(plant, cfg.cell_length_m)
    detours, options, workers = planner_settings(cli_planner_values(args))
    ctl = make_controller(name, plant, cells, cfg, seed=args.seed, time_limit_s=args.time_limit,
                          backup=args.backup,
                          backend_options=(solver_options(name, options, workers)
                                           if name != "conventional" else None))
    sim = Simulator(plant, cells, cfg, ctl, deadlock_timeout_s=args.deadlock_timeout,
                    detours=detours)
    bar = None
    if progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=args.duration, unit="s", desc=f"{name:>12}", file=sys.stderr,
                       leave=False, bar_format="{desc}: {percentage:3.0f}%|{bar}| "
                       "{n:.0f}/{total:.0f} s plant time [{elapsed}<{remaining}]")
        except ImportError:
            bar = None
    last = [0.0]

    def tick(t):
        if bar is not None:
            bar.update(t - last[0])
            last[0] = t

    res = sim.run(args.duration, progress=tick)
    if bar is not None:
        bar.close()
    figure = None
    if args.figures:
        from .sim.figures import waiting_map

        figure = waiting_map(cells, res.waiting_s_per_cell,
                             Path(args.figures) / f"waiting_{name}.png",
                             title=f"Waiting time, {plant.name}, {name}, {args.duration:.0f} s")
    return res, figure


_COLUMNS = [
    ("controller", "{}"), ("working %", "{:.1f}"), ("waiting %", "{:.1f}"),
    ("laps/h", "{:.0f}"), ("collisions", "{}"), ("near misses", "{}"),
    ("min dist m", "{:.2f}"), ("min gap m", "{:.2f}"), ("deadlocks", "{}"),
    ("p50 ms", "{:.2f}"), ("p99 ms", "{:.2f}"), ("max ms", "{:.2f}"), ("fallbacks", "{}"),
]


def _row(r) -> list:
    return [r.controller, 100 * r.working_rate, 100 * r.waiting_rate, r.throughput_laps_per_h,
            r.collisions, r.near_misses, r.min_distance_m, r.min_gap_m, r.deadlocks,
            r.latency_ms["p50"], r.latency_ms["p99"], r.latency_ms["max"], r.fallbacks]


def format_table(results) -> str:
    rows = [[fmt.format(v) for (_, fmt), v in zip(_COLUMNS, _row(r))] for r in results]
    heads = [h for h, _ in _COLUMNS]
    widths = [max(len(h), *(len(r[k]) for r in rows)) for k, h in enumerate(heads)]
    line = "  ".join(h.rjust(w) for h, w in zip(heads, widths))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(out)


def cmd_simulate(args) -> int:
    names = [n.strip() for n in args.controller.split(",") if n.strip()]
    results, figures = [], []
    for name in names:
        res, fig = _simulate(args, name, progress=not args.json and sys.stderr.isatty())
        results.append(res)
        if fig:
            figures.append(fig)
    if args.json:
        print(json.dumps([r.as_dict() for r in results], indent=2))
    else:
        print(f"plant {args.plant}, {args.duration:.0f} s plant time, seed {args.seed}")
        print(format_table(results))
        print("min dist: smallest distance between two AGVs' centres in the plane (safety "
              f"distance {results[0].safety_distance_m:g} m); min gap: smallest clearance "
              "between two bodies; collisions: bodies overlapping; near misses: centres "
              "closer than the safety distance (measured by the simulator, in the plane)")
        if len(results) > 1:
            base = results[0]
            for r in results[1:]:
                print(f"{r.controller}: working rate {100 * r.working_rate:.1f} % vs "
                      f"{base.controller} {100 * base.working_rate:.1f} % "
                      f"({100 * (r.working_rate - base.working_rate):+.1f} points)")
        for f in figures:
            print(f"waiting-time map: {f}")
    return 1 if any(r.collisions for r in results) else 0


def cmd_plants_check(args) -> int:
    status = 0
    for f in args.files:
        try:
            plant = load_plant(f)
            cells = CellGraph(plant, plant.params.speed_mps * args.dt)
        except (PlantFileError, OSError) as exc:
            print(f"ERROR {exc}", file=sys.stderr)
            status = 1
            continue
        cfg = PlanningConfig(dt_s=args.dt, speed_mps=plant.params.speed_mps,
                             safety_distance_m=plant.params.safety_distance_m,
                             horizon_s=args.dt, period_s=args.dt)  # the separation counts
        findings = check_blocks(plant, cells, cfg)
        starts = check_fleet_starts(plant)
        errors = [x for x in findings if x.level == "error"] + starts
        print(f"{'ERROR' if errors else 'OK'} {f}: plant {plant.name!r}, "
              f"{plant.graph.number_of_nodes()} nodes, "
              f"{plant.graph.number_of_edges()} lanes, {len(plant.intersections())} "
              f"intersections, {len(plant.stations)} stations, {len(plant.routes)} routes, "
              f"{len(plant.fleet)} AGVs, {cells.num_cells} cells of {cells.cell_length_m} m, "
              f"{len(find_blocks(cells, cfg.min_separation_cells))} blocks (two-way "
              "single-lane aisles and dead-end spurs)")
        print(f"  {_footprint_line(plant)}")
        for x in starts:
            print(f"  ERROR {x}")
        for x in findings:
            print(f"  {x}")
        if errors:
            status = 1
    return status


def _footprint_line(plant) -> str:
    """The bodies, the safety distance and the body clearance it guarantees."""
    from .core.plant_model import required_centre_distance

    p = plant.params
    sizes = {plant.footprint(fe.agv_id) for fe in plant.fleet} | {p.footprint}
    big = max(sizes, key=lambda f: f.diagonal_m)
    worst = p.safety_distance_m - required_centre_distance(big, big)
    listed = ", ".join(f"{f.length_m:g} x {f.width_m:g} m" for f in sorted(
        sizes, key=lambda f: (f.length_m, f.width_m)))
    return (f"AGV bodies {listed}; safety distance {p.safety_distance_m:g} m between centres "
            f"in the plane: bodies at least {worst:.2f} m apart in any headings, "
            f"{p.safety_distance_m - big.length_m:.2f} m nose to tail")


def cmd_backends(args) -> int:
    from .solvers.registry import availability, describe

    for name, doc in describe().items():
        av = availability(name)
        state = "available" if av else f"unavailable: {av.reason}"
        extra = f" ({av.reason})" if av and av.reason else ""
        print(f"{name:>8}  {state}{extra}\n          {doc}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="agv-fleet", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="simulate a plant under one or more controllers")
    s.add_argument("--plant", default="paper", help="plant YAML/.map file or shipped name")
    s.add_argument("--controller", default="sa",
                   help="controller name, or several comma-separated to compare "
                   "(conventional, sa, exact, highs, gurobi, cpsat, greedy, ...)")
    s.add_argument("--duration", type=float, default=1000.0, help="plant time (s)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--period", type=float, default=3.0, help="control period T (s)")
    s.add_argument("--horizon", type=float, default=5.0, help="planning horizon H (s)")
    s.add_argument("--dt", type=float, default=1.0, help="time step (s)")
    s.add_argument("--time-limit", type=float, default=1.0, help="solver time limit (s)")
    s.add_argument("--backup", default="greedy", help="backend used when the chosen one fails")
    s.add_argument("--priority-rule", action="store_true",
                   help="the paper's 'Gurobi +' rule: more followers, more weight")
    s.add_argument("--deadlock-timeout", type=float, default=60.0)
    s.add_argument("--figures", default=None, help="folder for waiting-time maps (PNG)")
    s.add_argument("--json", action="store_true", help="print metrics as JSON")
    add_cli_options(s.add_argument_group("planner (the planner node's parameters of the same "
                                         "names)"))
    s.set_defaults(func=cmd_simulate)
    p = sub.add_parser("plants", help="plant files")
    psub = p.add_subparsers(dest="plants_command", required=True)
    c = psub.add_parser("check", help="validate plant files")
    c.add_argument("files", nargs="+")
    c.add_argument("--dt", type=float, default=1.0)
    c.set_defaults(func=cmd_plants_check)
    b = sub.add_parser("backends", help="list solver backends and whether they can run here")
    b.set_defaults(func=cmd_backends)
    r = sub.add_parser("replay", help="rerun the planner offline on a recorded bag, compare")
    r.add_argument("bag")
    r.add_argument("--plant", default=None, help="plant to replay on (default: the recorded)")
    r.add_argument("-v", "--verbose", action="store_true", help="show differing commands")
    r.add_argument("--live", action="store_true",
                   help="through live topics: a planner node and a replay driver node per "
                   "planner epoch of the bag (needs the ROS 2 setup)")
    r.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for --live")
    r.set_defaults(func=cmd_replay)
    rec = sub.add_parser("record", help="record the demo fleet's topics to a rosbag2 bag")
    rec.add_argument("bag")
    rec.add_argument("--plant", default="paper")
    rec.add_argument("--solver", default="sa")
    rec.add_argument("--duration", type=float, default=60.0, help="plant time (s)")
    rec.add_argument("--seed", type=int, default=0)
    rec.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"])
    rec.add_argument("--kill-agv-at", type=float, default=None, help="plant time (s)")
    rec.add_argument("--restart-planner-at", type=float, default=None, help="plant time (s)")
    rec.set_defaults(func=cmd_record)
    d = sub.add_parser("demo", add_help=False,
                       help="the fleet as real ROS 2 nodes in separate processes "
                       "(agv-fleet demo --help)")
    d.set_defaults(func=None)  # listed for --help only: main() hands 'demo ...' over whole
    return ap


def cmd_replay(args) -> int:
    from .bags.replay import format_result, replay

    if args.live:
        from .ros.live_bags import replay_live

        try:
            r = replay_live(args.bag, args.plant, domain_id=args.domain_id)
        except RuntimeError as exc:  # ROS setup missing, a node died, a timeout
            print(f"agv-fleet replay --live: {exc}", file=sys.stderr)
            return 1
    else:
        r = replay(args.bag, args.plant)
    print(format_result(r, args.verbose))
    return 0 if r.all_valid and r.cycles and not r.different else 1


def cmd_record(args) -> int:
    from .ros.live_bags import record_demo

    try:
        r = record_demo(args.bag, plant=args.plant, solver=args.solver,
                        duration_s=args.duration, seed=args.seed, storage=args.storage,
                        kill_agv_at_s=args.kill_agv_at,
                        restart_planner_at_s=args.restart_planner_at)
    except RuntimeError as exc:
        print(f"agv-fleet: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(r, indent=2))
    return 0



def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["demo"]:  # every option belongs to the demo (agv-fleet demo --help)
        from .ros.demo import main as demo_main

        return demo_main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (PlantFileError, ValueError) as exc:
        print(f"agv-fleet: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
