#!/usr/bin/env python3
"""Load on the planner node (issue 15 item 5): N emulated AGVs reporting at R Hz each, not in
step with it, over loopback DDS to one real ``planner`` node on wall time. Measures and
prints; never fails on a number.

    .venv/bin/python benchmarks/node_load.py [--cases 1000x1,200x10 | --agvs N --rate-hz R]
        [--duration 60] [--solver sa] [--period 3.0] [-p state_sync_timeout_s=0.05 ...]
        [--agvs-per-process 250] [--profile] [--json out/results/node_load.json]

Per case: a generated warehouse with about 12 aisle nodes per AGV
(:func:`agv_fleet_manager.core.generators.warehouse_plant`, as ``benchmarks/scale.py``)
written to a temporary plant file, the AGVs 2 m apart, each with one far goal (a station
added at it) sent by the ``task_dispatcher`` (mode ``goals``; ``--task-via service``, the
default: answered batches to ``/planner/submit_tasks``; a planner busy with a thousand
reporting AGVs takes one ``/tasks`` sample per round of its callbacks); ``agv_emulator`` processes
(``--agvs-per-process`` AGVs each, random phases, 10 % jitter); the planner with
``--solver``, ``--period`` and the ``-p`` parameters. After a warm-up (every AGV has its task,
or ``--warmup`` s) the emulators' counters are reset and the run is measured for
``--duration`` s:

* cycles: published, dropped as late (status fallback names ``late_tolerance_s``), held;
  commands per AGV per cycle (is every AGV commanded every cycle?);
* latency (ms, measured in the emulators): the cycle's due instant (its timer fired and its
  states were taken: ``cycle_due_s`` in the planner's ``/diagnostics``) to that cycle's
  command (``due``: the planner's reaction, processing and delivery; the planner's share,
  due to its last command published, from ``commands_out_s`` in its ``/diagnostics``, is
  printed beside it); the state a plan was
  built from (by its stamp in the status) to that cycle's command (``used_state``), every
  state to the next command (``every_state``), the command's stamp (the last time step
  before it was sent) to its receipt (``instant``), DDS receipt to the
  callback in the emulator (``dds_cb``), the instant a cycle's plan is for (its status) to
  the AGV taking that cycle's command (``after_instant``; above 0 the AGV took the plan
  after its instant, when the AGVs that took it in time already drive it: for a while the
  fleet drives a mix of two plans), and how many commands were taken so;
* the planner's CPU s (its process tree, ``/proc``) and RSS, the emulators' CPU s, the
  kernel's UDP receive-buffer drops during the window (the whole machine's);
* safety of the true bodies: each emulator's own check (its AGVs against each other, 1 Hz)
  and the whole fleet's every ``--truth-every`` s (each emulator writes its bodies' exact
  poses at the same instants of the clock; they are checked together after the window);
* with ``--profile``: ``py-spy`` (``pip install py-spy``; a measuring tool, not a project
  dependency) samples the planner during the window; its time per cycle by part.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agv_fleet_manager.ros import env as ros_env  # noqa: E402
from agv_fleet_manager.ros import processes  # noqa: E402
from benchmarks import node_load_parts as parts  # noqa: E402


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="1000x1,200x10", help="AGVSxHZ, comma separated")
    ap.add_argument("--agvs", type=int, help="one case: this many AGVs (with --rate-hz)")
    ap.add_argument("--rate-hz", type=float, default=1.0, help="report rate with --agvs")
    ap.add_argument("--duration", type=float, default=60.0, help="measured window, wall s")
    ap.add_argument("--warmup", type=float, default=120.0, help="longest warm-up, wall s")
    ap.add_argument("--solver", default="sa")
    ap.add_argument("--period", type=float, default=3.0, help="planner period_s")
    ap.add_argument("-p", dest="params", action="append", default=[], metavar="NAME=VALUE",
                    help="more planner parameters (repeatable)")
    ap.add_argument("--agvs-per-process", type=int, default=250)
    ap.add_argument("--task-rate", type=float, default=25.0, help="tasks sent per s with "
                    "--task-via topic (the dispatcher's send_rate_hz; /tasks keeps 100)")
    ap.add_argument("--task-via", choices=("service", "topic"), default="service",
                    help="the dispatcher's 'via': answered batches of 100 to "
                    "/planner/submit_tasks, or /tasks")
    ap.add_argument("--tick-hz", type=float, default=0.0,
                    help="the emulators' send timer (Hz); 0: 10 x the report rate, in 20..100 "
                    "(a timer over hundreds of subscriptions costs the emulators CPU that the "
                    "planner shares on this machine)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", action="store_true", help="py-spy the planner")
    ap.add_argument("--truth-every", type=float, default=0.1,
                    help="s between the instants at which the whole fleet's true bodies "
                    "are checked against each other")
    ap.add_argument("--profile-rate", type=int, default=50, help="py-spy samples per s")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--keep-logs", action="store_true")
    a = ap.parse_args(argv)
    cases = [(a.agvs, a.rate_hz)] if a.agvs else []
    for c in ([] if a.agvs else a.cases.split(",")):
        n, x, hz = c.strip().partition("x")
        try:
            cases.append((int(n), float(hz)))
        except ValueError:
            ap.error(f"--cases: {c!r} is not AGVSxHZ (e.g. 1000x1)")
    for n, hz in cases:
        if n < 1 or not 0.2 <= hz <= 50:
            ap.error(f"case {n} AGVs at {hz} Hz: need >= 1 AGV and 0.2..50 Hz")
    a.case_list = cases
    a.planner = dict(parts.parse_param(p) for p in a.params)
    if a.profile and not shutil.which("py-spy", path=str(Path(sys.executable).parent)):
        ap.error("--profile needs py-spy in this venv: .venv/bin/pip install py-spy")
    return a


def start(a, n: int, hz: float, tmp: Path, fleet, env) -> tuple[list, object]:
    """Write the plant and parameters files, start the emulators, the dispatcher and the
    planner; returns (the emulators' processes, the planner's process)."""
    plant, starts, goals = parts.warehouse_case(n, a.seed, tmp)
    ids = list(starts)
    planner = {"plant_file": str(plant), "agv_ids": ids, "solver": a.solver,
               "period_s": a.period, "seed": a.seed, **a.planner}
    planner.setdefault("deadline_s", min(2.0, a.period))
    planner.setdefault("time_limit_s", min(1.0, planner["deadline_s"]))
    emulators = []
    for k, g in enumerate(processes.agv_groups(ids, a.agvs_per_process)):
        name = f"agv_emulator_{k}"
        f = parts.params_file(tmp / f"{name}.yaml", name, {
            "plant_file": str(plant), "agv_ids": g, "start_nodes": [starts[x] for x in g],
            "rate_hz": hz, "jitter": 0.1, "seed": a.seed + k, "check_hz": 1.0,
            "truth_file": str(tmp / f"{name}_truth.jsonl"), "truth_every_s": a.truth_every,
            "tick_hz": a.tick_hz or min(100.0, max(20.0, 10.0 * hz))})
        emulators.append(fleet.start(name, ros_env.node_command(
            "agv_emulator_node", "-r", f"__node:={name}", "--params-file", str(f)), env,
            pipe=True))
    f = parts.params_file(tmp / "task_dispatcher.yaml", "task_dispatcher", {
        "plant_file": str(plant), "mode": "goals", "goals": [f"{x}={goals[x]}" for x in ids],
        "wait_for_subscribers": 1, "send_rate_hz": a.task_rate, "via": a.task_via})
    fleet.start("task_dispatcher", ros_env.node_command(
        "task_dispatcher_node", "--params-file", str(f)), env)
    f = parts.params_file(tmp / "planner.yaml", "planner", planner)
    proc = fleet.start("planner", ros_env.node_command("planner_node", "--params-file",
                                                       str(f)), env)
    return emulators, proc, plant


def run_case(a, n: int, hz: float) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix=f"node_load_{n}x{hz:g}_"))
    env, logs = processes.prepare_run(processes.free_domain_id(), str(tmp / "logs"), "")
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(processes.fastdds_buffers_profile(
        tmp / "fastdds.xml", 4 * 1024 * 1024))
    fleet = processes.Fleet(log_dir=logs)
    t0 = time.monotonic()
    try:
        emulators, planner, plant = start(a, n, hz, tmp, fleet, env)
        run = parts.Run(emulators, fleet, n)
        warm = run.warm_up(a.warmup)
        startup = time.monotonic() - t0
        spy = parts.start_py_spy(planner.popen.pid, a.duration, a.profile_rate, tmp) \
            if a.profile else None
        res = run.measure(a.duration, planner)
        res["whole_fleet"] = parts.whole_fleet_check(
            [tmp / f"agv_emulator_{k}_truth.jsonl" for k in range(len(emulators))], plant,
            *res.pop("window_wall_s"))
        if spy is not None:
            res["profile"] = parts.profile_summary(spy, res["cycles"]["seen"] or 1,
                                                   a.profile_rate, res["planner_cpu_s"])
    finally:
        fleet.stop()
        if not a.keep_logs:
            shutil.rmtree(tmp, ignore_errors=True)
    return {"agvs": n, "rate_hz": hz, "solver": a.solver, "period_s": a.period,
            "truth_every_s": a.truth_every,
            "planner_params": a.planner,
            "startup_s": round(startup, 1), "warm_up": warm,
            "logs": str(logs) if a.keep_logs else None, **res}


def show(r: dict) -> None:
    c, lat = r["cycles"], r["latency_ms"]
    print(f"\n== {r['agvs']} AGVs at {r['rate_hz']:g} Hz, solver {r['solver']}, period "
          f"{r['period_s']} s, {r['planner_params'] or 'default parameters'}")
    print(f"  warm-up: {r['warm_up']}; startup {r['startup_s']} s; window {r['window_s']} s")
    print(f"  cycles {c['seen']}: published {c['published']}, dropped late {c['late']}, "
          f"held (backend hold) {c['hold']}; published plans reached "
          f"{c['commanded_min']}..{c['commanded_max']} of {r['agvs']} AGVs")
    print(f"  commands per AGV per cycle: {r['commands_per_agv_per_cycle']:.3f} "
          f"({r['commands']} commands); AGVs never commanded: {r['never_commanded']}")
    for k in ("due", "used_state", "every_state", "instant", "dds_cb", "after_instant"):
        v = lat[k]
        print(f"  latency {k:>11}: " + (f"n {v['n']}, p50 {v['p50']}, p90 {v['p90']}, "
                                        f"p99 {v['p99']}, max {v['max']} ms" if v["n"]
                                        else "no samples"))
    ta = r.get("taken_after_instant") or {}
    print(f"  commands taken after their plan's instant (after_instant > 0): "
          f"{ta.get('commands')} of {ta.get('of')}")
    tl = r.get("timer_late_ms") or {}
    print(f"  cycle timer callback late (counted in due): p50 {tl.get('p50')}, p99 "
          f"{tl.get('p99')}, max {tl.get('max')} ms")
    pub = r.get("due_to_published_ms") or {}
    print(f"  planner's share of due (cycle due -> its last command published, node clock): "
          f"p50 {pub.get('p50')}, p99 {pub.get('p99')}, max {pub.get('max')} ms")
    for k, v in (r.get("planner_phases_ms") or {}).items():
        print(f"    {k.replace('_', ' ')}: p50 {v.get('p50')}, p99 {v.get('p99')}, max "
              f"{v.get('max')} ms")
    sd, so = r["status_delay_ms"], r["solve_ms"]
    print(f"  cycle instant -> status: p50 {sd.get('p50')} ms, p99 {sd.get('p99')} ms; solve "
          f"p50 {so.get('p50')} ms, p99 {so.get('p99')} ms")
    print(f"  planner CPU {r['planner_cpu_s']} s in {r['window_s']} s "
          f"({r['planner_cpu_pct']} % of a core), RSS {r['planner_rss_mb']} MB (peak "
          f"{r['planner_hwm_mb']} MB); emulators CPU {r['emulator_cpu_s']} s")
    closest = min((v["centre_m"] for v in r["violations"]), default=None)
    print(f"  distance driven by the true bodies in the window: {r.get('distance_m')} m "
          f"({(r.get('distance_m') or 0) / max(1e-9, r['window_s'] * r['agvs']):.3f} m/s "
          "per AGV)")
    w = r["whole_fleet"]
    print(f"  whole fleet, true bodies at {w['instants']} instants {r['truth_every_s']} s apart "
          f"(every emulator's exact poses): closest centres {w['min_centre_m']} m, "
          f"smallest gap {w['min_gap_m']} m; below the safety distance {w['near']} "
          f"(pairs {w['pairs_near']}), touching {w['contacts']}")
    for v in w["worst"][:10]:
        print(f"    {v}")
    print(f"  UDP receive-buffer drops: {r['udp_receive_buffer_errors']}; emulator "
          f"refusals {r['refused']}; near misses (true bodies, per emulator process) "
          f"{r['near_misses']}, closest {closest} m; mock AGV jumps on taking a command "
          f"{r['mock_jumps_on_command']}")
    if "profile" in r:
        print(parts.profile_table(r["profile"]))


def main(argv=None) -> int:
    a = parse_args(argv)
    print(f"machine: {parts.machine_line()}")
    results = []
    for n, hz in a.case_list:
        r = run_case(a, n, hz)
        results.append(r)
        show(r)
    if a.json:
        out = Path(a.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=1, default=lambda v: None if isinstance(
            v, float) and not math.isfinite(v) else str(v)))
        print(f"\nwritten: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
