"""Generated planning instances shared by benchmarks and tests: ring-grid plants and loop
fleets where queues and merges conflict."""

from __future__ import annotations

import numpy as np

from ..core import AgvSnapshot, FleetSnapshot, RouteDatabase, plant_from_dict
from ..core.clearance import plane_conflicts


def ring_grid_plant(cols: int, rows: int, spacing_m: float = 10.0):
    """Circumference plus one ring per inner column and row, alternating directions."""

    def ring(x0, y0, x1, y1):
        pts = [(x, y0) for x in range(x0, x1)] + [(x1, y) for y in range(y0, y1)]
        pts += [(x, y1) for x in range(x1, x0, -1)] + [(x0, y) for y in range(y1, y0, -1)]
        return pts

    X, Y = cols - 1, rows - 1
    rings = {"circumference": ring(0, 0, X, Y)}
    for c in range(1, X):
        rings[f"col{c}"] = ring(0, 0, c, Y) if c % 2 else ring(c, 0, X, Y)
    for r in range(1, Y):
        rings[f"row{r}"] = ring(0, r, X, Y) if r % 2 else ring(0, 0, X, r)

    def nid(p):
        return f"n{p[0]}_{p[1]}"

    lanes: list = []
    for pts in rings.values():
        for p, q in zip(pts, pts[1:] + pts[:1]):
            if (p, q) not in lanes:
                lanes.append((p, q))
    nodes = sorted({p for pts in rings.values() for p in pts})
    return plant_from_dict({
        "name": f"rings{cols}x{rows}",
        "nodes": [{"id": nid(p), "x": spacing_m * p[0], "y": spacing_m * p[1]} for p in nodes],
        "lanes": [{"from": nid(p), "to": nid(q)} for p, q in lanes],
        "routes": [{"id": k, "nodes": [nid(p) for p in pts]} for k, pts in rings.items()],
    })


def loop_snapshot(cells, config, n_agvs: int, seed: int, follow: float = 0.5,
                  n_inactive: int = 0) -> FleetSnapshot:
    """AGVs on the plant's loop routes, separated at t = 0; with probability ``follow`` an AGV
    queues 3-6 cells behind the previous one (so queues and merges conflict)."""
    rng = np.random.default_rng(seed)
    db = RouteDatabase(cells)
    loops = [db.loop(r) for r in sorted(cells.plant.routes)]
    lens = np.array([len(lp) for lp in loops], dtype=float)
    rule = plane_conflicts(cells, config.safety_distance_m)
    ptr, idx = rule.near_ptr, rule.near_idx  # cells too near in the plane: one AGV each
    look = config.horizon_steps + int(round(config.follower_lookahead_m
                                            / config.cell_length_m)) + 1
    taken: set[int] = set()
    agvs: list[AgvSnapshot] = []
    prev = None
    for _ in range(200 * n_agvs):
        if len(agvs) == n_agvs:
            break
        if prev is not None and rng.random() < follow:
            r, k = prev[0], (prev[1] - int(rng.integers(3, 7))) % len(loops[prev[0]])
        else:
            r = int(rng.choice(len(loops), p=lens / lens.sum()))
            k = int(rng.integers(len(loops[r])))
        c = loops[r][k]
        if taken.intersection(idx[ptr[c]:ptr[c + 1]].tolist()):
            prev = None
            continue
        taken.add(c)
        loop = loops[r]
        agvs.append(AgvSnapshot(f"agv{len(agvs):03d}",
                                tuple(loop[(k + j) % len(loop)] for j in range(look)),
                                active=len(agvs) >= n_inactive))
        prev = (r, k)
    if len(agvs) != n_agvs:
        raise RuntimeError(f"could not place {n_agvs} separated AGVs")
    return FleetSnapshot(tuple(agvs))


def grid_plant_dict(cols: int, rows: int, spacing: float, rng, two_way_p: float = 0.3,
                    prefix: str = "", name: str = "random_grid") -> dict:
    """A grid plant (as a plant-file dict) with random lane directions and some two-way
    aisles (probability ``two_way_p``); node ids ``{prefix}{x}_{y}``. Strongly connected is
    not guaranteed. ``rng``: a :class:`random.Random`."""
    nodes = [{"id": f"{prefix}{x}_{y}", "x": x * spacing, "y": y * spacing}
             for x in range(cols) for y in range(rows)]
    lanes = []
    for x in range(cols):
        for y in range(rows):
            for dx, dy in ((1, 0), (0, 1)):
                if x + dx < cols and y + dy < rows:
                    a, b = f"{prefix}{x}_{y}", f"{prefix}{x + dx}_{y + dy}"
                    if rng.random() < 0.5:
                        a, b = b, a
                    lanes.append({"from": a, "to": b, "two_way": rng.random() < two_way_p})
    return {"name": name, "nodes": nodes, "lanes": lanes}
