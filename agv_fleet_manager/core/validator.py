"""Independent safety check of a plan against the plant geometry (DESIGN.md §2, "Safety gate").

It shares no code with the conflict index in :mod:`.problem` and :mod:`.clearance`: positions
are turned into points in metres, and for every step of the plan each pair of AGVs that a k-d
tree finds near each other gets its closest approach in the plane, in closed form, as both
move in straight lines between their cells (so every step, half step and instant between
is covered; swaps and pass-throughs show up as distance zero). Closer than the safety
distance between centres is a ``separation`` violation; at every step and half step the
bodies (oriented rectangles of each AGV's footprint, heading along its motion) are also
tested for overlap, a ``collision``. Moves are checked against lane directions and the
speed limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .cells import CellGraph
from .types import FleetSnapshot


@dataclass(frozen=True)
class Violation:
    kind: str  # "separation", "collision", "move", "start", "inactive", "shape"
    step: float
    agvs: tuple[str, ...]
    detail: str


@dataclass
class ValidationResult:
    """The verdict; ``min_distance_m`` is the smallest distance between two AGVs' centres in
    the plane over the plan (the safety distance when nobody came near)."""

    ok: bool
    violations: list[Violation] = field(default_factory=list)
    min_distance_m: float = math.inf

    def summary(self) -> str:
        if self.ok:
            return f"ok (min distance {self.min_distance_m:.2f} m in the plane)"
        v = self.violations[0]
        return (
            f"{len(self.violations)} violation(s); first: {v.kind} at step {v.step} "
            f"{'/'.join(v.agvs)}: {v.detail}"
        )


class PlanValidator:
    """Checks plans against the plant geometry.

    Args:
        cells: used only to turn cell ids into points and lane moves (no conflict data).
        safety_distance_m: required distance in the plane between the centres of any two
            AGVs, at every instant.
        speed_mps, dt_s: the speed limit per step.

    The bodies are the plant's footprints (:meth:`~.plant_model.Plant.footprint`, by AGV id).
    """

    def __init__(self, cells: CellGraph, safety_distance_m: float, speed_mps: float, dt_s: float):
        self.cells = cells
        self.plant = cells.plant
        self.safety = float(safety_distance_m)
        self.step_m = float(speed_mps) * float(dt_s)
        N = cells.num_cells
        self._move_codes = np.array(sorted(a * N + b for a, b in cells.directed_moves),
                                    dtype=np.int64)
        self._bodies: dict[str, tuple[float, float]] = {}

    def _body(self, agv_id: str) -> tuple[float, float]:
        """(half length, half width) of AGV ``agv_id``'s body (m)."""
        b = self._bodies.get(agv_id)
        if b is None:
            fp = self.plant.footprint(agv_id)
            b = self._bodies[agv_id] = (0.5 * fp.length_m, 0.5 * fp.width_m)
        return b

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
        min_d, close = self._separation(snapshot, traj, ids, allow_preexisting, viol)
        self._bodies_apart(snapshot, traj, ids, allow_preexisting, viol, close)
        if min_d == math.inf and n > 1:
            min_d = self.safety  # nobody came near
        return ValidationResult(not viol, viol, min_d)

    def _tolerated(self, traj, i, j, allow_preexisting: bool, d0: float) -> bool:
        """A pair too close at step 0 that both hold still, under ``allow_preexisting``."""
        return allow_preexisting and d0 < self.safety - 1e-6 and bool(
            (traj[i] == traj[i, 0]).all() and (traj[j] == traj[j, 0]).all())

    def _separation(self, snapshot, traj, ids, allow_preexisting, viol) -> float:
        """Closest approach of centres per step, in closed form: for two points moving
        linearly, p(s) = p0 + s·v (s in [0, 1]) with p0 the difference at the step's start and
        v the difference of their displacements, |p(s)| is smallest at s* = −p0·v / v·v
        clipped to [0, 1]. Appends violations; returns the smallest distance seen and the
        steps ``(t, i, j)`` in which a pair came close enough for the bodies to touch."""
        xy = self.cells.xy
        n, T1 = traj.shape
        min_d = math.inf
        close = []
        touch = 2.0 * max((math.hypot(*self._body(a)) for a in ids), default=0.0)
        reach = max(self.safety, touch) + self.step_m * 1.5  # midpoints of a close pair
        for t in range(max(T1 - 1, 1)):
            a = xy[traj[:, t]]
            b = xy[traj[:, min(t + 1, T1 - 1)]]
            pairs = cKDTree(0.5 * (a + b)).query_pairs(reach, output_type="ndarray")
            if not len(pairs):
                continue
            i, j = pairs[:, 0], pairs[:, 1]
            p0 = a[i] - a[j]
            v = (b[i] - a[i]) - (b[j] - a[j])
            vv = np.einsum("ij,ij->i", v, v)
            s = np.clip(-np.einsum("ij,ij->i", p0, v) / np.where(vv > 0, vv, 1.0), 0.0, 1.0)
            d = np.hypot(*(p0 + s[:, None] * v).T)
            min_d = min(min_d, float(d.min()))
            close += [(t, int(i[k]), int(j[k])) for k in np.flatnonzero(d < touch)]
            for k in np.flatnonzero(d < self.safety - 1e-6):  # none in a safe plan
                ik, jk = int(i[k]), int(j[k])
                if self._tolerated(traj, ik, jk, allow_preexisting,
                                   math.hypot(*(xy[traj[ik, 0]] - xy[traj[jk, 0]]))):
                    continue
                viol.append(Violation("separation", round(t + float(s[k]), 3),
                                      (ids[ik], ids[jk]), f"centres {d[k]:.2f} m apart in "
                                      f"the plane, need {self.safety} m"))
        return min_d, close

    def _headings(self, snapshot, traj) -> np.ndarray:
        """``(n, 2T−1)`` heading (rad) of each AGV at each step and half step: along its move
        while it moves, else along its last move, else along its path ahead or its lane."""
        xy = self.cells.xy
        n, T1 = traj.shape
        out = np.zeros((n, 2 * T1 - 1))
        for i, agv in enumerate(snapshot.agvs):
            row = traj[i]
            h = self._rest_heading(agv, int(row[0]))
            for t in range(T1):
                if t + 1 < T1 and row[t + 1] != row[t]:
                    dx, dy = xy[row[t + 1]] - xy[row[t]]
                    h = math.atan2(dy, dx)
                elif t > 0 and row[t] != row[t - 1]:
                    dx, dy = xy[row[t]] - xy[row[t - 1]]
                    h = math.atan2(dy, dx)
                out[i, 2 * t] = h
                if t + 1 < T1:
                    out[i, 2 * t + 1] = h
        return out

    def _rest_heading(self, agv, cell: int) -> float:
        xy = self.cells.xy
        if len(agv.path_ahead) > 1:
            dx, dy = xy[agv.path_ahead[1]] - xy[agv.path_ahead[0]]
            return math.atan2(dy, dx)
        loc = self.cells.locations[cell]
        if loc.v is not None:
            (ux, uy), (vx, vy) = self.plant.xy(loc.u), self.plant.xy(loc.v)
            return math.atan2(vy - uy, vx - ux)
        return 0.0

    def _bodies_apart(self, snapshot, traj, ids, allow_preexisting, viol, close) -> None:
        """Bodies (oriented rectangles) must not overlap at any step or half step; tested by
        separating axes (two convex polygons are disjoint iff their projections on one of
        their edge normals are), for the pairs whose centres came within two body
        half-diagonals during a step (``close``: no other pair can touch)."""
        if not close:
            return
        xy = self.cells.xy
        T1 = traj.shape[1]
        heads = self._headings(snapshot, traj)
        seen = set()
        for t, i, j in sorted(close):
            for s2 in (2 * t, 2 * t + 1, 2 * t + 2):
                if s2 > 2 * (T1 - 1) or (i, j) in seen:
                    continue
                st, mid = divmod(s2, 2)
                pi, pj = xy[traj[i, st]], xy[traj[j, st]]
                if mid:
                    pi = 0.5 * (pi + xy[traj[i, st + 1]])
                    pj = 0.5 * (pj + xy[traj[j, st + 1]])
                if not _overlap(pi, heads[i, s2], self._body(ids[i]), pj, heads[j, s2],
                                self._body(ids[j])):
                    continue
                if self._tolerated(traj, i, j, allow_preexisting, 0.0):
                    continue  # both hold still: the overlap was there at step 0
                seen.add((i, j))
                viol.append(Violation("collision", st + 0.5 * mid, (ids[i], ids[j]),
                                      "bodies overlap in the plane"))


def _corners(c, h, half) -> np.ndarray:
    u = np.array([math.cos(h), math.sin(h)])
    w = np.array([-u[1], u[0]])
    return np.array([c + sx * half[0] * u + sy * half[1] * w
                     for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))])


def _overlap(ca, ha, half_a, cb, hb, half_b) -> bool:
    """True if the two rectangles share interior points (touching is not overlapping)."""
    pa, pb = _corners(ca, ha, half_a), _corners(cb, hb, half_b)
    for h in (ha, hb):
        for axis in (np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h),
                                                                     math.cos(h)])):
            qa, qb = pa @ axis, pb @ axis
            if qa.max() <= qb.min() + 1e-9 or qb.max() <= qa.min() + 1e-9:
                return False
    return True
