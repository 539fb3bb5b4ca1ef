"""Shared helpers for the paper-reproduction benchmarks (issue 6): the machine and package
versions, JSON I/O, and the solver-study instances (pairs of AGVs meeting at intersections).

TTS and the ring-grid plant come from :mod:`benchmarks.annealers` (imported, not copied).
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
import platform
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from agv_fleet_manager.core import (  # noqa: E402
    AgvSnapshot,
    CellGraph,
    FleetSnapshot,
    PlanningConfig,
    RouteDatabase,
    build_problem,
)
from agv_fleet_manager.core.clearance import plane_conflicts  # noqa: E402
from benchmarks.annealers import ring_grid_plant, tts  # noqa: E402,F401

PAPER_PLANT = ROOT / "config/plants/paper_plant.yaml"
PACKAGES = ("numpy", "dimod", "dwave-samplers", "dwave-system", "highspy", "ortools",
            "gurobipy", "matplotlib", "pillow")


def machine() -> dict:
    """Where a result was measured: platform, CPU count, Python and package versions."""
    versions = {}
    for p in PACKAGES:
        try:
            versions[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            versions[p] = None
    return {"platform": platform.platform(), "processor": platform.processor()
            or platform.machine(), "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "packages": versions}


def write_json(path: Path, data) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, default=_jsonable))
    return path


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def finite(x):
    """JSON has no infinity: inf → None (read back as 'inf')."""
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


# -- solver-study instances -----------------------------------------------------------------


def _intersections(cells, loops):
    """Plant-node cells where two loops arrive from different cells: (cell, [(loop, idx)])."""
    arrivals: dict[int, dict[int, tuple[int, int]]] = {}
    node_cells = set(cells.node_cell.values())
    for r, lp in enumerate(loops):
        for k, c in enumerate(lp):
            if c in node_cells:
                arrivals.setdefault(c, {}).setdefault(lp[k - 1], (r, k))
    return [(c, list(v.values())) for c, v in sorted(arrivals.items()) if len(v) >= 2]


def crossing_instance(n_binaries: int, seed: int, config: PlanningConfig | None = None,
                      candidates_per_agv: int = 6):
    """A problem of exactly ``n_binaries`` binaries where pairs of AGVs approach a shared
    intersection from two different lanes, 1-4 cells (0.5-2 m) short of it, so that each
    pair's fast candidates conflict (the paper's solver-study setting).

    ``n_binaries = 6 a + b``: ``a`` active AGVs (6 candidates each: hold, 1..5 cells) in
    ``a // 2`` crossing pairs (plus one lone AGV if ``a`` is odd), and ``b`` (< 6) inactive
    AGVs with the single candidate "hold". The plant is a ring grid of 10 m cells sized to the
    fleet (:func:`benchmarks.annealers.ring_grid_plant`). Seeded.

    Returns:
        (RouteProblem, info dict with grid shape and counts)
    Raises:
        RuntimeError: the AGVs could not be placed separated, or the size came out wrong.
    """
    config = config or PlanningConfig()
    a, b = divmod(n_binaries, candidates_per_agv)
    pairs = a // 2
    side = max(3, math.ceil(math.sqrt(1.3 * pairs + b + 2)) + 2)
    cols, rows = side + 1, side
    plant = ring_grid_plant(cols, rows)
    cells = CellGraph(plant, config.cell_length_m)
    db = RouteDatabase(cells)
    loops = [db.loop(r) for r in sorted(cells.plant.routes)]
    rule = plane_conflicts(cells, config.safety_distance_m)
    ptr, idx = rule.near_ptr, rule.near_idx  # cells too near in the plane: one AGV each
    look = config.horizon_steps + int(round(config.follower_lookahead_m
                                            / config.cell_length_m)) + 1
    rng = np.random.default_rng(seed)
    taken: set[int] = set()
    agvs: list[AgvSnapshot] = []

    def place(r, k, active=True):
        lp = loops[r]
        c = lp[k % len(lp)]
        if taken.intersection(idx[ptr[c]:ptr[c + 1]].tolist()):
            return False
        taken.add(c)
        agvs.append(AgvSnapshot(f"agv{len(agvs):05d}",
                                tuple(lp[(k + j) % len(lp)] for j in range(look)),
                                active=active))
        return True

    inter = _intersections(cells, loops)
    order = rng.permutation(len(inter))
    made = 0
    for j in order:
        if made == pairs:
            break
        _, arr = inter[j]
        (r1, k1), (r2, k2) = (arr[i] for i in rng.choice(len(arr), 2, replace=False))
        d1, d2 = (int(x) for x in rng.integers(1, 5, size=2))
        snap_taken, snap_n = set(taken), len(agvs)
        if place(r1, k1 - d1) and place(r2, k2 - d2):
            made += 1
        else:  # undo a half-placed pair
            taken.clear()
            taken.update(snap_taken)
            del agvs[snap_n:]
    if made < pairs:
        raise RuntimeError(f"placed {made} of {pairs} crossing pairs on a {cols}x{rows} grid")
    extra = [(a - 2 * pairs, True), (b, False)]
    for count, active in extra:
        left = count
        for _ in range(1000 * max(count, 1)):
            if not left:
                break
            r = int(rng.integers(len(loops)))
            if place(r, int(rng.integers(len(loops[r]))), active):
                left -= 1
        if left:
            raise RuntimeError("could not place the lone/inactive AGVs")
    p = build_problem(cells, FleetSnapshot(tuple(agvs)), config)
    if p.num_variables != n_binaries:
        raise RuntimeError(f"instance has {p.num_variables} binaries, wanted {n_binaries}")
    return p, {"grid": [cols, rows], "pairs": pairs, "active": a, "inactive": b}


def load_tts(results: Path) -> dict | None:
    """``tts.json`` merged with every further ``tts?*.json`` run in ``results``.

    A further run may repeat a (size, backend) with more instances (e.g. 100 instances where
    the main run had 3): per (size, backend) the record from the run with the most instances
    is kept, so the table shows each measurement once. Commands and wall times add up.
    """
    results = Path(results)
    main = results / "tts.json"
    if not main.exists():
        return None
    t = json.loads(main.read_text())
    best: dict[tuple[int, str], dict] = {}
    order: list[tuple[int, str]] = []
    runs = [t] + [json.loads(f.read_text()) for f in sorted(results.glob("tts?*.json"))]
    for k, run in enumerate(runs):
        if k:
            t["command"] += f"`, `.venv/bin/python {run['command']}"
            t["wall_s"] += run["wall_s"]
        for r in run["records"]:
            key = (r["size"], r["backend"])
            if key not in best:
                order.append(key)
            old = best.get(key)
            measured, old_measured = "note" not in r or "p0" in r, old is not None and (
                "note" not in old or "p0" in old)
            if old is None or (measured and not old_measured) or (
                    measured == old_measured and r["instances"] > old["instances"]):
                best[key] = r
    t["records"] = [best[k] for k in sorted(order, key=lambda k: k[0])]  # stable: run order
    t["instances_by_size"] = {}
    for r in t["records"]:
        if "p0" in r:
            s = t["instances_by_size"].setdefault(r["size"], set())
            s.add(r["instances"])
    t["instances_by_size"] = {k: sorted(v) for k, v in t["instances_by_size"].items()}
    return t
