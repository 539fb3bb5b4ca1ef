"""Fleet scenarios for large runs: separated start positions, MovingAI ``.scen`` files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.plant import Plant, PlantFileError, movingai_node


def separated_starts(plant: Plant, n: int, min_separation_m: float, seed: int = 0,
                     candidates: list[str] | None = None) -> dict[str, str]:
    """``n`` start nodes (AGV id → node) at least ``min_separation_m`` apart (Euclidean,
    which is never more than the distance along lanes).

    Raises:
        ValueError: the plant cannot hold that many AGVs this far apart.
    """
    from scipy.spatial import cKDTree

    nodes = list(candidates if candidates is not None else plant.graph.nodes)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(nodes))
    xy = np.array([plant.xy(nodes[k]) for k in order])
    tree = cKDTree(xy)
    blocked = np.zeros(len(nodes), dtype=bool)
    chosen = []
    for k in range(len(nodes)):
        if blocked[k]:
            continue
        chosen.append(nodes[order[k]])
        blocked[tree.query_ball_point(xy[k], min_separation_m - 1e-9)] = True
        if len(chosen) == n:
            break
    if len(chosen) < n:
        raise ValueError(
            f"plant {plant.name!r} holds only {len(chosen)} AGVs {min_separation_m} m apart "
            f"(asked for {n}); use a larger plant"
        )
    return {f"agv{i:05d}": node for i, node in enumerate(chosen)}


def load_scen(path: str | Path, n_agents: int) -> list[tuple[str, str]]:
    """The first ``n_agents`` (start, goal) node pairs of a MovingAI ``.scen`` file."""
    path = Path(path)
    lines = path.read_text().splitlines()
    if not lines or not lines[0].startswith("version"):
        raise PlantFileError(str(path), "line 1", "expected 'version 1' (a MovingAI .scen)")
    out = []
    for k, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split("\t")
        if len(parts) < 9:
            raise PlantFileError(str(path), f"line {k}", f"expected 9 tab-separated fields: "
                                 f"{line!r}")
        sx, sy, gx, gy = (int(parts[i]) for i in (4, 5, 6, 7))
        out.append((movingai_node(sx, sy), movingai_node(gx, gy)))
        if len(out) == n_agents:
            break
    if len(out) < n_agents:
        raise PlantFileError(str(path), "agents", f"has {len(out)} agents, asked for {n_agents}")
    return out
