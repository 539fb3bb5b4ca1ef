"""Figures: the paper's Fig. 3, accumulated waiting time per place as circles on the map."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.cells import CellGraph


def waiting_map(cells: CellGraph, waiting_s_per_cell: np.ndarray, path: str | Path,
                title: str = "", bin_m: float = 1.0) -> Path:
    """Write a PNG: lanes as lines, a circle per place with area ∝ waiting time there.

    Waiting is summed over ``bin_m`` squares so that a queue reads as one circle.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 5), dpi=110)
    plant = cells.plant
    for u, v in plant.physical_lanes():
        (x1, y1), (x2, y2) = plant.xy(u), plant.xy(v)
        ax.plot([x1, x2], [y1, y2], color="0.75", lw=1.5, zorder=1)
    for u, v in plant.graph.edges:
        (x1, y1), (x2, y2) = plant.xy(u), plant.xy(v)
        ax.annotate("", xy=(x1 + 0.6 * (x2 - x1), y1 + 0.6 * (y2 - y1)),
                    xytext=(x1 + 0.4 * (x2 - x1), y1 + 0.4 * (y2 - y1)),
                    arrowprops={"arrowstyle": "->", "color": "0.6", "lw": 0.8}, zorder=1)
    w = np.asarray(waiting_s_per_cell, dtype=float)
    keys = np.floor(cells.xy / bin_m).astype(np.int64)
    agg: dict[tuple[int, int], list] = {}
    for k, (kx, ky) in enumerate(keys):
        if w[k] > 0:
            e = agg.setdefault((int(kx), int(ky)), [0.0, 0.0, 0.0])
            e[0] += w[k]
            e[1] += w[k] * cells.xy[k, 0]
            e[2] += w[k] * cells.xy[k, 1]
    if agg:
        vals = np.array([e[0] for e in agg.values()])
        xs = np.array([e[1] / e[0] for e in agg.values()])
        ys = np.array([e[2] / e[0] for e in agg.values()])
        sizes = 600.0 * vals / vals.max()
        ax.scatter(xs, ys, s=sizes, color="tab:red", alpha=0.5, edgecolor="darkred", zorder=2)
        ax.scatter([], [], s=600.0, color="tab:red", alpha=0.5,
                   label=f"{vals.max():.0f} s waiting (largest)")
        ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"Accumulated waiting time, {plant.name}")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
