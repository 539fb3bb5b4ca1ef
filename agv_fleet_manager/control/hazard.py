"""Holds out of the cycle (issue 15 item 2): an AGV that stops where its plan did not stop it.

Every published plan keeps the AGVs apart on the assumption that each follows its command.
When one reports STATUS_ERROR between two cycles (broken down, an emergency stop, a command
it refused), it stands where the others' plans expected it to have driven on, and the next
cycle can be a period and a solve away: an AGV behind it would drive into it meanwhile. So
the AGVs whose commands would take them near where it stands are told at once to hold;
an AGV held stands where its plan did not expect it either, so an AGV whose command takes it
near one of those is held too, and so on (those whose plans depend on them). Everyone else
keeps their command: their plans never came near any of them. The next cycle plans them all
again, with the stopped AGV as a fixed obstacle.

A held AGV stops where it is: at the point its command has it at now (or where it last
reported itself, if that is farther along), between two cells' centres if it is on its way
from one to the next; never behind either, so a hold never moves anyone backwards. (Held at
the next cell instead, an AGV already close behind the stopped one drove up to it: the
first measurement had bodies touching.) "Near" is the plane rule's: cell centres closer
than the safety distance (:class:`~agv_fleet_manager.core.clearance.PlaneConflicts`); a
stopped AGV's body may be half a cell off its cell's centre, so the cells round its cell's
lane neighbours count too.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from ..core.cells import CellId
from .messages import EPS_T, CommandSpec, WaypointSpec


@dataclass(frozen=True)
class HazardHold:
    """Hold ``agv_id`` at ``xy`` (m), in ``cell``: ``cause`` is the AGV whose stop
    (directly or through others held) it would have come near."""

    agv_id: str
    cell: CellId
    xy: tuple[float, float]
    cause: str


def _stop_point(wps, k: int, now_s: float, reported: tuple[float, float] | None
                ) -> tuple[CellId, tuple[float, float], tuple[CellId, ...]]:
    """Where an AGV on waypoint ``k`` of its command at ``now_s`` stops at once: the
    point the command has it at (between waypoints k and k + 1 on the straight line), or
    its reported position where that is farther along; in the cell whose centre is nearer
    (a hold's position lies in its cell); and the cells it stands between."""
    if reported is not None:  # reported on a later move (ahead of its schedule): there
        for i in range(min(len(wps) - 2, k + REPORT_AHEAD_MOVES), k, -1):
            g = _along(wps[i], wps[i + 1], reported)
            if g is not None:
                return _between(wps[i], wps[i + 1], g)
    a = wps[k]
    if k + 1 >= len(wps) or wps[k + 1].cell == a.cell or now_s < a.stamp_s:
        return a.cell, (a.x, a.y), (a.cell,)
    b = wps[k + 1]
    f = min(1.0, max(0.0, (now_s - a.stamp_s) / max(b.stamp_s - a.stamp_s, EPS_T)))
    g = _along(a, b, reported) if reported is not None else None
    return _between(a, b, f if g is None else max(f, g))  # never behind its report


#: how many moves past its schedule a report is looked for (_stop_point)
REPORT_AHEAD_MOVES = 4


def _along(a, b, p) -> float | None:
    """How far along the move from waypoint ``a`` to ``b`` (0..1) point ``p`` lies, if it
    lies on it (within half the move's length of the line); None if not, or if a and b are
    the same cell."""
    dx, dy = b.x - a.x, b.y - a.y
    n2 = dx * dx + dy * dy
    if a.cell == b.cell or n2 <= 0:
        return None
    g = ((p[0] - a.x) * dx + (p[1] - a.y) * dy) / n2
    off = abs((p[0] - a.x) * dy - (p[1] - a.y) * dx) / math.sqrt(n2)
    return g if 0.0 <= g <= 1.0 and off <= 0.5 * math.sqrt(n2) else None


def _between(a, b, f: float) -> tuple[CellId, tuple[float, float], tuple[CellId, ...]]:
    """The point ``f`` of the way from waypoint ``a`` to ``b``, in the nearer one's cell."""
    xy = (a.x + f * (b.x - a.x), a.y + f * (b.y - a.y))
    return (a.cell if f <= 0.5 else b.cell), xy, (a.cell, b.cell)


def _route_from(cmd: CommandSpec, now_s: float, reported: tuple[float, float] | None
                ) -> tuple[list[CellId], tuple]:
    """(the cells ``cmd`` has its AGV on from ``now_s`` to its expiry, in order; where it
    stops if held now: :func:`_stop_point`)."""
    wps = cmd.waypoints
    k = 0
    for i, w in enumerate(wps):
        if w.stamp_s <= now_s + EPS_T:
            k = i
        else:
            break
    end = len(wps)
    if now_s < cmd.expires_s:
        while end > k + 1 and wps[end - 1].stamp_s > cmd.expires_s + EPS_T:
            end -= 1
    else:
        end = k + 1  # expired: it stands where it stopped
    return [w.cell for w in wps[k:end]], _stop_point(wps[:end], k, now_s, reported)


def stop_holds(stopped: Mapping[str, Iterable[CellId]], commands: Mapping[str, CommandSpec],
               now_s: float, near: tuple[np.ndarray, np.ndarray],
               reported: Mapping[str, tuple[float, float]] | None = None) -> list[HazardHold]:
    """Who must hold at once, and where.

    Args:
        stopped: AGV -> the cells its body may be in (it has stopped there unexpectedly).
        commands: AGV -> the last command it was sent (AGVs without one stand: left alone).
        now_s: the clock (the commands' time base).
        reported: AGV -> its newest reported position (a hold is never behind it).
        near: CSR (ptr, idx): per cell, the cells whose centres are closer than the safety
            distance (the cell itself included).

    Returns the holds, in the order they were found (breadth first from the stopped AGVs).
    """
    ptr, idx = near
    owner: dict[int, str] = {}  # blocked cell -> the AGV that blocks it (first found)
    # cell -> AGVs whose command has them on it from now on (standing commands left out)
    users: dict[int, list[str]] = {}
    stops: dict[str, tuple] = {}  # AGV -> where it stops if held (_stop_point)
    reported = reported or {}
    for a, cmd in commands.items():
        if a in stopped or cmd is None or not cmd.waypoints:
            continue
        cells, stop = _route_from(cmd, now_s, reported.get(a))
        if all(c == cells[0] for c in cells):
            continue  # it stands anyway: every plan already has it there
        stops[a] = stop
        for c in set(cells[1:]):  # the cells it would enter (or stays on) from now
            users.setdefault(int(c), []).append(a)
    held: dict[str, HazardHold] = {}
    queue: deque[int] = deque()  # blocked cells whose users are still to be looked at

    def block(cells: Iterable[CellId], who: str) -> None:
        for c in cells:
            for n in idx[ptr[c]:ptr[c + 1]]:
                n = int(n)
                if n not in owner:
                    owner[n] = who
                    queue.append(n)

    for a, cells in stopped.items():
        block(cells, a)
    out: list[HazardHold] = []
    while queue:
        c = queue.popleft()
        for a in users.get(c, ()):
            if a in held:
                continue
            stop, xy, span = stops[a]
            cause = owner[c]
            h = HazardHold(a, int(stop), (float(xy[0]), float(xy[1])),
                           cause if cause in stopped else held[cause].cause)
            held[a] = h
            out.append(h)
            block(set(span), a)  # it stands between these now
    return out


#: a hold is stamped at least this much after the command it replaces (s): an AGV takes only
#: a newer command, and on a clock that stands still the hold's instant can be that one's
NEWER_S = 1e-3


def hold_command(prev: CommandSpec, cell: CellId, xy: tuple[float, float], now_s: float
                 ) -> CommandSpec:
    """A hold at ``xy`` in ``cell`` from ``now_s``: newer than ``prev``, the AGV's last
    command, and valid as long (the next cycle replans it)."""
    stamp = max(now_s, prev.stamp_s + NEWER_S)
    valid = max(prev.expires_s - stamp, 1.0)
    wp = WaypointSpec(now_s, float(xy[0]), float(xy[1]), int(cell))
    return CommandSpec(prev.agv_id, prev.plan_id, stamp, (wp,), valid, True, prev.frame_id)
