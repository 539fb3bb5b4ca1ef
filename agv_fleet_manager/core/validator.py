"""Independent safety check of a plan against the plant geometry (DESIGN.md §2, "Safety gate").

It shares no code with the conflict index in :mod:`.problem`: positions are turned into points
in metres, AGVs that come near each other are found with a k-d tree on those points, and their
distance is measured along the plant's lanes (metres, Dijkstra over plant nodes) at every step
and half step, so swaps and pass-throughs show up as distance zero. Moves are checked against
lane directions and the speed limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

from .cells import CellGraph
from .types import FleetSnapshot


@dataclass(frozen=True)
class Violation:
    kind: str  # "separation", "move", "start", "inactive", "shape"
    step: float
    agvs: tuple[str, ...]
    detail: str


@dataclass
class ValidationResult:
    ok: bool
    violations: list[Violation] = field(default_factory=list)
    min_distance_m: float = math.inf

    def summary(self) -> str:
        if self.ok:
            return f"ok (min distance {self.min_distance_m:.2f} m)"
        v = self.violations[0]
        return (
            f"{len(self.violations)} violation(s); first: {v.kind} at step {v.step} "
            f"{'/'.join(v.agvs)}: {v.detail}"
        )


class PlanValidator:
    """Checks plans against the plant geometry.

    Args:
        cells: used only to turn cell ids into lane positions (no conflict data).
        safety_distance_m: required distance along lanes between any two AGVs.
        speed_mps, dt_s: the speed limit per step.
    """

    def __init__(self, cells: CellGraph, safety_distance_m: float, speed_mps: float, dt_s: float):
        self.cells = cells
        self.plant = cells.plant
        self.safety = float(safety_distance_m)
        self.step_m = float(speed_mps) * float(dt_s)
        self._und = nx.Graph()
        for u, v, d in self.plant.graph.edges(data=True):
            self._und.add_edge(u, v, length_m=d["length_m"])
        self._lane_len = {
            frozenset((u, v)): d["length_m"] for u, v, d in self._und.edges(data=True)
        }
        self._from: dict = {}
        N = cells.num_cells
        self._move_codes = np.array(sorted(a * N + b for a, b in cells.directed_moves),
                                    dtype=np.int64)

    def _node_dist(self, a, b) -> float:
        """Distance along lanes between plant nodes (m); inf beyond twice the safety distance
        (farther than anything the check needs)."""
        if a == b:
            return 0.0
        d = self._from.get(a)
        if d is None:
            d = nx.single_source_dijkstra_path_length(
                self._und, a, cutoff=2 * self.safety, weight="length_m"
            )
            self._from[a] = d
        return d.get(b, math.inf)

    def _ends(self, cell: int):
        """(node, distance to it) pairs through which a point leaves its lane."""
        loc = self.cells.locations[cell]
        if loc.v is None:
            return ((loc.u, 0.0),)
        length = self._lane_len[frozenset((loc.u, loc.v))]
        return ((loc.u, loc.offset_m), (loc.v, length - loc.offset_m))

    def lane_distance(self, c1: int, c2: int) -> float:
        """Distance along lanes between two cells (m)."""
        if c1 == c2:
            return 0.0
        l1, l2 = self.cells.locations[c1], self.cells.locations[c2]
        best = math.inf
        if (
            l1.v is not None
            and l2.v is not None
            and frozenset((l1.u, l1.v)) == frozenset((l2.u, l2.v))
        ):
            length = self._lane_len[frozenset((l1.u, l1.v))]
            o2 = l2.offset_m if l2.u == l1.u else length - l2.offset_m
            best = abs(l1.offset_m - o2)
        for n1, d1 in self._ends(c1):
            for n2, d2 in self._ends(c2):
                best = min(best, d1 + self._node_dist(n1, n2) + d2)
        return best

    def validate(self, snapshot: FleetSnapshot, trajectories: np.ndarray,
                 allow_preexisting: bool = False) -> ValidationResult:
        """Check a plan (``trajectories[i, t]`` = cell of AGV i at step t) for ``snapshot``.

        With ``allow_preexisting``, pairs already too close at step 0 are tolerated as long
        as both of them hold still (an emergency stop), and reported.
        """
        viol: list[Violation] = []
        ids = [a.agv_id for a in snapshot.agvs]
        traj = np.asarray(trajectories)
        if traj.ndim != 2 or traj.shape[0] != len(ids):
            return ValidationResult(False, [Violation("shape", 0, (), f"shape {traj.shape}")])
        n, T1 = traj.shape
        cur = np.array([a.cell for a in snapshot.agvs], dtype=np.int64)
        for i in np.flatnonzero(traj[:, 0] != cur):
            viol.append(Violation("start", 0, (ids[i],),
                                  f"plan starts at cell {traj[i, 0]}, AGV is at {cur[i]}"))
        inactive = np.array([not a.active for a in snapshot.agvs], dtype=bool)
        moved_any = (traj != traj[:, :1]).any(axis=1)
        for i in np.flatnonzero(inactive & moved_any):
            viol.append(Violation("inactive", 0, (ids[i],), "inactive AGV is moved"))
        # Every move: one step along a lane, in its direction, within the speed limit.
        c0, c1 = traj[:, :-1], traj[:, 1:]
        ii, tt = np.nonzero(c0 != c1)
        if len(ii):
            a, b = c0[ii, tt], c1[ii, tt]
            dxy = np.hypot(*(self.cells.xy[b] - self.cells.xy[a]).T)
            code = a * self.cells.num_cells + b
            bad = (dxy > self.step_m * (1 + 1e-6)) | ~np.isin(code, self._move_codes)
            for k in np.flatnonzero(bad):
                viol.append(Violation("move", int(tt[k]), (ids[ii[k]],),
                                      f"cell {a[k]} -> {b[k]} is not one step along a lane"))
        # Separation at every step and half step.
        xy = self.cells.xy
        min_d = math.inf
        tolerated = set()
        for s2 in range(2 * (T1 - 1) + 1):
            t0, half = divmod(s2, 2)
            p = xy[traj[:, t0]]
            if half:
                p = 0.5 * (p + xy[traj[:, t0 + 1]])
            tree = cKDTree(p)
            for i, j in tree.query_pairs(self.safety - 1e-9):
                d = self._pair_distance(traj, i, j, t0, half)
                min_d = min(min_d, d)
                if d < self.safety - 1e-6:
                    key = (min(i, j), max(i, j))
                    if s2 == 0 and allow_preexisting:
                        tolerated.add(key)
                        continue
                    if key in tolerated and (traj[i] == traj[i, 0]).all() and (
                        traj[j] == traj[j, 0]
                    ).all():
                        continue
                    viol.append(Violation("separation", t0 + 0.5 * half, (ids[i], ids[j]),
                                          f"{d:.2f} m apart along lanes, need "
                                          f"{self.safety} m"))
        if min_d == math.inf and n > 1:
            min_d = self.safety  # nobody came near
        return ValidationResult(not viol, viol, min_d)

    def _pair_distance(self, traj, i, j, t0, half) -> float:
        if not half:
            return self.lane_distance(int(traj[i, t0]), int(traj[j, t0]))
        # Midway between steps: each AGV is halfway along its move; measure from both ends
        # of each move and take the smallest bound that is still exact for straight lanes.
        ai, bi = int(traj[i, t0]), int(traj[i, t0 + 1])
        aj, bj = int(traj[j, t0]), int(traj[j, t0 + 1])
        hi = 0.5 * self.step_m if ai != bi else 0.0
        hj = 0.5 * self.step_m if aj != bj else 0.0
        if (ai, bi) == (bj, aj) and ai != bi:
            return 0.0  # swap through each other
        if ai == aj and bi == bj:
            return 0.0
        cands = []
        for ci, di in ((ai, hi), (bi, hi)):
            for cj, dj in ((aj, hj), (bj, hj)):
                cands.append(self.lane_distance(ci, cj) - di - dj)
        # The true distance between the midpoints is at least the largest of these lower
        # bounds and exact when measured between the ends on the far sides.
        return max(0.0, max(cands)) if cands else 0.0
