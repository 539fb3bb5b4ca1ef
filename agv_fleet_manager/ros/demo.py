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
from collections.abc import Mapping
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


_DOMAIN_PROBE = """
import json, sys, time
import rclpy
from rclpy.context import Context
probes = []
for d in map(int, sys.argv[1:]):
    ctx = Context()
    rclpy.init(context=ctx, domain_id=d)
    probes.append((d, rclpy.create_node("agv_fleet_domain_probe", context=ctx)))
time.sleep(float(__import__("os").environ.get("PROBE_S", "3")))  # discovery on loopback
print(json.dumps({d: sorted(set(n.get_node_names()) - {"agv_fleet_domain_probe"})
                  for d, n in probes}))
"""


def free_domain_id(preferred: int | None = None, tries: int = 6, listen_s: float = 3.0,
                   seed: int | None = None) -> int:
    """A ``ROS_DOMAIN_ID`` on which no ROS node is running on this machine now: nodes of
    another run on the same domain (another engineer's test or benchmark) would exchange
    ``/clock``, tasks and states with ours. Listens ``listen_s`` on ``preferred`` (default
    :func:`default_domain_id`) and ``tries - 1`` random others at once; the first quiet one
    wins.

    Raises:
        RuntimeError: ROS not importable, or every candidate busy (the message lists them).
    """
    import random

    rng = random.Random(seed if seed is not None else os.getpid() ^ time.time_ns())
    first = default_domain_id() if preferred is None else int(preferred)
    cands = [first] + rng.sample([d for d in range(1, 233) if d != first], tries - 1)
    env = ros_env.ros_environment(None)
    env["PROBE_S"] = str(listen_s)
    r = subprocess.run([sys.executable, "-c", _DOMAIN_PROBE, *map(str, cands)], env=env,
                       capture_output=True, text=True, timeout=60 + listen_s)
    if r.returncode != 0:
        raise RuntimeError(f"cannot probe ROS domains: {(r.stderr or r.stdout)[-500:]}")
    busy = json.loads(r.stdout.strip().splitlines()[-1])
    for d in cands:
        if not busy[str(d)]:
            return d
    raise RuntimeError(f"ROS domains {cands} all have nodes running ({busy}); stop them or "
                       "pass a domain id")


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


def _yaml_item(x) -> str:
    """A list item for a ``-p`` value (parsed as YAML): strings single-quoted, so that ids
    like ``12,7`` or ``a=b`` stay one string."""
    if isinstance(x, str):
        return "'" + x.replace("'", "''") + "'"
    return str(x)


def ros_params(**kv) -> list[str]:
    """``-p name:=value`` arguments (bools as true/false, lists as ['a','b'])."""
    out = []
    for k, v in kv.items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        elif isinstance(v, (list, tuple)):
            v = "[" + ",".join(_yaml_item(x) for x in v) + "]"
        out += ["-p", f"{k}:={v}"]
    return out


def agv_groups(agv_ids: list[str], per_process: int) -> list[list[str]]:
    n = max(1, per_process)
    return [agv_ids[i:i + n] for i in range(0, len(agv_ids), n)]


def start_nodes(fleet: Fleet, env: dict, *, plant: str, agv_ids: list[str], solver: str,
                duration_s: float, agvs_per_process: int, seed: int,
                planner_params: dict | None = None, monitor_params: dict | None = None,
                emit_states: bool = False, dispatcher_params: dict | None = None,
                start_nodes: Mapping[str, str] | None = None,
                mock_params: dict | None = None) -> Proc:
    """Start the monitor, the mock AGVs, the dispatcher and the planner (all on sim time);
    returns the monitor (JSON lines on its stdout, commands on its stdin).

    ``start_nodes``: AGV id -> plant node it starts at (default: the plant's fleet section);
    ``*_params``: more parameters of those nodes (name -> value)."""
    sim = ros_params(use_sim_time=True, plant_file=plant)
    mon = fleet.start("fleet_monitor", ros_env.node_command(
        "monitor_node", *params_file_args("fleet_monitor"), *sim,
        *ros_params(duration_s=float(duration_s), emit_states=emit_states,
                    **(monitor_params or {}))), env, pipe=True)
    for g in agv_groups(agv_ids, agvs_per_process):
        name = f"mock_agv_{g[0]}" if len(g) == 1 else f"mock_agvs_{g[0]}_{g[-1]}"
        starts = {"start_nodes": [start_nodes[a] for a in g]} if start_nodes else {}
        fleet.start(name, ros_env.node_command(
            "mock_agv_node", "-r", f"__node:={name}", *params_file_args("mock_agv"), *sim,
            *ros_params(agv_ids=g, **starts, **(mock_params or {}))), env)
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


# ---------------------------------------------------------------------------------------------
# One-shot runs on MovingAI grids (benchmarks/movingai_ros.py, the integration test)

#: Vehicle parameters of a MovingAI grid as an AGV plant (as benchmarks/movingai.py sets
#: them): one 1 m cell per 1 s step, at most one AGV per cell, AGV length 0.5 m so that an
#: AGV may enter a cell another is leaving at right angles.
MOVINGAI_PARAMS = {"speed_mps": 1.0, "safety_distance_m": 1.0, "agv_length_m": 0.5}


def write_grid_plant(map_path: str | Path, out_path: str | Path, station_nodes=(),
                     params: Mapping[str, float] = MOVINGAI_PARAMS) -> Path:
    """Write a MovingAI ``.map`` as a plant YAML file that the nodes load: the graph of
    :func:`~agv_fleet_manager.core.plant.load_movingai_map` (node ids ``"x,y"``, two-way
    1 m aisles), vehicle ``params``, and a station at each of ``station_nodes``, named as
    its node (tasks name stations; a ``.map`` has neither stations nor vehicle parameters).
    Derived data for one run (a temporary folder): never write it into the repository.

    Raises:
        PlantFileError: the map cannot be read; ValueError: a station node not on the map.
    """
    import yaml

    from ..core.plant import load_movingai_map

    pl = load_movingai_map(map_path)
    bad = [n for n in station_nodes if n not in pl.graph]
    if bad:
        raise ValueError(f"station node(s) {bad[:5]} are not free cells of {map_path}")
    doc = {"name": pl.name, "description": f"MovingAI grid {Path(map_path).name} as a plant "
           "(written by agv_fleet_manager.ros.demo.write_grid_plant)",
           "params": dict(params),
           "nodes": [{"id": n, "x": d["x"], "y": d["y"]} for n, d in pl.graph.nodes(data=True)],
           "lanes": [{"from": u, "to": v, "two_way": True} for u, v in pl.physical_lanes()],
           "stations": [{"id": n, "node": n} for n in dict.fromkeys(station_nodes)]}
    out = Path(out_path)
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
    out.write_text(yaml.dump(doc, Dumper=dumper, default_flow_style=None, width=4096,
                             sort_keys=False))
    return out


_FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by agv_fleet_manager.ros.demo for one run: scripts/fastdds_loopback.xml (the
     127.0.0.1 locators) with UDP socket buffers of {size} bytes, so that the bursts of a large
     fleet (every AGV's state at each instant, every command at each cycle) are not dropped
     by a full receive buffer (best effort: lost; reliable: repaired seconds later). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>agv_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>{size}</sendBufferSize>
      <receiveBufferSize>{size}</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="agv_loopback_buffers" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>agv_udp</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
      </builtin>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
    </rtps>
  </participant>
</profiles>
"""


def fastdds_buffers_profile(path: str | Path, size_bytes: int) -> Path:
    """Write a Fast DDS profile with UDP buffers of ``size_bytes`` (the kernel caps them at
    ``net.core.rmem_max`` / ``wmem_max``); use it as ``FASTRTPS_DEFAULT_PROFILES_FILE``."""
    if size_bytes < 65536:
        raise ValueError(f"size_bytes must be >= 65536, got {size_bytes}")
    out = Path(path)
    out.write_text(_FASTDDS_PROFILE.format(size=int(size_bytes)))
    return out


def udp_receive_errors() -> int | None:
    """The kernel's count of UDP datagrams dropped for a full receive buffer (Linux), for
    telling whether a run lost DDS samples; None where unknown."""
    try:
        lines = Path("/proc/net/snmp").read_text().splitlines()
    except OSError:
        return None
    rows = [ln.split() for ln in lines if ln.startswith("Udp:")]
    if len(rows) < 2 or "RcvbufErrors" not in rows[0]:
        return None
    return int(rows[1][rows[0].index("RcvbufErrors")])


def process_cpu_s(fleet: Fleet) -> dict[str, float]:
    """CPU time (user + system, s) of each live child and its own children (Linux
    ``/proc``; empty elsewhere): which node is the bottleneck."""
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    stats: dict[int, tuple[int, float]] = {}  # pid -> (ppid, cpu s)
    for d in Path("/proc").glob("[0-9]*"):
        try:
            f = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        stats[int(d.name)] = (int(f[1]), (int(f[11]) + int(f[12])) / tick)
    kids: dict[int, list[int]] = {}
    for pid, (ppid, _) in stats.items():
        kids.setdefault(ppid, []).append(pid)

    def total(pid: int) -> float:
        return stats.get(pid, (0, 0.0))[1] + sum(total(k) for k in kids.get(pid, ()))

    return {p.name: round(total(p.popen.pid), 2) for p in fleet.procs
            if p.popen.poll() is None and p.popen.pid in stats}


def run_one_shot(*, plant: str, starts: Mapping[str, str], goals: Mapping[str, str],
                 solver: str, seed: int = 0, step_s: float = 1.0, period_s: float = 1.0,
                 agvs_per_process: int = 50, max_time_s: float = 2000.0,
                 domain_id: int | None = None, log_dir: str | None = None,
                 timeout_s: float = 3600.0, planner_params: dict | None = None,
                 monitor_params: dict | None = None, clock_params: dict | None = None,
                 progress=None, dds_buffer_bytes: int = 4 * 1024 * 1024) -> dict:
    """One-shot run through real nodes in separate processes on loopback DDS: each AGV from
    ``starts[a]`` to ``goals[a]`` (plant nodes with a station), then parked.

    Starts the monitor (``goals``, ``stop_at_goals``), mock AGVs (``agvs_per_process`` per
    process, at their start nodes), the dispatcher (mode ``goals``: waits for the planner and
    the monitor to read ``/tasks``), the planner (``solver``, ``planner_params``) and, once
    the monitor sees every AGV and every task, the lockstep clock (``step_s``, synced with the
    planner and the AGVs' commands every ``period_s``: ``sync_commands``). Ends when the
    monitor sees every AGV at its goal, after ``max_time_s`` of plant time from the first
    plan, or after ``timeout_s`` wall (then the report is the monitor's so far, with
    ``timed_out``). ``domain_id`` None: a free one (:func:`free_domain_id`).
    ``dds_buffer_bytes``: UDP socket buffers of every node (:func:`fastdds_buffers_profile`;
    0: the shipped profile).

    Returns:
        The monitor's final report (``goal_report`` measures, collisions, latency) plus
        ``wall_s``, ``startup_s``, ``timed_out``, ``processes``, ``cpu_s`` per process,
        ``log_dir``, the first motion cycle's AGVs planned without a task, the clock's last
        ``lockstep_profile`` line (where each step waits) and the kernel's UDP receive-buffer
        drops during the run (``udp_receive_buffer_errors``: the whole machine's).

    Raises:
        RuntimeError: ROS not importable, or a node died (its log is in the message).
    """
    ids = list(starts)
    if set(goals) != set(ids):
        raise ValueError(f"starts and goals name different AGVs: "
                         f"{sorted(set(goals) ^ set(ids))[:10]}")
    entries = [f"{a}={goals[a]}" for a in ids]
    if domain_id is None:
        domain_id = free_domain_id()
    env, logs = prepare_run(domain_id, log_dir, "agv_fleet_oneshot_")
    if dds_buffer_bytes:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(fastdds_buffers_profile(
            logs / "fastdds_buffers.xml", dds_buffer_bytes))
    udp0 = udp_receive_errors()
    fleet = Fleet(log_dir=logs)
    t_wall = time.monotonic()
    statuses: list[dict] = []
    timed_out = False
    cpu: dict[str, float] = {}
    try:
        mon = start_nodes(
            fleet, env, plant=plant, agv_ids=ids, solver=solver, duration_s=max_time_s,
            agvs_per_process=agvs_per_process, seed=seed, start_nodes=starts,
            planner_params={"agv_ids": ids, "period_s": float(period_s),
                            **(planner_params or {})},
            monitor_params={"goals": entries, "stop_at_goals": True, "emit_commands": False,
                            "watch_commands": False, "state_writers": False,
                            **(monitor_params or {})},
            dispatcher_params={"mode": "goals", "goals": entries, "wait_for_subscribers": 2})
        lines = JsonLines(mon.popen.stdout)
        seen = set()

        def ready(e):  # every AGV seen, and both rounds of tasks sent (task_dispatcher_node)
            seen.add(e.get("event"))
            if e.get("event") == "tasks" and e.get("rounds", 0) >= 2:
                seen.add("tasks twice")
            return {"watching", "tasks twice"} <= seen

        wait_event(lines, fleet, ready, timeout_s, "the monitor to see every AGV and every "
                   "task twice")
        # The planner's last tasks may still be in its queue: a moment for it (it says
        # nothing before its first cycle).
        time.sleep(2.0)
        startup = time.monotonic() - t_wall
        n_sim = len(agv_groups(ids, agvs_per_process)) + 3  # + planner, dispatcher, monitor
        start_clock(fleet, env, plant=plant, n_sim_nodes=n_sim, step_s=step_s,
                    period_s=period_s,
                    clock_params={"agv_ids": ids, "sync_commands": True,
                                  "wait_timeout_s": 30.0, "plan_wait_timeout_s": 60.0,
                                  "startup_timeout_s": 120.0, **(clock_params or {})})

        def on_event(ev):
            if ev.get("event") == "status" and ev.get("cycle"):
                st = {k: ev.get(k) for k in ("t", "cycle", "solve_time_s", "fallback",
                                             "at_goal", "without_task", "agv_count")}
                st["message"] = (ev.get("message") or "")[:300]
                statuses.append(st)
                if progress:
                    progress(ev)

        def final(e):
            return e.get("event") == "report" and e.get("final")

        try:
            report = wait_event(lines, fleet, final, max(1.0, timeout_s - startup),
                                "every AGV at its goal", on_event=on_event)
        except RuntimeError as exc:
            if "timed out" not in str(exc):
                raise
            timed_out = True
            cpu = process_cpu_s(fleet)
            mon.popen.stdin.write(json.dumps({"cmd": "quit"}) + "\n")
            mon.popen.stdin.flush()
            report = wait_event(lines, fleet, final, 60.0, "the final report after 'quit'",
                                on_event=on_event)
        if not cpu:
            cpu = process_cpu_s(fleet)
    finally:
        fleet.stop()
    moving = next((s for s in statuses if s["t"] is not None
                   and report.get("window_s") and s["t"] >= report["window_s"][0] - 1e-6),
                  None)
    udp1 = udp_receive_errors()
    clock_log = logs / "sim_clock.log"
    prof = [ln.split("]: ", 1)[-1] for ln in (clock_log.read_text(errors="replace")
                                              .splitlines() if clock_log.exists() else ())
            if "lockstep profile" in ln]
    report.update(wall_s=round(time.monotonic() - t_wall, 2), startup_s=round(startup, 2),
                  udp_receive_buffer_errors=None if udp0 is None or udp1 is None
                  else udp1 - udp0, dds_buffer_bytes=dds_buffer_bytes,
                  lockstep_profile=prof[-1] if prof else None,
                  timed_out=timed_out, processes=len(fleet.procs), cpu_s=cpu,
                  log_dir=str(logs), domain_id=domain_id, solver=solver,
                  agvs_per_process=agvs_per_process,
                  step_s=step_s, period_s=period_s,
                  first_cycle_without_task=(moving or {}).get("without_task"),
                  status_cycles=len(statuses), first_statuses=statuses[:3])
    report.pop("waiting_s_per_cell", None)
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
