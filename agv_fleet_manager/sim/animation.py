"""Animation of the fleet moving (the paper's supplementary movies): record the cells of every
AGV at every time step of a :class:`~.simulator.Simulator` run, then render a GIF.

Recording wraps the controller (the simulator is not touched): each cycle the plan's
trajectory steps 0..E−1 are the positions the simulator executes (step E is the next cycle's
step 0). AGVs that stand still while having a task are drawn red, moving ones blue.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.cells import CellGraph


class TrajectoryRecorder:
    """Wraps a controller (``plan(FleetSnapshot) -> Plan`` and ``name``) and keeps, per time
    step, each AGV's cell: ``cells_per_step()`` is an ``(n_steps, n_agvs)`` int array."""

    def __init__(self, inner, execute_steps: int):
        self.inner, self.name, self.execute_steps = inner, inner.name, int(execute_steps)
        self._chunks: list[np.ndarray] = []
        self._last: np.ndarray | None = None

    def plan(self, snap):
        plan = self.inner.plan(snap)
        traj = np.asarray(plan.trajectories)
        self._chunks.append(traj[:, : self.execute_steps].T.copy())
        self._last = traj[:, self.execute_steps].copy()
        return plan

    def cells_per_step(self, n_steps: int | None = None) -> np.ndarray:
        if not self._chunks:
            return np.zeros((0, 0), dtype=np.int64)
        out = np.vstack([*self._chunks, self._last[None, :]])
        return out if n_steps is None else out[: n_steps + 1]


def record_run(plant, cells: CellGraph, config, controller, duration_s: float):
    """Run the simulator with a recording wrapper; returns (SimResult, cells per step)."""
    from .simulator import Simulator

    rec = TrajectoryRecorder(controller, config.execute_steps)
    res = Simulator(plant, cells, config, rec).run(duration_s)
    return res, rec.cells_per_step(int(round(duration_s / config.dt_s)))


def render_gif(cells: CellGraph, positions: np.ndarray, path: str | Path, *, dt_s: float = 1.0,
               title: str = "", fps: int = 8, figsize=(5.0, 3.8), dpi: int = 72) -> Path:
    """Write a GIF, one frame per time step: lanes in grey, AGVs as dots.

    Args:
        positions: ``(n_steps, n_agvs)`` cells (from :func:`record_run`).
        dt_s: plant seconds per step (for the clock in the title).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    positions = np.asarray(positions, dtype=np.int64)
    if positions.ndim != 2 or len(positions) == 0:
        raise ValueError(f"positions must be a non-empty (steps, agvs) array, got "
                         f"shape {positions.shape}")
    plant = cells.plant
    fig, ax = plt.subplots(figsize=figsize, dpi=dpi)
    for u, v in plant.physical_lanes():
        (x1, y1), (x2, y2) = plant.xy(u), plant.xy(v)
        ax.plot([x1, x2], [y1, y2], color="0.8", lw=1.2, zorder=1)
    xy = cells.xy
    dots = ax.scatter(xy[positions[0], 0], xy[positions[0], 1], s=30, c="tab:blue",
                      edgecolor="k", linewidths=0.4, zorder=3)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    label = ax.set_title("", fontsize=9)
    fig.tight_layout()
    colours = np.array(["tab:blue", "tab:red"])

    def frame(k):
        dots.set_offsets(xy[positions[k]])
        still = positions[k] == positions[k - 1] if k else np.zeros(positions.shape[1], bool)
        dots.set_color(colours[still.astype(int)])
        label.set_text(f"{title}  t = {k * dt_s:.0f} s  waiting: {int(still.sum())}")
        return dots, label

    anim = FuncAnimation(fig, frame, frames=len(positions), blit=False)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path
