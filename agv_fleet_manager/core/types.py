"""Named domain types shared by the core, the solvers, the control loop and the nodes."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .cells import CellId

AgvId = str


@dataclass(frozen=True)
class PlanningConfig:
    """Discretisation and model parameters (DESIGN.md §2).

    With the paper's numbers (0.5 m/s, dt 1 s, horizon 5 s, period 3 s) each AGV gets
    exactly 6 candidates: hold, or advance 1..5 cells of 0.5 m, executing 3 s of each plan.
    """

    dt_s: float = 1.0
    speed_mps: float = 0.5
    horizon_s: float = 5.0
    period_s: float = 3.0
    safety_distance_m: float = 1.5
    priority_rule: bool = False  # the paper's "Gurobi +": more followers, more weight
    priority_gain: float = 0.5  # weight factor per follower when priority_rule is on
    follower_lookahead_m: float = 10.0  # how far behind an AGV followers are counted
    merge_zones: bool = True  # one AGV at a time on the approach of a merge (problem.py)

    def __post_init__(self):
        for name in ("dt_s", "speed_mps", "horizon_s", "period_s", "safety_distance_m"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not val > 0:
                raise ValueError(f"{name} must be a number > 0, got {val!r}")
            if not math.isfinite(val):
                raise ValueError(f"{name} must be finite, got {val!r}")
        if self.period_s > self.horizon_s + 1e-9:
            raise ValueError(
                f"period_s ({self.period_s}) must not exceed horizon_s ({self.horizon_s}): "
                "the plan must cover the time until the next plan"
            )
        for name in ("horizon_s", "period_s"):
            steps = getattr(self, name) / self.dt_s
            if abs(steps - round(steps)) > 1e-6:
                raise ValueError(f"{name} ({getattr(self, name)}) must be a multiple of dt_s")
        if self.priority_gain < 0 or self.follower_lookahead_m < 0:
            raise ValueError("priority_gain and follower_lookahead_m must be >= 0")

    @property
    def cell_length_m(self) -> float:
        return self.speed_mps * self.dt_s

    @property
    def horizon_steps(self) -> int:
        """K: time steps in the horizon; candidates advance 0..K cells."""
        return int(round(self.horizon_s / self.dt_s))

    @property
    def execute_steps(self) -> int:
        """Steps of each plan executed before the next plan (period / dt)."""
        return int(round(self.period_s / self.dt_s))

    @property
    def min_separation_cells(self) -> int:
        """Smallest allowed distance between two AGVs, in cells along the lanes."""
        return max(1, int(math.ceil(self.safety_distance_m / self.cell_length_m - 1e-9)))

    @property
    def footprint_radius(self) -> int:
        """The paper's footprint: every cell within r cells along the lanes; two such balls
        overlap when the cells are at most 2r apart, so (2r+1) cells is the smallest odd
        number of cells >= the safety distance. The conflict index no longer uses it (it
        measures in the plane: :mod:`.clearance` picks its own exact ball radius)."""
        return (self.min_separation_cells) // 2


@dataclass(frozen=True)
class AgvSnapshot:
    """One AGV as the planner sees it at the start of a cycle.

    Attributes:
        agv_id: fleet-wide id.
        path_ahead: cells the AGV will drive through next, ``path_ahead[0]`` is where it is.
            Candidates use the first K+1; more cells let the priority rule count followers.
        active: False for an AGV without a task or with stale data: it only holds, and others
            plan around it as a fixed obstacle.
        priority: multiplies the AGV's progress weight.
        detours: optional alternative paths (issue 7, off unless given), each starting at
            ``path_ahead[0]``: their prefixes become extra candidates ("advance k cells along
            detour j, then hold"). Only the first K+1 cells are used.
        path_gains: optional progress per path: ``path_gains[0]`` for ``path_ahead``,
            ``path_gains[j]`` for ``detours[j-1]``; ``path_gains[j][k]`` is the gain of
            advancing k cells along that path (cells of remaining distance to the goal saved;
            may be negative for a step away). Without it advancing k cells gains k.
    """

    agv_id: AgvId
    path_ahead: tuple[CellId, ...]
    active: bool = True
    priority: float = 1.0
    detours: tuple[tuple[CellId, ...], ...] = ()
    path_gains: tuple[tuple[float, ...], ...] = ()

    @property
    def has_alternatives(self) -> bool:
        """True when the AGV carries detours or explicit gains (the general candidate set)."""
        return bool(self.detours) or bool(self.path_gains)

    @property
    def cell(self) -> CellId:
        return self.path_ahead[0]


@dataclass(frozen=True)
class FleetSnapshot:
    """The fleet at the start of planning cycle ``cycle`` (time ``time_s``)."""

    agvs: tuple[AgvSnapshot, ...]
    time_s: float = 0.0
    cycle: int = 0

    def __post_init__(self):
        ids = [a.agv_id for a in self.agvs]
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise ValueError(f"duplicate AGV id(s) in snapshot: {dup}")
        for a in self.agvs:
            if len(a.path_ahead) == 0:
                raise ValueError(f"AGV {a.agv_id!r} has an empty path_ahead")
            if a.detours or a.path_gains:
                _check_alternatives(a)


def _check_alternatives(a: AgvSnapshot) -> None:
    for j, d in enumerate(a.detours):
        if len(d) == 0 or d[0] != a.path_ahead[0]:
            raise ValueError(
                f"AGV {a.agv_id!r}: detour {j} must start at its cell {a.path_ahead[0]}, "
                f"got {tuple(d[:3])}"
            )
    if a.path_gains:
        paths = (a.path_ahead, *a.detours)
        if len(a.path_gains) != len(paths):
            raise ValueError(
                f"AGV {a.agv_id!r}: path_gains needs one entry per path (path_ahead and "
                f"{len(a.detours)} detours = {len(paths)}), got {len(a.path_gains)}"
            )
        for j, (p, g) in enumerate(zip(paths, a.path_gains)):
            if len(g) < len(p):
                raise ValueError(
                    f"AGV {a.agv_id!r}: path_gains[{j}] has {len(g)} values for a path of "
                    f"{len(p)} cells; give one per cell (gain 0 at the start)"
                )


@dataclass(frozen=True)
class Candidate:
    """Candidate motion: AGV ``agv_index`` advances ``advance_cells`` along its path, then
    holds. ``cells[t]`` is its cell at step t = 0..K."""

    agv_index: int
    advance_cells: int
    cells: tuple[CellId, ...]


@dataclass
class Plan:
    """What the planner decided for one cycle.

    Attributes:
        agv_ids: AGVs in snapshot order.
        trajectories: ``(n_agvs, K+1)`` cells per step.
        advance_cells: cells each AGV advances over the horizon.
        objective: total progress weight of the plan.
        backend: the backend whose answer was used ("hold" / "previous" for fallbacks).
        fallback: empty when the solver's plan was used, else why not.
        validation: the validator's verdict on the published plan.
        timing_s: seconds spent per phase (build, solve, validate, total).
    """

    cycle: int
    agv_ids: tuple[AgvId, ...]
    trajectories: np.ndarray
    advance_cells: np.ndarray
    objective: float
    backend: str
    fallback: str = ""
    validation: Any = None
    timing_s: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def trajectory(self, agv_id: AgvId) -> tuple[CellId, ...]:
        return tuple(int(c) for c in self.trajectories[self.agv_ids.index(agv_id)])
