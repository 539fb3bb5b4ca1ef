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

    agv-fleet-demo --duration 1000 --solver sa
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..control.params import add_cli_options, cli_planner_values
from . import env as ros_env


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log: Path | None


@dataclass
class Fleet:
    """Child processes of one run; :meth:`stop` ends them (SIGTERM, then SIGKILL)."""

    procs: list[Proc] = field(default_factory=list)
    log_dir: Path | None = None

    def start(self, name: str, cmd: list[str], env: dict, pipe: bool = False) -> Proc:
        log = self.log_dir / f"{name}.log"
        with open(log, "wb") as fh:  # the child keeps its own copy of the descriptor
            if pipe:  # stdout: JSON lines for us; stdin: commands; stderr: the log
                p = subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=fh, text=True, bufsize=1)
            else:
                p = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=fh,
                                     stderr=subprocess.STDOUT)
        proc = Proc(name, p, log)
        self.procs.append(proc)
        return proc

    def get(self, name: str) -> Proc:
        return next(p for p in self.procs if p.name == name)

    def dead(self) -> list[Proc]:
        return [p for p in self.procs if p.popen.poll() is not None]

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM each child (rclpy shuts down cleanly on it), SIGKILL what is left."""
        for p in self.procs:
            if p.popen.poll() is None:
                p.popen.send_signal(signal.SIGTERM)
        end = time.monotonic() + timeout_s
        for p in self.procs:
            try:
                p.popen.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait(timeout=5.0)


def log_tail(path: Path | None, lines: int = 15) -> str:
    if path is None or not path.exists():
        return ""
    return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])


class JsonLines:
    """Reads a child's stdout JSON lines on a thread into a queue."""

    def __init__(self, stream):
        self.q: queue.Queue = queue.Queue()
        self._t = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._t.start()

    def _read(self, stream) -> None:
        for line in stream:
            try:
                self.q.put(json.loads(line))
            except json.JSONDecodeError:
                continue
        self.q.put(None)  # EOF

    def get(self, timeout_s: float):
        return self.q.get(timeout=timeout_s)


def default_domain_id() -> int:
    v = os.environ.get("ROS_DOMAIN_ID")
    if v and v.isdigit() and 0 <= int(v) <= 232:
        return int(v)
    return 100 + os.getpid() % 100


def prepare_run(domain_id: int | None, log_dir: str | None, prefix: str
                ) -> tuple[dict, Path]:
    """(children's ROS environment on ``domain_id`` (default: a private one), log folder
    (``log_dir`` or a new temporary one)). Raises RuntimeError when ROS is not importable."""
    domain_id = default_domain_id() if domain_id is None else domain_id
    env = ros_env.ros_environment(domain_id)
    why = ros_env.ros_import_problem(env)
    if why:
        raise RuntimeError(why)
    logs = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix=prefix))
    logs.mkdir(parents=True, exist_ok=True)
    return env, logs


def params_file_args(name: str) -> list[str]:
    """``--params-file FILE`` for node ``name``'s shipped parameters file, or nothing."""
    f = ros_env.params_file(name)
    return ["--params-file", str(f)] if f else []


def ros_params(**kv) -> list[str]:
    """``-p name:=value`` arguments (bools as true/false, lists as [a,b])."""
    out = []
    for k, v in kv.items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        elif isinstance(v, (list, tuple)):
            v = "[" + ",".join(str(x) for x in v) + "]"
        out += ["-p", f"{k}:={v}"]
    return out


def agv_groups(agv_ids: list[str], per_process: int) -> list[list[str]]:
    n = max(1, per_process)
    return [agv_ids[i:i + n] for i in range(0, len(agv_ids), n)]


def start_nodes(fleet: Fleet, env: dict, *, plant: str, agv_ids: list[str], solver: str,
                duration_s: float, agvs_per_process: int, seed: int,
                planner_params: dict | None = None, monitor_params: dict | None = None,
                emit_states: bool = False, dispatcher_params: dict | None = None) -> Proc:
    """Start the monitor, the mock AGVs, the dispatcher and the planner (all on sim time);
    returns the monitor (JSON lines on its stdout, commands on its stdin)."""
    sim = ros_params(use_sim_time=True, plant_file=plant)
    mon = fleet.start("fleet_monitor", ros_env.node_command(
        "monitor_node", *params_file_args("fleet_monitor"), *sim,
        *ros_params(duration_s=float(duration_s), emit_states=emit_states,
                    **(monitor_params or {}))), env, pipe=True)
    for g in agv_groups(agv_ids, agvs_per_process):
        name = f"mock_agv_{g[0]}" if len(g) == 1 else f"mock_agvs_{g[0]}_{g[-1]}"
        fleet.start(name, ros_env.node_command(
            "mock_agv_node", "-r", f"__node:={name}", *params_file_args("mock_agv"), *sim,
            *ros_params(agv_ids=g)), env)
    fleet.start("task_dispatcher", ros_env.node_command(
        "task_dispatcher_node", *params_file_args("task_dispatcher"), *sim,
        *ros_params(seed=seed, **(dispatcher_params or {}))), env)
    fleet.start("planner", ros_env.node_command(
        "planner_node", *params_file_args("planner"), *sim,
        *ros_params(solver=solver, seed=seed, **(planner_params or {}))), env)
    return mon


def start_clock(fleet: Fleet, env: dict, *, plant: str, n_sim_nodes: int, step_s: float,
                period_s: float = 3.0, clock_params: dict | None = None) -> Proc:
    """Start the lockstep clock; it waits for ``n_sim_nodes`` /clock subscribers."""
    cp = {"plant_file": plant, "step_s": float(step_s), "sync_period_s": float(period_s),
          "expected_clock_subscribers": n_sim_nodes, **(clock_params or {})}
    return fleet.start("sim_clock", ros_env.node_command(
        "sim_clock_node", *params_file_args("sim_clock"), *ros_params(**cp)), env)


def wait_event(lines: JsonLines, fleet: Fleet, pred, timeout_s: float, what: str,
               on_event=None) -> dict:
    """The first event from the monitor for which ``pred`` holds (bounded wait).

    Raises:
        RuntimeError: timeout, the monitor ended, or another node died (with its log)."""
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise RuntimeError(f"timed out after {timeout_s:.0f} s waiting for {what}; logs in "
                               f"{fleet.log_dir}")
        try:
            ev = lines.get(min(left, 1.0))
        except queue.Empty:
            dead = [p for p in fleet.dead() if p.name != "fleet_monitor"]
            if dead:
                raise RuntimeError(f"node {dead[0].name} exited ({dead[0].popen.returncode}) "
                                   f"while waiting for {what}:\n{log_tail(dead[0].log)}"
                                   ) from None
            continue
        if ev is None:
            raise RuntimeError(f"the monitor exited while waiting for {what}:\n"
                               f"{log_tail(fleet.get('fleet_monitor').log)}")
        if on_event is not None:
            on_event(ev)
        if pred(ev):
            return ev


def run_demo(*, plant: str = "paper", solver: str = "sa", duration_s: float = 1000.0,
             step_s: float = 0.5, agvs_per_process: int = 1, seed: int = 0,
             domain_id: int | None = None, figure: str | None = None,
             log_dir: str | None = None, timeout_s: float = 3600.0,
             progress=None, planner_params: dict | None = None) -> dict:
    """Run the demo; returns the monitor's final report plus run facts. ``planner_params``:
    more parameters of the planner node (name -> value).

    Raises:
        RuntimeError: ROS not importable, a node died, or no report within ``timeout_s``.
    """
    from ..core.cells import CellGraph
    from ..core.plant import load_plant
    from .config import resolve_plant_file

    plant_path = resolve_plant_file(plant)
    pl = load_plant(plant_path)
    if not pl.fleet:
        raise RuntimeError(f"plant {pl.name!r} has no fleet section to run")
    agv_ids = [f.agv_id for f in pl.fleet]
    domain_id = default_domain_id() if domain_id is None else domain_id
    env, logs = prepare_run(domain_id, log_dir, "agv_fleet_demo_")
    fleet = Fleet(log_dir=logs)
    t_wall = time.monotonic()
    try:
        mon = start_nodes(fleet, env, plant=str(plant_path), agv_ids=agv_ids, solver=solver,
                          duration_s=duration_s, agvs_per_process=agvs_per_process,
                          seed=seed, planner_params=planner_params)
        lines = JsonLines(mon.popen.stdout)
        deadline = time.monotonic() + timeout_s
        wait_event(lines, fleet, lambda e: e.get("event") == "watching", timeout_s,
                   "the monitor to see every AGV")
        n_sim = len(agv_groups(agv_ids, agvs_per_process)) + 3  # + planner, dispatcher, mon
        start_clock(fleet, env, plant=str(plant_path), n_sim_nodes=n_sim, step_s=step_s)
        marks = [0.1]

        def tick(ev):
            if progress and ev.get("event") == "status" and ev.get("cycle"):
                if ev["t"] / (duration_s + 3.0) >= marks[0]:
                    progress(ev["t"], duration_s)
                    marks[0] += 0.1

        report = wait_event(lines, fleet, lambda e: e.get("event") == "report"
                            and e.get("final"), max(1.0, deadline - time.monotonic()),
                            "the final report", on_event=tick)
    finally:
        fleet.stop()
    wall = time.monotonic() - t_wall
    cells = CellGraph(pl, pl.params.speed_mps * 1.0)
    import numpy as np

    from ..sim.figures import waiting_map

    fig = Path(figure or f"agv_fleet_demo_waiting_{solver}.png").resolve()
    waiting_map(cells, np.asarray(report["waiting_s_per_cell"]), fig,
                title=f"Waiting time, {pl.name}, {solver} (ROS nodes), "
                f"{duration_s:.0f} s")
    report.update(wall_s=wall, figure=str(fig), log_dir=str(logs), solver=solver,
                  plant=pl.name, processes=len(fleet.procs), domain_id=domain_id,
                  safety_distance_m=pl.params.safety_distance_m,
                  agv_length_m=pl.params.agv_length_m, duration_s=duration_s)
    return report


def format_report(r: dict) -> str:
    w = r["window_s"]
    lat = r["solve_latency_ms"]
    me, ml = r["min_euclid_m"], r["min_lane_m"]
    lines = [
        f"agv-fleet demo: plant {r['plant']}, solver {r['solver']}, {r['duration_s']:.0f} s "
        f"plant time in {r['wall_s']:.1f} s wall "
        f"({r['duration_s'] / max(r['wall_s'], 1e-9):.2g}x real time)",
        f"  {r['processes']} processes (sim_clock, planner, task_dispatcher, mock AGVs, "
        f"fleet_monitor) on ROS_DOMAIN_ID {r['domain_id']}, loopback DDS",
        f"  working rate {100 * r['working_rate']:.1f} % (waiting {100 * r['waiting_rate']:.1f}"
        f" %) over plant time [{w[0]:.0f}, {w[1]:.0f}] s, {r['agv_steps']} AGV-steps",
        f"  collisions {r['collisions']}, safety-distance violations "
        f"{r['safety_violations']}; min distance "
        f"{'-' if me is None else f'{me:.2f}'} m straight, "
        f"{'-' if ml is None else f'{ml:.2f}'} m along lanes (safety "
        f"{r['safety_distance_m']} m, AGV length {r['agv_length_m']} m; measured by the "
        f"monitor over {r['instants_checked']} instants)",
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
                    help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or 100 + pid %% 100)")
    ap.add_argument("--figure", default=None, help="waiting-time map PNG path")
    ap.add_argument("--log-dir", default=None, help="folder for the nodes' logs")
    ap.add_argument("--timeout", type=float, default=3600.0, help="give up after (wall s)")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    add_cli_options(ap.add_argument_group("planner (the planner node's parameters of the same "
                                          "names)"))
    return ap


def main(argv=None) -> int:
    """Entry point of ``agv-fleet-demo`` (and ``agv-fleet demo``): 0 when the monitor saw
    no collision and no safety-distance violation, 1 when it did, 2 on a setup error."""
    args = build_parser().parse_args(argv)

    def progress(t, total):
        print(f"  plant time {t:.0f} / {total:.0f} s", file=sys.stderr, flush=True)

    try:
        r = run_demo(plant=args.plant, solver=args.solver, duration_s=args.duration,
                     step_s=args.step, agvs_per_process=args.agvs_per_process,
                     seed=args.seed, domain_id=args.domain_id, figure=args.figure,
                     log_dir=args.log_dir, timeout_s=args.timeout,
                     progress=None if args.json else progress,
                     planner_params=cli_planner_values(args))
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
