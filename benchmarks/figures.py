#!/usr/bin/env python3
"""Figures from the saved benchmark results (plotting only; the measuring is in
working_rates.py and tts.py), plus the fleet animations (a short recorded run each).

    .venv/bin/python benchmarks/figures.py --results docs/results --out docs/figures
    .venv/bin/python benchmarks/figures.py --quick --results DIR --out DIR   # 20 s GIFs

Writes: tts.png (the paper's Fig. 5: TTS(0.99) and P0 against binaries, log axes, the
paper's points beside ours), waiting_<controller>.png (Figs. 3-4, the waiting time per place
of each controller's first run), anim_<controller>.gif (supplementary movies; 1 frame per
plant second).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from benchmarks.common import PAPER_PLANT, load_tts  # noqa: E402


def tts_figure(result: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = [r for r in result["records"] if r.get("p0") is not None]
    names = list(dict.fromkeys(r["backend"] for r in recs))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.4), dpi=100)
    markers = "os^vD<>phX*P"
    for k, n in enumerate(names):
        rs = sorted((r for r in recs if r["backend"] == n), key=lambda r: r["size"])
        ls = "--" if rs[0]["kind"] == "exact" else "-"
        fin = [r for r in rs if r["tts_s"] is not None]
        if fin:
            a1.plot([r["size"] for r in fin], [r["tts_s"] for r in fin], ls,
                    marker=markers[k % len(markers)], ms=4, label=n)
        if rs[0]["kind"] != "exact":
            a2.plot([r["size"] for r in rs], [max(r["p0"], 1e-4) for r in rs], ls,
                    marker=markers[k % len(markers)], ms=4, label=n)
    paper = result.get("paper", {})
    g = paper.get("Gurobi", {}).get("t_solve_s", {})
    if g:
        a1.plot([int(s) for s in g], list(g.values()), "k*", ms=10, label="paper: Gurobi")
    for key, mk in (("D-Wave 2000Q (qbsolv)", "kx"), ("Digital Annealer", "k+")):
        p = paper.get(key, {}).get("p0", {})
        if p:
            a2.plot([int(s) for s in p], [max(v, 1e-4) for v in p.values()], mk, ms=10,
                    mew=2, label=f"paper: {key}")
    a1.set(xscale="log", yscale="log", xlabel="binaries", ylabel="TTS(0.99) (s)",
           title="Time to solution (∞ not drawn)")
    a2.set(xscale="log", yscale="log", xlabel="binaries", ylabel="P0 (floor 1e-4)",
           title="Ground-state probability per sample")
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
    a1.legend(fontsize=6, ncol=2)
    a2.legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _plant_cells(plant_path, priority_rule=False):
    from agv_fleet_manager.core import CellGraph, PlanningConfig, load_plant

    plant = load_plant(plant_path)
    cfg = PlanningConfig(speed_mps=plant.params.speed_mps,
                         safety_distance_m=plant.params.safety_distance_m,
                         priority_rule=priority_rule)
    return plant, cfg, CellGraph(plant, cfg.cell_length_m)


def waiting_figures(result: dict, out: Path) -> list[Path]:
    from agv_fleet_manager.sim.figures import waiting_map

    plant, _, cells = _plant_cells(result["plant"])
    paths = []
    for name in result["summary"]:
        run = next(r for r in result["runs_detail"] if r["name"] == name)
        safe = name.replace("+", "_plus")
        paths.append(waiting_map(
            cells, np.asarray(run["waiting_s_per_cell"]), out / f"waiting_{safe}.png",
            title=f"Waiting time, {name}, seed {run['seed']}, {run['duration_s']:.0f} s "
                  f"(working {100 * run['working_rate']:.1f} %)"))
    return paths


def animations(out: Path, duration_s: float, controllers=("conventional", "sa"),
               plant_path=PAPER_PLANT) -> list[Path]:
    from agv_fleet_manager.control.factory import make_controller
    from agv_fleet_manager.sim.animation import record_run, render_gif

    paths = []
    for name in controllers:
        plant, cfg, cells = _plant_cells(plant_path)
        ctl = make_controller(name, plant, cells, cfg, seed=1)
        res, pos = record_run(plant, cells, cfg, ctl, duration_s)
        paths.append(render_gif(cells, pos, out / f"anim_{name}.gif", dt_s=cfg.dt_s,
                                title=f"{name} ({100 * res.working_rate:.0f} % working)"))
    return paths


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=Path("out/results"))
    ap.add_argument("--out", type=Path, default=Path("out/figures"))
    ap.add_argument("--gif-duration", type=float, default=None,
                    help="plant seconds per GIF (200; 20 with --quick)")
    ap.add_argument("--no-gif", action="store_true")
    ap.add_argument("--quick", action="store_true", help="20 s GIFs")
    a = ap.parse_args(argv)
    if a.gif_duration is None:
        a.gif_duration = 20.0 if a.quick else 200.0
    written = []
    t = load_tts(a.results)
    if t is not None:
        written.append(tts_figure(t, a.out / "tts.png"))
    wr_json = a.results / "working_rates.json"
    if wr_json.exists():
        written += waiting_figures(json.loads(wr_json.read_text()), a.out)
    if not a.no_gif:
        written += animations(a.out, a.gif_duration)
    for p in written:
        print(f"{p}  {p.stat().st_size / 1024:.0f} KiB")
    if not written:
        print(f"nothing to plot in {a.results}", file=sys.stderr)
    return written


if __name__ == "__main__":
    main()
