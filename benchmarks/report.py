#!/usr/bin/env python3
"""Generate docs/results.md from the saved benchmark JSON (working_rates.json, tts.json) and
the figures folder. Everything on the page comes from those files; nothing is measured here.

    .venv/bin/python benchmarks/report.py --results docs/results --figures docs/figures \\
        --out docs/results.md
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import report_sections  # noqa: E402
from benchmarks import scale as scale_mod  # noqa: E402
from benchmarks import tts as tts_mod  # noqa: E402
from benchmarks import working_rates as wr_mod  # noqa: E402
from benchmarks.common import load_tts  # noqa: E402


def _rel(p: Path, md: Path) -> str:
    return os.path.relpath(p, md.parent).replace(os.sep, "/")


def _machine(m: dict) -> list[str]:
    pk = ", ".join(f"{k} {v}" for k, v in m["packages"].items() if v)
    return [f"- machine: `{m['platform']}`, {m['processor']}, {m['cpu_count']} CPUs "
            f"(shared with other work while measuring), Python {m['python']}",
            f"- packages: {pk}"]


def _records_for_print(recs):
    out = []
    for r in recs:
        r = dict(r)
        if "p0" in r and r.get("tts_s") is None:
            r["tts_s"] = float("inf")
        out.append(r)
    return out


def _gave_out(records) -> dict:
    """Per backend not run at larger sizes: its last measurement, which made it stop."""
    out = {}
    for name in dict.fromkeys(r["backend"] for r in records):
        mine = [r for r in records if r["backend"] == name]
        done = [r for r in mine if "p0" in r]
        if not done:
            continue
        last = max(done, key=lambda r: r["size"])
        later = [r for r in mine if r["size"] > last["size"]]
        if not later:
            continue
        why = [r.get("note", "") for r in later if "licence" in r.get("note", "")]
        out[name] = (f"{why[0]} at {later[0]['size']}" if why else
                     f"last measured at {last['size']} (P0 {last['p0']:.3g}, "
                     f"{tts_mod.fmt_s(last['t_solve_s'])} per solve)")
    return out


def _maneuvers(m: dict | None) -> str:
    """"started (finished / aborted), search max" of a run's maneuver counts."""
    if not m:
        return "-"
    if not m.get("started"):
        return "0"
    return (f"{m['started']} ({m['finished']} / {m['aborted']}), "
            f"{m['search_s_max'] * 1000:.0f} ms")


def _movingai(results: Path) -> list[str]:
    """Section "One-shot MovingAI runs" from movingai_*.json (benchmarks/movingai.py)."""
    runs = [(f.stem, json.loads(f.read_text())) for f in sorted(results.glob("movingai_*.json"))]
    lifelong = [(n, r) for n, r in runs if r.get("mode") == "lifelong"]
    runs = [(n, r) for n, r in runs if r.get("mode", "one-shot") == "one-shot"]
    if not runs and not lifelong:
        return []
    L = ["## MovingAI runs (issue 7)", "",
         "One-shot: each AGV from its `.scen` start to its goal, then parked there (it may still "
         "move aside for others). One grid cell per step, at most one AGV per cell, no swaps. Sum "
         "of costs and makespan in steps (an AGV's cost is the last time it came to rest at its "
         "goal), given only when every agent arrived. 'stalls' counts episodes of an AGV with a "
         "task not moving for 60 s; 'unresolved' those still stalled at the end. 'maneuvers' "
         "counts the coordinated maneuvers the deadlock rule started (finished / aborted in "
         "brackets) and the longest search for one; that search runs in the simulator, outside the"
         " planner's cycle and its latency. The map files are not in the repository (MovingAI "
         "benchmark data; pass their paths).",
         "", "| run | map | agents | backend | detours | seed | reached | sum of costs | "
         "makespan | collisions | stalls | unresolved | maneuvers | p50 / p99 ms | wall s |",
         "|---|---|--:|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
    for name, r in runs:
        lat = r.get("latency_ms", {})
        L.append(f"| {name} | {r['map']} | {r['agents']} | `{r['backend']}` | "
                 f"{'on' if r['detours'] else 'off'} | {r.get('seed', '')} | "
                 f"{r['success']}/{r['agents']} | {r['sum_of_costs'] or '-'} | "
                 f"{r['makespan'] or '-'} | {r['collisions']} | {r['stall_episodes']} | "
                 f"{r['unresolved_deadlocks']} | {_maneuvers(r.get('maneuvers'))} | "
                 f"{lat.get('p50', 0):.1f} / "
                 f"{lat.get('p99', 0):.1f} | {r['wall_s']:.0f} |")
    target = [r for _, r in runs if r["map"].startswith("warehouse-10-20-10-2-1")
              and r["agents"] == 400 and r["detours"]]
    if target:
        ok = [r for r in target if r["all_reached"]]
        clean = all(r["collisions"] == 0 and r["unresolved_deadlocks"] == 0 for r in target)
        how = ("0 collisions and 0 unresolved in all" if clean
               else "with collisions or unresolved deadlocks")
        L += ["", "Issue 7's target, warehouse-10-20-10-2-1 with 400 agents, every agent at its "
              f"goal: {len(ok)} of {len(target)} runs with detours (seeds "
              f"{', '.join(str(r.get('seed', '?')) for r in target)}), {how}: "
              f"{'met' if len(ok) == len(target) and clean else 'not met'}"]
    if lifelong:
        L += ["", "Lifelong: each AGV from its `.scen` start, and on every arrival a new goal, a "
              "random free cell of the map (seeded), for the whole run: throughput.", "",
              "| run | map | agents | backend | detours | seed | plant s | tasks | tasks/h | "
              "tasks/step | collisions | stalls | unresolved | maneuvers | p50 / p99 ms | "
              "wall s |",
              "|---|---|--:|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
        for name, r in lifelong:
            lat = r.get("latency_ms", {})
            L.append(f"| {name} | {r['map']} | {r['agents']} | `{r['backend']}` | "
                     f"{'on' if r['detours'] else 'off'} | {r.get('seed', '')} | "
                     f"{r['simulated_s']:g} | {r['tasks_done']} | "
                     f"{r['throughput_tasks_per_h']:g} | {r['tasks_per_step']:g} | "
                     f"{r['collisions']} | {r['stall_episodes']} | "
                     f"{r['unresolved_deadlocks']} | {_maneuvers(r.get('maneuvers'))} | "
                     f"{lat.get('p50', 0):.1f} / {lat.get('p99', 0):.1f} | "
                     f"{r['wall_s']:.0f} |")
    cmds = [r["command"] for _, r in runs + lifelong if r.get("command")]
    L += [""] + [f"- command: `.venv/bin/python {c}`" for c in cmds] + [""]
    return L


def _scale(results: Path) -> list[str]:
    """Section "Scale (issue 7)" from scale.json (benchmarks/scale.py); empty without it."""
    f = results / "scale.json"
    if not f.exists():
        return []
    s = json.loads(f.read_text())
    c = s["config"]
    L = ["## Scale (issue 7)", "",
         "Generated warehouses (one-way aisles between 8x3-node shelf blocks, about 12 aisle "
         "nodes per AGV), AGVs started 2 m apart, lifelong: a new random pick location on every "
         "arrival. Each run plans every T = "
         f"{c['period_s']:g} s for the number of cycles in the table (cycles x T of plant "
         "time; the simulator counts a deadlock when an AGV with a task has not moved for "
         "60 s), solver time limit "
         f"{c['time_limit_s']:g} s, seed {c['seed']}. Latency is the planner's whole cycle "
         "(build the problem, solve, validate the plan); p99 over that many cycles is close "
         "to the maximum. `highs+split` is exact: singleton components take their best "
         "candidate, small components are solved by the frontier DP "
         "(`solvers/frontier.py`), the rest by HiGHS, so every cycle is the monolithic "
         "optimum ('optimal' counts the cycles proven so). Peak RSS is the benchmark "
         "process's, which only grows (sizes run in ascending order; the route database "
         "keeps one shortest-path tree per destination). Rows without a mark are the "
         "paper's model alone (one path per AGV, no coordination rules); '+ rules' rows run "
         "the coordination rules as the planner node does by default (detours, standoffs, "
         "maneuvers: more candidates per AGV, so more binaries and a longer build). "
         f"Wall time {s['wall_s']:.0f} s.", "",
         scale_mod.table(s), ""]
    goals = scale_mod.targets(s)
    if s.get("exact"):
        L += ["### Exact optimum of ~100 000 binaries", "",
              "`crossings`: pairs of AGVs approaching a shared intersection of a ring-grid "
              "plant (the solver study's instances, `benchmarks/common.crossing_instance`); "
              "`warehouse`: one busy snapshot (AGVs 2 m apart, each on its shortest path to "
              "one of 64 pick locations). `highs+split` runs with the per-cycle time limit; "
              "the DP-off and monolithic HiGHS runs are the comparison and the independent "
              "check of the optimum (same objective: "
              + ", ".join(f"{e['instance']} {'yes' if e['matches_monolithic'] else 'NO'}"
                          for e in s["exact"])
              + "; plans through the validator: "
              + ", ".join(f"{e['instance']} {'ok' if e.get('validator_ok') else 'REJECTED'}"
                          for e in s["exact"]) + ").", "",
              scale_mod.exact_table(s), ""]
    if goals:
        L += ["Issue 7's targets (benchmarks on 2 cores):", "", *goals, ""]
    L += _machine(s["machine"])
    for r in s["runs"]:
        load = ", ".join(f"{x:.1f}" for x in r["load_average_at_start"])
        L.append(f"- command: `.venv/bin/python {r['command']}` ({r['wall_s']:.0f} s; load "
                 f"average 1/5/15 min when it started: {load})")
    L.append("")
    return L


def _movingai_ros(results: Path) -> list[str]:
    """Section "MovingAI through the ROS nodes" from ros_movingai_*.json
    (benchmarks/movingai_ros.py)."""
    runs = [(f.stem, json.loads(f.read_text()))
            for f in sorted(results.glob("ros_movingai_*.json"))]
    if not runs:
        return []
    L = ["## MovingAI through the ROS nodes (issue 13)", "",
         "The same one-shot run twice: in-process (the simulator drives the fleet manager) and "
         "through the real nodes in separate processes over loopback DDS (the `planner` node, "
         "mock AGVs 50 per process, the dispatcher with one task per AGV, the `fleet_monitor` "
         "as the independent check of collisions and arrivals from the AGVs' reported states, "
         "also between reports, and the lockstep clock, which also waits for every AGV's "
         "command). Sum of costs and makespan in steps; in the ROS run an AGV's cost counts "
         "from the first cycle that planned every AGV. The node numbers its cycles from 1 (its "
         "cycle 0 is the start-up status), the simulator from 0, and a backend's seed is the "
         "run's seed plus the cycle: the ROS run with seed 0 makes the plans of the in-process "
         "run with seed 1 (checked at a2dff7e: the ROS run's 56139 / 293 were that code's "
         "in-process seed-1 sum of costs and makespan).", "",
         "| run | code | agents | backend | reached (in-process / ROS) | sum of costs "
         "(in-process / ROS) | ratio | makespan | collisions (ROS monitor) | ROS wall s |",
         "|---|---|--:|---|--:|--:|--:|--:|--:|--:|"]
    for name, r in runs:
        a, b = r["inprocess"], r["ros"]
        ratio = r["ratio_sum_of_costs"]
        code = r.get("source", {}).get("at_start", {}).get("commit", "")[:7] or "-"
        L.append(f"| {name} | {code} | {r['agents']} | `{r['backend']}` | {a['success']} / "
                 f"{b['success']} | {a['sum_of_costs'] or '-'} / {b['sum_of_costs'] or '-'} | "
                 f"{'-' if ratio is None else f'{ratio:.4f}'} | {a['makespan'] or '-'} / "
                 f"{b['makespan'] or '-'} | {b['collisions']} | {b['wall_s']:.0f} |")
    L += [""] + [f"- command: `.venv/bin/python {r['command']}`" for _, r in runs] + [""]
    return L


def _block_plants(results: Path) -> list[str]:
    """Section "Two-way aisles and dead-end spurs" from block_plants.json
    (benchmarks/block_plants.py)."""
    f = results / "block_plants.json"
    if not f.exists():
        return []
    d = json.loads(f.read_text())
    L = ["## Two-way aisles and dead-end spurs (issue 13)", "",
         "Plants whose loop routes share a two-way single-lane aisle "
         "(`config/plants/two_way_aisle.yaml`: two loops drive a 10 m aisle in opposite "
         "directions) or visit stations at the end of dead-end spurs "
         "(`config/plants/station_spur.yaml`). Without the block rule every controller ended "
         "with every AGV deadlocked (working rate 4-16 %). 'loops': the plant's fleet on its "
         "loop routes; 'tasks': the same AGVs on random station-to-station tasks (coordination "
         "rules on); 'ROS nodes': the loop fleet through the planner node, mock AGVs in "
         "separate processes, the lockstep clock and the monitor's own safety check "
         "(`agv-fleet demo`). 'stops' counts episodes of an AGV with a task not moving for "
         "60 s (waiting its turn at a block counts); 'stuck' those still standing at the "
         "end.", "",
         "| plant | fleet | controller | working % | laps/h | tasks | collisions | stops | "
         "stuck | p99 ms | wall s |",
         "|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|"]
    for r in d["runs"]:
        ros = "ROS" in r["mode"]
        p99 = (r["solve_latency_ms"] if ros else r["latency_ms"])["p99"]
        L.append(f"| `{r['plant']}` | {r['mode']} | `{r['controller']}` | "
                 f"{100 * r['working_rate']:.1f} | {r.get('laps_per_h', '-')} | "
                 f"{r.get('tasks_done', '-')} | {r['collisions']} | {r.get('deadlocks', '-')} | "
                 f"{r.get('stuck_at_end', '-')} | {p99} | {r['wall_s']} |")
    L += ["", f"Plant time {d['duration_s']:.0f} s per run.", "", *_machine(d["machine"]),
          f"- command: `.venv/bin/python {d['command']}`", ""]
    return L


def _transport_orders(results: Path) -> list[str]:
    """Section "Transport orders" from transport_orders.json
    (benchmarks/transport_orders.py)."""
    f = results / "transport_orders.json"
    if not f.exists():
        return []
    d = json.loads(f.read_text())
    reasons = ", ".join(f"{k} {v}" for k, v in sorted(d["failed_by_reason"].items())) or "-"
    L = ["## Transport orders (issue 16)", "",
         f"{d['orders']} random station-to-station orders submitted at once to the planner's "
         f"task desk (`control/task_desk.py`) on a generated warehouse with {d['agvs']} AGVs, "
         "in the simulator (the desk is stepped every cycle as the planner node steps it; "
         "assignment by least travel time, legs one station at a time, detours and the "
         "coordination rules on). Some orders are made to fail (a station on a node no lane "
         "reaches: as the pickup they fail after the unreachable timeout, as the drop at "
         "once) and some are cancelled at random times. 'wrong' counts done orders whose AGV "
         "an independent trace of its cells does not show at the pickup and then at the "
         "drop while it held the order.", "",
         "| orders | answered | accepted | done | failed | cancelled | lost | open at end | "
         "wrong | orders/h | 50 % / 90 % / 100 % done by (s) | collisions | assignment "
         "round ms p50 / max |",
         "|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|---|--:|---|"]
    by = d["done_by_s"]
    L.append(f"| {d['orders']} | {d['answered']} | {d['accepted']} | {d['done']} | "
             f"{d['failed']} | {d['cancelled']} | {d['lost']} | {d['open_at_end']} | "
             f"{d.get('done_without_visiting_its_stations_in_order', '-')} | "
             f"{d['orders_per_h']:.0f} | {by['50%']:.0f} / {by['90%']:.0f} / "
             f"{by['100%']:.0f} | {d['collisions']} | {d['round_ms_p50']:.1f} / "
             f"{d['round_ms_max']:.1f} |")
    L += ["", f"Failed by reason: {reasons}. Simulated {d['simulated_s']:.0f} s, "
          f"{d['wall_s']:.0f} s wall.", "",
          f"- command: `.venv/bin/python {d.get('command', 'benchmarks/transport_orders.py')}`",
          ""]
    return L


def _plane_rule_cost(wr: dict, before_json: Path) -> list[str]:
    """The working rates before / after the plane rule of issue 14 (same commands)."""
    if not before_json.exists():
        return []
    before = json.loads(before_json.read_text())["summary"]
    rows = [f"| {c} | {before[c]['mean']:.1f} | {s['mean']:.1f} | "
            f"{s['mean'] - before[c]['mean']:+.1f} |"
            for c, s in wr["summary"].items() if c in before]
    return ["### Cost of the plane rule (issue 14)", "",
            "Mean working rate with separation along lanes only (before issue 14, "
            f"`{before_json.name}`) and with the safety distance in the plane (now), the same "
            "commands. Before, the optimising controllers let AGVs come 1.06 m close at 90° "
            "corners (bodies touched); now every controller keeps 1.5 m between centres in "
            "the plane.", "", "| controller | along lanes % | in the plane % | change |",
            "|---|--:|--:|--:|", *rows, ""]


def build(results: Path, figures: Path, md: Path) -> str:
    L = ["# Reproducing the paper's results",
         "",
         "Generated by `benchmarks/report.py` from the JSON in "
         f"`{_rel(results, md)}/`; do not edit by hand. Paper: Ohzeki, Miki, Miyama, Terabe, "
         "*Control of automated guided vehicles without collision by quantum annealer and "
         "digital devices*, Frontiers in Computer Science 2019 (arXiv 1812.01532).", ""]
    wr_json = results / "working_rates.json"
    t = load_tts(results)
    if wr_json.exists():
        wr = json.loads(wr_json.read_text())
        L += ["## Working rates (the paper's Table 1)", "",
              f"Plant `{Path(wr['plant']).name}` (a reconstruction: the paper does not publish "
              f"its layout), {wr['duration_s']:.0f} s of plant time per run, every run from "
              "the same start; runs differ only by the solver seed (1..N). Runs per "
              f"controller: {wr['runs']}. Wall time {wr['wall_s']:.0f} s"
              f"{' (quick mode)' if wr['quick'] else ''}.", "",
              wr_mod.table(wr), "",
              "`qpu` is dwave-system's MockDWaveSampler (simulated annealing on the embedded "
              "problem), not QPU physics. `gurobi+` uses the paper's priority rule "
              "(`PlanningConfig(priority_rule=True)`). 'deterministic' means every seed gave "
              "the identical run (same waiting time in every cell), so the zero spread is by "
              "construction, not a measured spread.", "",
              *_machine(wr["machine"]),
              *(f"- command: `.venv/bin/python {c}`"
                for c in wr.get("commands", [wr.get("command")])), ""]
        L += _plane_rule_cost(wr, results / "working_rates_lane_rule.json")
        maps = sorted(figures.glob("waiting_*.png"))
        if maps:
            L += ["### Waiting-time maps (the paper's Figs. 3-4)", "",
                  "Circle area ∝ the time AGVs stood waiting there (first run of each "
                  "controller).", ""]
            L += [f"![{p.stem}]({_rel(p, md)})" for p in maps] + [""]
    if t is not None:
        per_size = ", ".join(f"{s}: {'/'.join(map(str, n))}"
                             for s, n in t["instances_by_size"].items())
        L += ["## Solver study: P0, time per sample, TTS(0.99) (the paper's Fig. 5)", "",
              "Instances: pairs of AGVs approaching a shared intersection of a ring-grid plant "
              "from two lanes, 0.5-2 m short of it (`benchmarks/common.crossing_instance`); "
              "binaries = 6 per active AGV plus 1 per inactive AGV (so 9 = 1 active + 3 "
              f"inactive). Instances per size (binaries: instances): {per_size}. OPT is proven "
              "by HiGHS on each instance. "
              "Exact solvers: time of the solver's run on a prebuilt model, single thread; "
              "'decoded opt' is the share of solves whose decoded plan reached OPT "
              "(exact solvers: share proven optimal; samplers "
              "decode per conflict component, so it can be 1 while P0 is small). A backend "
              "is not run beyond the size where P0 = 0 or a solve took longer than the limit. "
              "Both `da` rows return, per conflict component, the best state any replica "
              "visited (the hardware returns the best state of the whole run), so a DA "
              "'sample' is assembled per component and its P0 is well above a hardware DA's; "
              "`da` also accepts one flip per component per step, `da(moves=one)` one flip "
              "per step for the whole QUBO, as the hardware does. "
              f"Wall time {t['wall_s']:.0f} s{' (quick mode)' if t['quick'] else ''}.", "",
              tts_mod.table(_records_for_print(
                  [r for r in t["records"] if not r.get("note", "").startswith("not run")])),
              "", "Where each backend gave out (not run at larger sizes): " + "; ".join(
                  f"{b}: {n}" for b, n in _gave_out(t["records"]).items()) + ".", "",
              "Paper: D-Wave P0 0.74 @ 60, 0.27 @ 90, 0.03 @ 399, 0.001 @ 900 (qbsolv); "
              "Digital Annealer P0 1.0 up to 60, 0.97 @ 90, 0.71 @ 399, 0.37 @ 900 at "
              "0.22-0.52 s per sample; Gurobi optimal in 2.8 ms @ 30, 3.5 @ 60, 4.3 @ 90, "
              "8.7 @ 400 binaries, 'over 10000' within T = 3 s.", "",
              *_machine(t["machine"]), f"- command: `.venv/bin/python {t['command']}`", ""]
        f = figures / "tts.png"
        if f.exists():
            L += [f"![TTS and P0 against binaries]({_rel(f, md)})", ""]
    L += _scale(results)
    L += _movingai(results)
    L += _movingai_ros(results)
    L += _block_plants(results)
    L += _transport_orders(results)
    L += report_sections.node_load(results)
    L += report_sections.soak(results)
    L += report_sections.breakdowns(results)
    gifs = sorted(figures.glob("anim_*.gif"))
    if gifs:
        L += ["## Animations (the paper's supplementary movies)", "",
              "Blue: moving; red: standing while it has a task. One frame per plant second.",
              ""]
        L += [f"![{p.stem}]({_rel(p, md)})" for p in gifs] + [""]
    L += ["## Reproduce", "", "```",
          ".venv/bin/python benchmarks/working_rates.py --out docs/results [--quick]",
          ".venv/bin/python benchmarks/tts.py --out docs/results [--quick]",
          ".venv/bin/python benchmarks/figures.py --results docs/results --out docs/figures",
          ".venv/bin/python benchmarks/report.py --results docs/results "
          "--figures docs/figures --out docs/results.md", "```", ""]
    return "\n".join(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=Path("docs/results"))
    ap.add_argument("--figures", type=Path, default=Path("docs/figures"))
    ap.add_argument("--out", type=Path, default=Path("docs/results.md"))
    a = ap.parse_args(argv)
    text = build(a.results, a.figures, a.out)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(f"written {a.out} ({len(text)} characters)")
    return a.out


if __name__ == "__main__":
    main()
