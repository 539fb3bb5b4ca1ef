"""The planner node's sections of ``docs/results.md`` (issue 15: the node under load, the
soak, breakdowns between cycles), rendered by ``benchmarks/report.py`` from JSON in
``docs/results/``."""

from __future__ import annotations

import json
from pathlib import Path


def with_meta(results: Path, name: str) -> tuple[dict | None, dict]:
    """(``NAME.json`` of ``results`` or None if there is none, ``NAME_meta.json`` or {}:
    the commit a result was measured on and notes on it)."""
    f, meta_f = results / f"{name}.json", results / f"{name}_meta.json"
    return (json.loads(f.read_text()) if f.exists() else None,
            json.loads(meta_f.read_text()) if meta_f.exists() else {})


def node_load(results: Path) -> list[str]:
    """Section "The planner node under load" from node_load.json (benchmarks/node_load.py)."""
    data, meta = with_meta(results, "node_load")
    if data is None:
        return []
    L = ["## The planner node under load (issue 15)", "",
         "N emulated AGVs (`agv_emulator` processes, random phases, 10 % jitter) reporting at "
         "R Hz each, not in step with the planner, over loopback DDS to one real `planner` "
         "node on wall time; a generated warehouse, one far goal per AGV. *due*: from the "
         "instant the cycle was due, when its states were taken (`cycle_due_s` in the "
         "planner's `/diagnostics`; results before 2026-12-17: when its timer's callback "
         "ran), to the command's DDS receipt at the AGV: the planner's "
         "reaction (the issue's state-to-command latency). *planner's share*: from that "
         "instant to the cycle's last command handed to the middleware, on the planner's "
         "clock (`commands_out_s`); the rest of *due* is delivery. *used state*: from the "
         "stamp of "
         "the newest state of that AGV the plan was built from to the command's arrival (it "
         "adds the state's age when the cycle took it: up to a report interval). *instant*: "
         "from the command's stamp (its first waypoint: the last time step before it was "
         "sent) to its arrival. The plan itself is for `plan_ahead_s` or more after the "
         "cycle's instant. CPU: the planner's process tree during the window. Near misses "
         "and closest bodies: the whole fleet's true bodies (every emulator's exact poses "
         "at the same instants, every 0.1 s; results before 2026-12-17: each emulator's "
         "own AGVs, and the whole fleet every 10 s).",
         "",
         "| AGVs x Hz | solver | cycles (published / late / held) | AGVs commanded per "
         "published cycle | due p50 / p99 ms | planner's share p50 / p99 ms | used state "
         "p50 / p99 ms | instant p50 / p99 "
         "ms | DDS delivery p50 / p99 ms | planner CPU | RSS MB (peak) | commands refused | "
         "near misses | closest bodies m | driven m (m/s per AGV) |",
         "|---|---|---|---|--:|--:|--:|--:|--:|--:|---|--:|--:|--:|--:|"]
    for r in data:
        c, lat = r.get("cycles", {}), r.get("latency_ms", {})
        ins, used = lat.get("instant", {}), lat.get("used_state", {})
        dds, due = lat.get("dds_cb", {}), lat.get("due", {})
        share = r.get("due_to_published_ms") or {}  # from 2026-12-17
        whole = r.get("whole_fleet") or {}
        closest, near = whole.get("min_centre_m"), whole.get("near", r.get("near_misses"))
        if closest is None:  # results from before the whole-fleet truth grid
            closest = min((v["centre_m"] for v in r.get("violations", [])),
                          default=min(r.get("closest_true_pairs_m") or [float("nan")]))
        solver = r.get("solver", meta.get("solver"))
        params = r.get("planner_params") or {}
        if params:
            solver += " (" + ", ".join(f"{k} {v}" for k, v in params.items()) + ")"
        dist = r.get("distance_m")
        per = (f"{dist} ({dist / max(1e-9, r['window_s'] * r['agvs']):.3f})"
               if dist is not None and r.get("window_s") else "-")
        L.append(f"| {r['agvs']} x {r.get('rate_hz')} | {solver} "
                 f"| {c.get('seen')} ({c.get('published')} / {c.get('late')} / "
                 f"{c.get('hold')}) | {c.get('commanded_min')}..{c.get('commanded_max')} of "
                 f"{r['agvs']} | {due.get('p50', '-')} / {due.get('p99', '-')} | "
                 f"{share.get('p50', '-')} / {share.get('p99', '-')} | "
                 f"{used.get('p50')} / {used.get('p99')} | {ins.get('p50')} / "
                 f"{ins.get('p99')} | {dds.get('p50')} / {dds.get('p99')} | "
                 f"{r.get('planner_cpu_pct')} % of a core | "
                 f"{r.get('planner_rss_mb')} ({r.get('planner_hwm_mb')}) | "
                 f"{r.get('refused')} | {near} | {closest} | {per} |")
    L += _node_load_phases(data)
    if meta:
        L += ["", f"Code {meta.get('commit', '?')}, {meta.get('machine', '')}.", ""]
        L += [f"- {n}" for n in meta.get("notes", [])]
        L += [f"- command: `{meta.get('command', '.venv/bin/python benchmarks/node_load.py')}`"]
    return L + [""]


def _node_load_phases(data: list) -> list[str]:
    """Where the planner's share goes (results from 2026-12-17 on: ``planner_phases_ms``),
    and when the AGVs took their commands against the plan's instant."""
    rows = [r for r in data if r.get("planner_phases_ms")]
    if not rows:
        return []
    L = ["", "The planner's share by phase (node clock, per published cycle: due to plan "
         "ready, ready to commands built, built to the last one handed to the middleware), "
         "and the commands the AGVs took after their plan's instant (while their neighbours "
         "already drove it):", "",
         "| AGVs x Hz | solver | due -> ready p50 / p99 ms | ready -> built p50 / p99 ms | "
         "built -> out p50 / p99 ms | taken after the instant | latest take, ms from the "
         "instant |", "|---|---|--:|--:|--:|--:|--:|"]
    for r in rows:
        ph = r["planner_phases_ms"]
        cell = [f"{ph.get(k, {}).get('p50', '-')} / {ph.get(k, {}).get('p99', '-')}"
                for k in ("due_to_ready", "ready_to_built", "built_to_out")]
        took = r.get("taken_after_instant") or {}
        late = (r.get("latency_ms") or {}).get("after_instant") or {}
        L.append(f"| {r['agvs']} x {r.get('rate_hz')} | {r.get('solver')} | "
                 + " | ".join(cell)
                 + f" | {took.get('commands', '-')} of {took.get('of', '-')} | "
                 f"{late.get('max', '-')} |")
    return L


def soak(results: Path) -> list[str]:
    """Section "Soak" from soak.json (``benchmarks/soak.py --out``: ``totals`` over its runs)
    and soak_meta.json (the commit it ran on and notes)."""
    d, meta = with_meta(results, "soak")
    if d is None:
        return []
    t = d.get("totals", {})
    L = ["## Soak: randomised plants, fleets and faults (issue 15)", "",
         "In-process, on a simulated clock: the planner node's cycle "
         "(`control/report_cycle.py`) against the AGV emulator (MockAgv motion, each AGV "
         "reporting at its own rate, 0.2-50 Hz) with faults, on randomised plants, fleets and "
         "solvers; safety from the emulator's independent check of the true bodies at 10 Hz. "
         "*Under command*: neither AGV under a motion or identity fault (nor within 10 s "
         "after one), the planner's responsibility; *fault-driven*: the others. *Stalled "
         "at the end*: an AGV with a task that has not moved for the last stall window (60 "
         "s) of a run, with no fault of its own; *flagged*: the planner reports it (stale, "
         "bad input, non-compliant). The run then goes on, fault-free, up to 900 s until "
         "every unflagged one has moved: one that has not is an *unresolved deadlock*, one "
         "that has was in a long queue (*resolved after the end*).", "",
         "| runs | AGV-steps | simulated s | cycles | faults | collisions under command "
         "(fault-driven) | separation breaches under command | unresolved deadlocks "
         "(+flagged) | stalled at the end, resolved after | stalls resolved | plans not "
         "published | crashes | wall s |",
         "|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
    driven = t.get("collisions", 0) - t.get("collisions_under_command", 0)
    L.append(f"| {t.get('runs')} | {t.get('agv_steps')} | {t.get('simulated_s')} | "
             f"{t.get('cycles')} | {t.get('faults_injected')} | "
             f"{t.get('collisions_under_command')} ({driven}) | "
             f"{t.get('separation_breaches_under_command')} | "
             f"{t.get('unresolved_deadlocks')} (+{t.get('stuck_flagged_at_end')}) | "
             f"{t.get('stalled_at_end_resolved_after', '-')} | {t.get('stalls_resolved')} | "
             f"{t.get('not_published')} | {t.get('crashes')} | "
             f"{round(d.get('wall_s', 0))} |")
    for key, what in (("seeds_with_collisions_under_command", "collisions under command"),
                      ("seeds_with_unresolved_deadlocks", "unresolved deadlocks")):
        if t.get(key):
            L.append(f"\n- runs with {what} (`--replay` them): "
                     + ", ".join(str(x) for x in t[key]))
    cb = t.get("commands_behind")
    if cb:
        def part(k, cls):
            v = cb[k][cls]
            return (f"{v['count']} commands ({v['holds']} of them holds), the farthest "
                    f"{v['max_m']} m behind")
        L.append("\n- commands behind the AGV (issue 15 item 2; of "
                 f"{t.get('commands')} commands): behind its last report under command "
                 f"{part('behind_reported', 'under_command')}; fault-driven "
                 f"{part('behind_reported', 'fault_driven')}. Behind its true pose: under "
                 f"command {part('backward', 'under_command')}; fault-driven "
                 f"{part('backward', 'fault_driven')}")
        if t.get("seeds_with_holds_behind_reported_under_command"):
            L.append("- runs with holds behind the last report under command: " + ", ".join(
                str(x) for x in t["seeds_with_holds_behind_reported_under_command"]))
    if meta.get("notes"):
        L += [""] + [f"- {n}" for n in meta["notes"]]
    L += ["", f"- command: `{d.get('command', '.venv/bin/python benchmarks/soak.py')}`"
          + (f" at {meta['commit']}" if meta.get("commit") else "")
          + (f"; {d['machine'].get('cpu_count')} CPUs, Python {d['machine'].get('python')}"
             if isinstance(d.get("machine"), dict) else "")]
    return L + [""]


def breakdowns(results: Path) -> list[str]:
    """Section "Breakdowns between cycles" from breakdowns.json (``cases``: each a
    ``benchmarks/breakdowns.py --json`` result) and breakdowns_meta.json (commit, notes)."""
    d, meta = with_meta(results, "breakdowns")
    if d is None:
        return []
    L = ["## Breakdowns between cycles (issue 15)", "",
         "An AGV breaks down (stops where it is, reports STATUS_ERROR) between two cycles, "
         "while another AGV's command is about to take it within the safety distance of it. "
         "The planner either holds the AGVs coming near it at once, on the error report "
         "(`control/hazard.py`, as shipped), or (the same code with that switched off) waits "
         "for its next cycle to plan round it. In-process on a simulated clock "
         "(`benchmarks/breakdowns.py`: the node's cycle, the AGV emulator with mock AGV "
         "motion, every state to the planner as it is sent, a cycle every 3 s with its "
         "commands delivered 0.3 s after the instant, greedy solver) on the node_load "
         "warehouse: from 12 s on, the first AGV driving between two cells with another "
         "coming (its command takes it within the safety distance in the next 3 s) breaks "
         "down and stays broken; the other arm replays the trial. Safety from the "
         "emulator's check of the true bodies every 0.1 s.", "",
         "| AGVs | reports | trials with a breakdown | holds on: trials with a breach / a "
         "contact, least centre distance (AGVs held) | holds off: trials with a breach / a "
         "contact, least centre distance |", "|--:|--:|--:|---|---|"]
    for c in d.get("cases", []):
        a, on, off = c["args"], c["totals"]["holds_on"], c["totals"]["holds_off"]
        L.append(f"| {a['agvs']} | {a['rate_hz']:g} Hz | {on['trials_with_a_breakdown']} | "
                 f"{on['with_a_breach']} / {on['with_a_contact']}, "
                 f"{on['least_centre_m']:.2f} m ({on['holds_sent']}) | "
                 f"{off['with_a_breach']} / {off['with_a_contact']}, "
                 f"{off['least_centre_m']:.2f} m |")
    if meta.get("notes"):
        L += [""] + [f"- {n}" for n in meta["notes"]]
    L += ["", f"- command: `{meta.get('command', d.get('command', ''))}`"
          + (f" at {meta['commit']}" if meta.get("commit") else "")
          + "; deterministic (a simulated clock); `docs/results/breakdowns.json`"]
    return L + [""]
