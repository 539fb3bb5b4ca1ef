"""Safety measured in the plane, as the plant would see it (issue 14): what the simulator's
:class:`~.simulator.SafetyMeter` and the ROS ``fleet_monitor``
(:mod:`agv_fleet_manager.ros.fleet_observer`) count. It shares no code with the planner's
conflict index (:mod:`agv_fleet_manager.core.clearance`) or the plan validator
(:mod:`agv_fleet_manager.core.validator`), and neither of them imports it.

At one instant, given each AGV's centre, heading and body (length x width):

* a **collision** is two bodies (oriented rectangles) overlapping;
* a **near miss** is two centres closer than the safety distance (the plant file's
  ``safety_distance_m``, between centres in the plane);
* the **body gap** is the clearance between two bodies (0 when they overlap): what a safety
  scanner on the AGV sees. The plant check makes the safety distance large enough that
  bodies cannot touch while centres keep it.

Pairs near each other are found with a k-d tree on the centres; the rectangle tests are the
separating-axis test and the smallest corner-to-edge distance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..core.cells import CellGraph
from ..core.plant_model import Footprint


def corners(xy: np.ndarray, heading: np.ndarray, half: np.ndarray) -> np.ndarray:
    """``(n, 4, 2)`` corners of bodies centred at ``xy`` (n, 2), facing ``heading`` (n,, rad),
    with half length and half width ``half`` (n, 2), counter-clockwise."""
    u = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    w = np.stack([-u[:, 1], u[:, 0]], axis=-1)
    sx = np.array([1.0, -1.0, -1.0, 1.0])[None, :, None]
    sy = np.array([1.0, 1.0, -1.0, -1.0])[None, :, None]
    return (xy[:, None, :] + sx * (half[:, 0, None, None] * u[:, None, :])
            + sy * (half[:, 1, None, None] * w[:, None, :]))


def overlapping(ca: np.ndarray, cb: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Per pair of rectangles ``ca[k]``, ``cb[k]`` (corners, (m, 4, 2)): do their interiors
    overlap? Separating axes: the edge normals of both (touching is not overlapping)."""
    sep = np.zeros(len(ca), dtype=bool)
    for c in (ca, cb):
        for e in (c[:, 1] - c[:, 0], c[:, 2] - c[:, 1]):
            axis = e / np.linalg.norm(e, axis=1, keepdims=True)
            pa = np.einsum("mkj,mj->mk", ca, axis)
            pb = np.einsum("mkj,mj->mk", cb, axis)
            sep |= (pa.max(1) <= pb.min(1) + tol) | (pb.max(1) <= pa.min(1) + tol)
    return ~sep


def _corner_to_edges(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Per pair, the smallest distance from a corner of ``p`` (m, 4, 2) to an edge of ``q``."""
    a = q[:, None, :, :]  # edge starts (m, 1, 4, 2)
    ab = np.roll(q, -1, axis=1)[:, None, :, :] - a
    ap = p[:, :, None, :] - a  # (m, 4 corners, 4 edges, 2)
    s = np.clip(np.sum(ap * ab, axis=-1) / np.sum(ab * ab, axis=-1), 0.0, 1.0)
    d = ap - s[..., None] * ab
    return np.sqrt(np.sum(d * d, axis=-1)).min(axis=(1, 2))


def gaps(ca: np.ndarray, cb: np.ndarray, overlap: np.ndarray | None = None) -> np.ndarray:
    """Per pair, the clearance between the two rectangles (m; 0 when they overlap, as given
    by ``overlap`` or :func:`overlapping`). For disjoint convex polygons it is the smallest
    distance from a corner of one to an edge of the other."""
    g = np.minimum(_corner_to_edges(ca, cb), _corner_to_edges(cb, ca))
    return np.where(overlapping(ca, cb) if overlap is None else overlap, 0.0, g)


def lane_headings(cells: CellGraph) -> np.ndarray:
    """``(N,)`` heading (rad) of each cell's lane, for an AGV whose motion is not yet known:
    along its lane (u → v), and on a node along its first lane out (else in)."""
    plant = cells.plant
    g = plant.graph
    out = np.zeros(cells.num_cells)
    for c, loc in enumerate(cells.locations):
        if loc.v is not None:
            a, b = loc.u, loc.v
        else:
            succ, pred = sorted(g.successors(loc.u)), sorted(g.predecessors(loc.u))
            if succ:
                a, b = loc.u, succ[0]
            elif pred:
                a, b = pred[0], loc.u
            else:
                continue
        (ax, ay), (bx, by) = plant.xy(a), plant.xy(b)
        out[c] = math.atan2(by - ay, bx - ax)
    return out


def moving_headings(a: np.ndarray, b: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Headings of AGVs moving from ``a`` to ``b`` (n, 2): along the motion, else ``last``."""
    d = b - a
    moving = np.hypot(d[:, 0], d[:, 1]) > 1e-9
    return np.where(moving, np.arctan2(d[:, 1], d[:, 0]), last)


@dataclass
class Instant:
    """What one instant measured.

    Attributes:
        contact: pairs (i < j) whose bodies overlap.
        near: pairs whose centres are closer than the safety distance.
        centre_m: centre distance of every pair the k-d tree found near (m).
        gap_m: body gap of the same pairs (m).
        min_centre_m, min_gap_m: the smallest of those (inf: nobody near).
    """

    contact: set[tuple[int, int]] = field(default_factory=set)
    near: set[tuple[int, int]] = field(default_factory=set)
    centre_m: dict[tuple[int, int], float] = field(default_factory=dict)
    gap_m: dict[tuple[int, int], float] = field(default_factory=dict)
    min_centre_m: float = math.inf
    min_gap_m: float = math.inf


class PlaneMeter:
    """Measures a fleet at one instant: collisions, near misses, centre distances and body
    gaps in the plane.

    Args:
        safety_distance_m: between centres; closer is a near miss.
        footprints: each AGV's body, in the order of the positions given to :meth:`measure`.
    """

    def __init__(self, safety_distance_m: float, footprints: Sequence[Footprint]):
        self.safety = float(safety_distance_m)
        self.half = np.array([[0.5 * f.length_m, 0.5 * f.width_m] for f in footprints],
                             dtype=float).reshape(-1, 2)
        diag = 2.0 * np.hypot(*self.half.T).max() if len(self.half) else 0.0
        # pairs farther apart than this neither touch nor are near, and are not reported
        self.reach = max(self.safety, float(diag)) + 0.5

    def measure(self, xy: np.ndarray, heading: np.ndarray,
                rows: np.ndarray | None = None) -> Instant:
        """Measure the AGVs at ``xy`` (n, 2) facing ``heading`` (n,); ``rows`` (n,) says which
        footprint each is (default: the first n, in order)."""
        out = Instant()
        if len(xy) < 2:
            return out
        pairs = cKDTree(xy).query_pairs(self.reach, output_type="ndarray")
        if not len(pairs):
            return out
        half = self.half[np.arange(len(xy)) if rows is None else rows]
        i, j = pairs[:, 0], pairs[:, 1]
        centre = np.hypot(*(xy[i] - xy[j]).T)
        c = corners(xy, heading, half)
        ov = overlapping(c[i], c[j])
        gap = gaps(c[i], c[j], ov)
        for k in range(len(pairs)):
            key = (int(i[k]), int(j[k]))
            out.centre_m[key] = float(centre[k])
            out.gap_m[key] = float(gap[k])
            if centre[k] < self.safety - 1e-6:
                out.near.add(key)
            if ov[k]:
                out.contact.add(key)
        out.min_centre_m = float(centre.min())
        out.min_gap_m = float(gap.min())
        return out
