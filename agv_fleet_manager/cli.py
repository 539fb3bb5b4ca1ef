"""The ``agv-fleet`` command: simulate, compare controllers, check plant files, list backends."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from .control.params import add_cli_options
from .core.blocks import check_blocks, find_blocks
from .core.cells import CellGraph
from .core.plant import PlantFileError, check_fleet_starts, load_plant
from .core.plant_files import find_plant
from .core.types import PlanningConfig

if TYPE_CHECKING:
    from .control.detours import DetourPolicy
    from .core.plant import Plant


class CliError(Exception):
    """A refusal of the command line's input: main() prints its one-line message (the bad
    value and the fix) and exits 2."""


# ---------------------------------------------------------------------------------------------
# Checking the input: numbers (argparse types), plant files, backends


def _number(kind: type, lo: float, hi: float | None = None, *, above: bool = False,
            what: str = ""):
    """An argparse ``type=`` converter to ``kind`` (int or float) that refuses NaN, infinity
    and values outside ``[lo, hi]`` (``(lo, hi]`` with ``above``), naming the bad value."""
    if not what:
        low = f"> {lo:g}" if above else f">= {lo:g}"
        what = (f"{'an integer' if kind is int else 'a number'} {low}"
                + (f" and <= {hi:g}" if hi is not None else ""))

    def convert(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if not math.isfinite(v) or (v <= lo if above else v < lo) or (
                hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return v

    convert.__name__ = kind.__name__  # argparse names the type in some messages
    return convert


_SECONDS = _number(float, 0.0, above=True, what="a number of seconds > 0")
_INSTANT = _number(float, 0.0, what="a plant time in seconds >= 0")
# cycle c solves with seed + c, and the solvers take seeds below 2^32 (the planner
# parameter 'seed' has the same range)
_SEED = _number(int, 0, 2**31 - 1, what="an integer in [0, 2147483647]")
_DOMAIN_ID = _number(int, 0, 232, what="a ROS_DOMAIN_ID, an integer in [0, 232]")


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad argument is one line on stderr (exit 2), not the usage too."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see {self.prog} --help)\n")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _plant_error(exc: PlantFileError) -> str:
    """A plant file's error on one line: a YAML parse error as its line, column and problem
    (PyYAML's own message spans several lines and echoes the source)."""
    yaml_error = exc.__context__
    mark = getattr(yaml_error, "problem_mark", None)
    if exc.where == "YAML" and mark is not None:
        return (f"{exc.source}: YAML: cannot parse line {mark.line + 1}, column "
                f"{mark.column + 1}: {_one_line(getattr(yaml_error, 'problem', '') or '')}")
    return _one_line(exc)


def _plant_files_in(folder: Path) -> list[Path]:
    """The plant files (YAML, MovingAI .map) in ``folder``, else in its ``plants`` folder."""
    for d in (folder, folder / "plants"):
        found = sorted(f for ext in ("*.yaml", "*.yml", "*.map") for f in d.glob(ext)
                       if f.is_file())
        if found:
            return found
    return []


def _load_plant(name: str, option: str = "--plant"):
    """The plant ``name`` (a file or a shipped name) names.

    Raises:
        CliError: a folder (naming the plant files in it), a missing, unreadable or
            malformed file, or one that fails validation — one line each.
    """
    path = Path(name)
    if path.is_dir():
        files = _plant_files_in(path)
        hint = (f"it holds {', '.join(str(f) for f in files[:8])}"
                f"{' ...' if len(files) > 8 else ''}" if files else
                "it holds no plant files (*.yaml, *.map)")
        raise CliError(f"{option} {name!r} is a folder, not a plant file; {hint}; give one "
                       f"of them, or a shipped plant name such as 'paper'")
    try:
        return load_plant(find_plant(name))
    except PlantFileError as exc:
        raise CliError(f"{option}: {_plant_error(exc)}") from None
    except UnicodeDecodeError as exc:
        raise CliError(f"{option} {name!r} is not a text file ({exc.reason} at byte "
                       f"{exc.start}); give a plant YAML file or a MovingAI .map") from None
    except OSError as exc:
        raise CliError(f"{option} {name!r}: cannot read it: {exc.strerror or exc}") from None


def _check_backend(name: str, option: str, options: str = "", workers: int = 0) -> None:
    """Refuse, before anything runs, a backend that cannot run here.

    The planner would fall back to its backup on every cycle when its backend is
    unavailable (``qpu`` without a D-Wave token, ``gurobi`` without gurobipy): a run that
    exits 0 and measures a different controller. Refusing up front with the reason and the
    fix is the clearer answer, so the command line does not fall back for that.
    """
    from .control.params import solver_options
    from .solvers.registry import get_backend

    try:
        backend = get_backend(name, **solver_options(name, options, workers))
    except TypeError as exc:  # an option it does not take
        raise CliError(f"--backend-options {options!r}: backend {name!r} does not take them "
                       f"({_one_line(exc)}); give an option to one backend only as "
                       "NAME.key=value (e.g. qpu.mock=true)") from None
    try:
        av = backend.availability()
    finally:
        close = getattr(backend, "close", None)
        if close is not None:
            close()
    if av:
        return
    inner = getattr(backend, "child", backend)
    fix = ""
    if getattr(inner, "mock", None) is False:  # the backend has an offline mock
        fix = (f"; or plan on its offline mock: --backend-options "
               f"{name.removesuffix('+split')}.mock=true")
    raise CliError(f"{option} {name!r} cannot run here: {_one_line(av.reason)}{fix}")


@contextlib.contextmanager
def _stdout_to_stderr(enabled: bool = True):
    """While the block runs, file descriptor 1 goes to stderr.

    C libraries print to fd 1 themselves (highspy prints "Running HiGHS ..." when a solver
    is created), past any ``sys.stdout`` redirection; with ``--json`` stdout must hold the
    JSON only. Python's own ``sys.stdout`` is flushed on both sides, so what the block
    printed through it also lands on stderr when ``sys.stdout`` writes to fd 1.
    """
    if not enabled:
        yield
        return
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no fd 1 at all
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


# ---------------------------------------------------------------------------------------------
# Subcommands


def _config(args, plant) -> PlanningConfig:
    return PlanningConfig(
        dt_s=args.dt, speed_mps=plant.params.speed_mps, horizon_s=args.horizon,
        period_s=args.period, safety_distance_m=plant.params.safety_distance_m,
        priority_rule=args.priority_rule,
    )


class _Setup(NamedTuple):
    """``simulate``'s checked arguments, shared by the runs of every controller."""

    names: list[str]
    plant: Plant
    config: PlanningConfig
    detours: DetourPolicy | None
    backend_options: str
    split_workers: int


def _simulation_setup(args) -> _Setup:
    """``simulate``'s arguments, checked before anything runs.

    Raises:
        CliError, ValueError: naming the bad value.
    """
    from .control.factory import controller_names
    from .control.params import cli_planner_values, planner_settings

    names = [n.strip() for n in args.controller.split(",") if n.strip()]
    if not names:
        raise CliError(f"--controller {args.controller!r} names no controller; give one or "
                       "several comma-separated (e.g. --controller conventional,sa)")
    plant = _load_plant(args.plant)
    try:
        cfg = _config(args, plant)
    except ValueError as exc:
        raise CliError(f"--dt/--period/--horizon: {_one_line(exc)}") from None
    try:
        detours, options, workers = planner_settings(cli_planner_values(args))
    except (TypeError, ValueError) as exc:  # --wait-gain nan, --split-workers -1, ...
        text = re.sub(r"parameter '(\w+)'", lambda m: "--" + m[1].replace("_", "-"),
                      _one_line(exc))
        raise CliError(f"planner options: {text}") from None
    known = controller_names()
    for name in names:
        if name not in known:
            raise CliError(f"--controller: unknown controller {name!r}; known: "
                           f"{', '.join(known)}")
        if name != "conventional":
            _check_backend(name, "--controller", options, workers)
    if args.backup:
        if args.backup not in known or args.backup == "conventional":
            raise CliError(f"--backup: {args.backup!r} is not a solver backend; use '' for "
                           f"none or one of: {', '.join(n for n in known if n != 'conventional')}")
        _check_backend(args.backup, "--backup")
    if args.figures and Path(args.figures).exists() and not Path(args.figures).is_dir():
        raise CliError(f"--figures {args.figures!r} is a file; give a folder for the "
                       "waiting-time maps")
    return _Setup(names, plant, cfg, detours, options, workers)


def _simulate(args, name: str, setup: _Setup, progress: bool):
    from .control.factory import make_controller
    from .control.params import solver_options
    from .sim.simulator import Simulator

    _, plant, cfg, detours, options, workers = setup
    cells = CellGraph(plant, cfg.cell_length_m)
    ctl = make_controller(name, plant, cells, cfg, seed=args.seed, time_limit_s=args.time_limit,
                          backup=args.backup or None,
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
    results, figures = [], []
    with _stdout_to_stderr(args.json):  # --json: stdout holds the JSON only
        setup = _simulation_setup(args)  # every refusal before the first simulation
        for name in setup.names:
            res, fig = _simulate(args, name, setup,
                                 progress=not args.json and sys.stderr.isatty())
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
            plant = _load_plant(f, option="plant file")
            cells = CellGraph(plant, plant.params.speed_mps * args.dt)
        except (CliError, ValueError) as exc:
            print(f"ERROR {_one_line(exc)}", file=sys.stderr)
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
    ap = _Parser(prog="agv-fleet", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="simulate a plant under one or more controllers")
    s.add_argument("--plant", default="paper", help="plant YAML/.map file or shipped name")
    s.add_argument("--controller", default="sa",
                   help="controller name, or several comma-separated to compare "
                   "(conventional, sa, exact, highs, gurobi, cpsat, greedy, ...)")
    s.add_argument("--duration", type=_SECONDS, default=1000.0, help="plant time (s)")
    s.add_argument("--seed", type=_SEED, default=0)
    s.add_argument("--period", type=_SECONDS, default=3.0, help="control period T (s)")
    s.add_argument("--horizon", type=_SECONDS, default=5.0, help="planning horizon H (s)")
    s.add_argument("--dt", type=_SECONDS, default=1.0, help="time step (s)")
    s.add_argument("--time-limit", type=_SECONDS, default=1.0, help="solver time limit (s)")
    s.add_argument("--backup", default="greedy",
                   help="backend used when the chosen one fails ('' for none)")
    s.add_argument("--priority-rule", action="store_true",
                   help="the paper's 'Gurobi +' rule: more followers, more weight")
    s.add_argument("--deadlock-timeout", type=_SECONDS, default=60.0,
                   help="an AGV with a task that has not moved this long is a deadlock (s)")
    s.add_argument("--figures", default=None, help="folder for waiting-time maps (PNG)")
    s.add_argument("--json", action="store_true", help="print metrics as JSON")
    add_cli_options(s.add_argument_group("planner (the planner node's parameters of the same "
                                         "names)"))
    s.set_defaults(func=cmd_simulate)
    p = sub.add_parser("plants", help="plant files")
    psub = p.add_subparsers(dest="plants_command", required=True)
    c = psub.add_parser("check", help="validate plant files")
    c.add_argument("files", nargs="+")
    c.add_argument("--dt", type=_SECONDS, default=1.0, help="time step (s)")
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
    r.add_argument("--domain-id", type=_DOMAIN_ID, default=None,
                   help="ROS_DOMAIN_ID for --live")
    r.set_defaults(func=cmd_replay)
    rec = sub.add_parser("record", help="record the demo fleet's topics to a rosbag2 bag")
    rec.add_argument("bag")
    rec.add_argument("--plant", default="paper")
    rec.add_argument("--solver", default="sa")
    rec.add_argument("--duration", type=_SECONDS, default=60.0, help="plant time (s)")
    rec.add_argument("--seed", type=_SEED, default=0)
    rec.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"])
    rec.add_argument("--kill-agv-at", type=_INSTANT, default=None, help="plant time (s)")
    rec.add_argument("--restart-planner-at", type=_INSTANT, default=None,
                     help="plant time (s)")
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
    except (CliError, PlantFileError, ValueError) as exc:
        print(f"agv-fleet: error: {_one_line(exc)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
