"""Regions the others keep clear of (issue 15 items 1 and 4): where an AGV may be besides the
one cell its snapshot entry gives it.

* **An old state's uncertainty** (:func:`trail`). An AGV whose newest state is older than the
  plan's instant is planned where its command has taken it by then; had it stopped after
  that state, it would still be behind. The cells its command passed more than one time step
  (``trust_s``) after the state's stamp are its trail: the older the state, the longer.
* **A non-compliant AGV** (:func:`uncontrolled_region`): it does not follow its commands, so
  it may be anywhere it can drive: the cells within one cell plus what it can drive in the
  age of its state and the time it has been non-compliant (capped at the horizon's reach) of
  where it reports itself.

:func:`keep_clear` cuts every other AGV's path (and detours) at the first cell that comes
within the safety distance of another's region and nearer to it than the cell before: an AGV
may hold or move away from a region, never towards it. Controllers need nothing new: they
plan along the cut paths, and the validator checks the plan as ever.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from ..core.cells import CellGraph, CellId
from ..core.types import FleetSnapshot, PlanningConfig
from .messages import EPS_T, CommandSpec
from .vehicle import Vehicle


def command_visits(cmd: CommandSpec, later: Sequence[CommandSpec], until: float
                   ) -> list[tuple[int, float]]:
    """(cell, stamp) of ``cmd``'s waypoints before ``until`` and before the first of
    ``later`` (commands sent after it) that begins after it: what it was followed for."""
    if not cmd.waypoints:
        return []
    t0 = cmd.waypoints[0].stamp_s
    nxt = [c.waypoints[0].stamp_s for c in later if c.waypoints
           and c.waypoints[0].stamp_s > t0 + EPS_T]
    end = min([until, *nxt])
    return [(int(w.cell), w.stamp_s) for w in cmd.waypoints if w.stamp_s < end - EPS_T]


def trail(tr: Vehicle, at_s: float, trust_s: float, cell: CellId) -> frozenset[int]:
    """Cells of ``tr``'s commands since its state with waypoint stamps from
    ``tr.stamp_s + trust_s`` up to ``at_s`` (exclusive), other than ``cell`` (where it is
    planned): those still in its history and those folded into its chain
    (``tr.chain_cells``, however long it has been silent)."""
    if tr.command is None or at_s - tr.stamp_s <= trust_s + EPS_T:
        return frozenset()
    lo = tr.stamp_s + trust_s - EPS_T
    out = {c for c, t in tr.chain_cells.items() if lo <= t < at_s - EPS_T}
    for k, cmd in enumerate(tr.commands):  # each followed up to the next that began later
        out.update(c for c, t in command_visits(cmd, tr.commands[k + 1:], at_s) if t >= lo)
    return frozenset(out - {cell})


#: a pose this share of a cell or less from its cell's centre stands on the centre (a
#: vehicle's localisation noise is not a body between two cells)
ON_CENTRE_SHARE = 0.1
#: a report of less than this speed (m/s): it stands where it reports
STANDING_MPS = 0.02


def straddled(cells: CellGraph, tr: Vehicle) -> frozenset[int]:
    """The lane neighbours of ``tr``'s cell that its body reaches into when it stands at its
    last reported pose off the cell's centre (it stopped between two cells: broken down,
    or it refused a command on its way, or was held where it was): those the pose is
    nearer than the cell's centre is, by more than ON_CENTRE_SHARE of a cell. Empty when it
    stands on the centre."""
    if tr.pose_xy is None or tr.cell is None:
        return frozenset()
    x, y = tr.pose_xy[0], tr.pose_xy[1]
    cx, cy = cells.xy[tr.cell]
    tol = ON_CENTRE_SHARE * cells.cell_length_m
    if math.hypot(x - cx, y - cy) <= tol:
        return frozenset()
    out = set()
    for n in cells.neighbours(tr.cell):
        nx, ny = cells.xy[n]
        if math.hypot(x - nx, y - ny) < math.hypot(cx - nx, cy - ny) - tol:
            out.add(int(n))
    return frozenset(out)


def uncontrolled_radius_m(config: PlanningConfig, tr: Vehicle, at_s: float) -> float:
    """How far (m) from where it reported itself a non-compliant AGV may be at ``at_s``."""
    t = max(at_s - tr.stamp_s, 0.0)
    if math.isfinite(tr.noncompliant_since):
        t += max(at_s - tr.noncompliant_since, 0.0)
    speed = max(config.speed_mps, tr.speed_seen)  # it may drive faster than it should
    return config.cell_length_m + speed * min(t, config.horizon_s)


def uncontrolled_region(cells: CellGraph, config: PlanningConfig, tr: Vehicle, at_s: float
                        ) -> frozenset[int]:
    """Cells within :func:`uncontrolled_radius_m` of ``tr``'s last reported position."""
    x, y = (tr.pose_xy[0], tr.pose_xy[1]) if tr.pose_xy is not None else cells.xy[tr.cell]
    d = np.hypot(cells.xy[:, 0] - x, cells.xy[:, 1] - y)
    return frozenset(int(c) for c in np.flatnonzero(d <= uncontrolled_radius_m(config, tr,
                                                                                at_s)))


def keep_clear(snapshot: FleetSnapshot, regions: dict[str, frozenset[int]], cells: CellGraph,
               safety_m: float) -> tuple[FleetSnapshot, tuple[str, ...]]:
    """``snapshot`` with each active AGV's paths cut before the first cell that is within
    ``safety_m`` of another AGV's region and no farther from it than the cell before; and
    the AGVs whose paths were cut."""
    owners = [a for a, r in regions.items() if r]
    if not owners:
        return snapshot, ()
    pts, who = [], []
    for k, a in enumerate(owners):
        cs = sorted(regions[a])
        pts.append(cells.xy[cs])
        who.append(np.full(len(cs), k))
    tree = cKDTree(np.concatenate(pts))
    owner_of = np.concatenate(who)
    index = {a: k for k, a in enumerate(owners)}
    # Every path and detour of every active AGV, end to end in one array: the distance of
    # each of their cells to the nearest region cell of another owner within reach, for
    # all of them at once (one pair query, not one ball query per path).
    segs: list[tuple[int, int]] = []  # (start, end) in the flat array, per path
    flat: list[int] = []
    mine: list[int] = []
    for a in snapshot.agvs:
        if not a.active or len(a.path_ahead) < 2:
            continue
        me = index.get(a.agv_id, -1)
        for path in (a.path_ahead, *a.detours):
            segs.append((len(flat), len(flat) + len(path)))
            flat.extend(path)
            mine.extend([me] * len(path))
    d = np.full(len(flat), math.inf)
    if flat:
        p = cells.xy[np.asarray(flat, dtype=np.int64)]
        pairs = cKDTree(p).sparse_distance_matrix(tree, safety_m - 1e-6,
                                                  output_type="ndarray")
        i, j = pairs["i"], pairs["j"]
        other = owner_of[j] != np.asarray(mine, dtype=np.int64)[i]
        i, j = i[other], j[other]
        np.minimum.at(d, i, np.hypot(*(tree.data[j] - p[i]).T))
    # A path is cut before its first cell (after the first) within reach of another's
    # region and no farther from it than the cell before.
    stop = np.zeros(len(flat), dtype=bool)
    stop[1:] = np.isfinite(d[1:]) & (d[1:] <= d[:-1] + 1e-9)
    stops = np.flatnonzero(stop)

    def cut_len(s: int, e: int) -> int:
        k = int(np.searchsorted(stops, s + 1))
        return int(stops[k]) - s if k < len(stops) and stops[k] < e else e - s

    out, cut_ids = [], []
    segs_left = iter(segs)
    for a in snapshot.agvs:
        if not a.active or len(a.path_ahead) < 2:
            out.append(a)
            continue
        lens = [cut_len(*next(segs_left)) for _ in range(1 + len(a.detours))]
        if lens == [len(p) for p in (a.path_ahead, *a.detours)]:
            out.append(a)
            continue
        cut_ids.append(a.agv_id)
        path = a.path_ahead[: lens[0]]
        detours = tuple(dt[:n] for dt, n in zip(a.detours, lens[1:]))
        gains = tuple(g[:n] for g, n in zip(a.path_gains, lens))
        out.append(replace(a, path_ahead=path, detours=detours, path_gains=gains))
    return FleetSnapshot(tuple(out), time_s=snapshot.time_s, cycle=snapshot.cycle), \
        tuple(cut_ids)
