"""Sections of ``docs/results.md`` that ``benchmarks/report.py`` renders from JSON in
``docs/results/`` (kept apart from it, which is long enough)."""

from __future__ import annotations

import json
from pathlib import Path


def with_meta(results: Path, name: str) -> tuple[dict | None, dict]:
    """(``NAME.json`` of ``results`` or None if there is none, ``NAME_meta.json`` or {}:
    the commit a result was measured on and notes on it)."""
    f, meta_f = results / f"{name}.json", results / f"{name}_meta.json"
    return (json.loads(f.read_text()) if f.exists() else None,
            json.loads(meta_f.read_text()) if meta_f.exists() else {})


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
