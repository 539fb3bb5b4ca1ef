"""Running the nodes as separate processes (the demo, one-shot runs, the integration tests).

:class:`Fleet` starts child processes with their logs in one folder and stops them all;
:class:`JsonLines` reads the ``fleet_monitor``'s JSON lines; :func:`start_nodes` and
:func:`start_clock` start the package's nodes on ``use_sim_time`` over loopback DDS on a
domain of their own (:func:`free_domain_id`: one on which no other run's nodes are heard, so
that two runs on one machine never exchange ``/clock``, tasks or states);
:func:`wait_event` waits, bounded, for a monitor event while watching for dead nodes. Also:
Fast DDS UDP buffers for large fleets, the kernel's UDP drop count and per-process CPU time.
"""

from __future__ import annotations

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


def vda_starts(plant: str, agv_ids: list[str]) -> dict[str, tuple[str, float, float, float]]:
    """Where each AGV's mock VDA 5050 vehicle starts: (plant node, x, y, heading along its
    first lane), from the plant file's fleet section (as the DDS mock AGVs)."""
    import math

    from ..core.cells import CellGraph
    from ..core.plant import load_plant

    pl = load_plant(plant)
    cells = CellGraph(pl, pl.params.speed_mps * 1.0)
    fleet = {f.agv_id: f.start for f in pl.fleet}
    out = {}
    for a in agv_ids:
        node = fleet.get(a)
        if node not in cells.node_cell:
            raise ValueError(f"AGV {a!r} has no start node in plant {pl.name!r}; add it to the "
                             "plant file's fleet section")
        c = cells.node_cell[node]
        nxt = min((m[1] for m in cells.directed_moves if m[0] == c), default=c)
        (x, y), (x2, y2) = cells.xy[c], cells.xy[nxt]
        out[a] = (str(node), float(x), float(y), math.atan2(y2 - y, x2 - x))
    return out


def start_vda_nodes(fleet: Fleet, env: dict, *, plant: str, agv_ids: list[str], solver: str,
                    duration_s: float, seed: int, broker, version: str = "2.1",
                    state_period_s: float = 0.1, manufacturer: str = "agv_fleet_manager",
                    planner_params: dict | None = None, monitor_params: dict | None = None,
                    bridge_params: dict | None = None, emit_states: bool = False,
                    pick_s: float | None = None, drop_s: float | None = None) -> Proc:
    """The fleet over VDA 5050, all on wall time: the monitor, one mock VDA 5050 vehicle
    process per AGV (user ``vehicle`` of ``broker``, a
    :class:`~agv_fleet_manager.vda5050.broker.MosquittoBroker`), the ``vda5050_bridge``
    (user ``fleet``), the dispatcher and the planner; returns the monitor (as
    :func:`start_nodes`). Passwords go to the children in ``VDA5050_MQTT_PASSWORD``.
    ``pick_s`` / ``drop_s``: how long a vehicle's pick / drop takes (``--pick-s`` /
    ``--drop-s``; None: the mock vehicle's default)."""
    from ..core.plant import load_plant

    wall = ros_params(use_sim_time=False, plant_file=plant)
    mon = fleet.start("fleet_monitor", ros_env.node_command(
        "monitor_node", *params_file_args("fleet_monitor"), *wall,
        *ros_params(**{"duration_s": float(duration_s), "emit_states": emit_states,
                       "agv_ids": agv_ids, **(monitor_params or {})})), env, pipe=True)
    pl = load_plant(plant)
    vehicle_env = {**env, "VDA5050_MQTT_PASSWORD": broker.users["vehicle"]}
    actions = [arg for flag, v in (("--pick-s", pick_s), ("--drop-s", drop_s))
               if v is not None for arg in (flag, str(float(v)))]
    for a, (node, x, y, theta) in vda_starts(plant, agv_ids).items():
        fleet.start(f"vda_vehicle_{a}", [
            sys.executable, "-m", "agv_fleet_manager.vda5050.mock_vehicle", "--broker",
            broker.url("vehicle"), "--manufacturer", manufacturer, "--serial", a, "--version",
            version, "--x", str(x), "--y", str(y), "--theta", str(theta), "--map-id", pl.name,
            "--last-node-id", node, "--speed", str(pl.params.speed_mps), "--state-period",
            str(state_period_s), "--tick", "0.05", "--max-runtime", "86400", *actions],
            vehicle_env)
    fleet.start("vda5050_bridge", ros_env.node_command(
        "vda5050_bridge_node", *params_file_args("vda5050_bridge"), *wall, *ros_params(
            broker_url=broker.url("fleet"), major_version=int(version.split(".")[0]),
            manufacturer=manufacturer, agv_ids=agv_ids, **(bridge_params or {}))),
        {**env, "VDA5050_MQTT_PASSWORD": broker.users["fleet"]})
    fleet.start("task_dispatcher", ros_env.node_command(
        "task_dispatcher_node", *params_file_args("task_dispatcher"), *wall,
        *ros_params(seed=seed, agv_ids=agv_ids)), env)
    fleet.start("planner", ros_env.node_command(
        "planner_node", *params_file_args("planner"), *wall,
        *ros_params(**{"solver": solver, "seed": seed, "agv_ids": agv_ids,
                       **(planner_params or {})})), env)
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


_FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by agv_fleet_manager.ros.processes for one run: scripts/fastdds_loopback.xml (the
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
