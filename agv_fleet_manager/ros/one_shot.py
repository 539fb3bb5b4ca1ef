"""One-shot runs through the real nodes: MovingAI-style, each AGV from a start to a goal,
then parked (``benchmarks/movingai_ros.py``, the integration test).

:func:`write_grid_plant` turns a MovingAI ``.map`` into a plant file the nodes load;
:func:`run_one_shot` starts the monitor, mock AGVs, the dispatcher (one task per AGV), the
planner and the lockstep clock (which also waits for every AGV's command: the run is the
same every time) as separate processes and returns the monitor's report.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from pathlib import Path

from ..core.movingai import MOVINGAI_PARAMS as _MAI
from .processes import (
    Fleet,
    JsonLines,
    agv_groups,
    fastdds_buffers_profile,
    free_domain_id,
    prepare_run,
    process_cpu_s,
    start_clock,
    start_nodes,
    udp_receive_errors,
    wait_event,
)

#: Vehicle parameters of a MovingAI grid as an AGV plant (those of benchmarks/movingai.py,
#: :data:`~agv_fleet_manager.core.movingai.MOVINGAI_PARAMS`).
MOVINGAI_PARAMS = {"speed_mps": _MAI.speed_mps, "safety_distance_m": _MAI.safety_distance_m,
                   "agv_length_m": _MAI.agv_length_m, "agv_width_m": _MAI.agv_width_m}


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
    if domain_id is None:
        domain_id = free_domain_id()
    env, logs = prepare_run(domain_id, log_dir, "agv_fleet_oneshot_")
    if dds_buffer_bytes:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(fastdds_buffers_profile(
            logs / "fastdds_buffers.xml", dds_buffer_bytes))
    udp0 = udp_receive_errors()
    fleet = Fleet(log_dir=logs)
    t_wall = time.monotonic()
    run = _OneShotRun(fleet, progress)
    try:
        lines = _start_and_wait_ready(
            fleet, env, plant=plant, starts=starts, goals=goals, solver=solver, seed=seed,
            period_s=period_s, agvs_per_process=agvs_per_process, max_time_s=max_time_s,
            timeout_s=timeout_s, planner_params=planner_params,
            monitor_params=monitor_params)
        startup = time.monotonic() - t_wall
        n_sim = len(agv_groups(ids, agvs_per_process)) + 3  # + planner, dispatcher, monitor
        start_clock(fleet, env, plant=plant, n_sim_nodes=n_sim, step_s=step_s,
                    period_s=period_s,
                    clock_params={"agv_ids": ids, "sync_commands": True,
                                  "wait_timeout_s": 30.0, "plan_wait_timeout_s": 60.0,
                                  "startup_timeout_s": 120.0, **(clock_params or {})})
        report = run.final_report(lines, max(1.0, timeout_s - startup))
    finally:
        fleet.stop()
    report.update(wall_s=round(time.monotonic() - t_wall, 2), startup_s=round(startup, 2),
                  udp_receive_buffer_errors=_difference(udp0, udp_receive_errors()),
                  dds_buffer_bytes=dds_buffer_bytes, lockstep_profile=_clock_profile(logs),
                  timed_out=run.timed_out, processes=len(fleet.procs), cpu_s=run.cpu,
                  log_dir=str(logs), domain_id=domain_id, solver=solver,
                  agvs_per_process=agvs_per_process, step_s=step_s, period_s=period_s,
                  first_cycle_without_task=run.first_moving_status(report).get("without_task"),
                  status_cycles=len(run.statuses), first_statuses=run.statuses[:3])
    report.pop("waiting_s_per_cell", None)
    return report


def _start_and_wait_ready(fleet: Fleet, env: dict, *, plant: str, starts: Mapping[str, str],
                          goals: Mapping[str, str], solver: str, seed: int, period_s: float,
                          agvs_per_process: int, max_time_s: float, timeout_s: float,
                          planner_params: dict | None, monitor_params: dict | None
                          ) -> JsonLines:
    """Start every node but the clock; return once the monitor has seen every AGV and every
    task twice (both rounds of the dispatcher, see ``task_dispatcher_node``)."""
    ids = list(starts)
    entries = [f"{a}={goals[a]}" for a in ids]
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

    def ready(e):
        seen.add(e.get("event"))
        if e.get("event") == "tasks" and e.get("rounds", 0) >= 2:
            seen.add("tasks twice")
        return {"watching", "tasks twice"} <= seen

    wait_event(lines, fleet, ready, timeout_s, "the monitor to see every AGV and every task "
               "twice")
    # The planner's last tasks may still be in its queue: a moment for it (it says nothing
    # before its first cycle).
    time.sleep(2.0)
    return lines


class _OneShotRun:
    """The planner statuses of a one-shot run as the monitor relays them, and its end: the
    final report, or on timeout the monitor's report so far (``timed_out``)."""

    def __init__(self, fleet: Fleet, progress=None):
        self.fleet, self.progress = fleet, progress
        self.statuses: list[dict] = []
        self.timed_out = False
        self.cpu: dict[str, float] = {}

    def _on_event(self, ev: dict) -> None:
        if ev.get("event") == "status" and ev.get("cycle"):
            st = {k: ev.get(k) for k in ("t", "cycle", "solve_time_s", "fallback", "at_goal",
                                         "without_task", "agv_count")}
            st["message"] = (ev.get("message") or "")[:300]
            self.statuses.append(st)
            if self.progress:
                self.progress(ev)

    def final_report(self, lines: JsonLines, timeout_s: float) -> dict:
        def final(e):
            return e.get("event") == "report" and e.get("final")

        try:
            report = wait_event(lines, self.fleet, final, timeout_s, "every AGV at its goal",
                                on_event=self._on_event)
        except RuntimeError as exc:
            if "timed out" not in str(exc):
                raise
            self.timed_out = True
            self.cpu = process_cpu_s(self.fleet)
            mon = self.fleet.get("fleet_monitor")
            mon.popen.stdin.write(json.dumps({"cmd": "quit"}) + "\n")
            mon.popen.stdin.flush()
            report = wait_event(lines, self.fleet, final, 60.0, "the final report after "
                                "'quit'", on_event=self._on_event)
        if not self.cpu:
            self.cpu = process_cpu_s(self.fleet)
        return report

    def first_moving_status(self, report: dict) -> dict:
        """The first status at or after the report's window start (the first motion)."""
        w = report.get("window_s")
        return next((s for s in self.statuses if s["t"] is not None and w
                     and s["t"] >= w[0] - 1e-6), {})


def _difference(a: int | None, b: int | None) -> int | None:
    return None if a is None or b is None else b - a


def _clock_profile(logs: Path) -> str | None:
    """The clock's last ``lockstep profile`` log line (where each step waited)."""
    f = logs / "sim_clock.log"
    prof = [ln.split("]: ", 1)[-1] for ln in (f.read_text(errors="replace").splitlines()
                                              if f.exists() else ()) if "lockstep profile" in ln]
    return prof[-1] if prof else None
