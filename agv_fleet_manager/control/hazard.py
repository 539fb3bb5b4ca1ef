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
                ) -> tuple[CellId, tuple[float, float]]:
    """Where an AGV on waypoint ``k`` of its command at ``now_s`` stops at once: the
    point the command has it at (between waypoints k and k + 1 on the straight line), or
    its reported position where that is farther along; in the cell whose centre is nearer
    (a hold's position lies in its cell)."""
    a = wps[k]
    if k + 1 >= len(wps) or wps[k + 1].cell == a.cell or now_s < a.stamp_s:
        return a.cell, (a.x, a.y)
    b = wps[k + 1]
    dx, dy = b.x - a.x, b.y - a.y
    f = min(1.0, max(0.0, (now_s - a.stamp_s) / max(b.stamp_s - a.stamp_s, EPS_T)))
    if reported is not None:
        n2 = dx * dx + dy * dy
        g = ((reported[0] - a.x) * dx + (reported[1] - a.y) * dy) / n2 if n2 > 0 else 0.0
        off = abs((reported[0] - a.x) * dy - (reported[1] - a.y) * dx) / math.sqrt(n2) \
            if n2 > 0 else math.inf
        if off <= math.sqrt(n2) and 0.0 <= g <= 1.0:  # on this move: never behind it
            f = max(f, g)
    xy = (a.x + f * dx, a.y + f * dy)
    return (a.cell if f <= 0.5 else b.cell), xy


def _route_from(cmd: CommandSpec, now_s: float, reported: tuple[float, float] | None
                ) -> tuple[list[CellId], CellId, tuple[float, float]]:
    """(the cells ``cmd`` has its AGV on from ``now_s`` to its expiry, in order; the cell
    and point where it stops if held now)."""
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
    cell, xy = _stop_point(wps, k, now_s, reported) if end > k + 1 else (wps[k].cell, (
        wps[k].x, wps[k].y))
    return [w.cell for w in wps[k:end]], cell, xy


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
    blocked: set[int] = set()
    owner: dict[int, str] = {}  # blocked cell -> the AGV that blocks it (first found)
    # cell -> AGVs whose command has them on it from now on (standing commands left out)
    users: dict[int, list[str]] = {}
    route: dict[str, tuple[list[CellId], CellId, tuple[float, float]]] = {}
    reported = reported or {}
    for a, cmd in commands.items():
        if a in stopped or cmd is None or not cmd.waypoints:
            continue
        cells, stop, xy = _route_from(cmd, now_s, reported.get(a))
        if all(c == cells[0] for c in cells):
            continue  # it stands anyway: every plan already has it there
        route[a] = (cells, stop, xy)
        for c in set(cells[1:]):  # the cells it would enter (or stays on) from now
            users.setdefault(int(c), []).append(a)
    held: dict[str, HazardHold] = {}
    queue: list[tuple[int, str]] = []

    def block(cells: Iterable[CellId], who: str) -> None:
        for c in cells:
            for n in idx[ptr[c]:ptr[c + 1]]:
                n = int(n)
                if n not in blocked:
                    blocked.add(n)
                    owner[n] = who
                    queue.append((n, who))

    for a, cells in stopped.items():
        block(cells, a)
    out: list[HazardHold] = []
    while queue:
        c, who = queue.pop(0)
        for a in users.get(c, ()):
            if a in held:
                continue
            cells, stop, xy = route[a]
            cause = owner[c]
            h = HazardHold(a, int(stop), (float(xy[0]), float(xy[1])),
                           cause if cause in stopped else held[cause].cause)
            held[a] = h
            out.append(h)
            block({cells[0], *cells[1:2], stop}, a)  # it stands between two of these now
    return out


def hold_command(prev: CommandSpec, cell: CellId, xy: tuple[float, float], now_s: float
                 ) -> CommandSpec:
    """A hold at ``xy`` in ``cell`` from ``now_s`` (newer than ``prev``, the AGV's last
    command, and valid as long: the next cycle replans it)."""
    valid = max(prev.expires_s - now_s, 1.0)
    wp = WaypointSpec(now_s, float(xy[0]), float(xy[1]), int(cell))
    return CommandSpec(prev.agv_id, prev.plan_id, now_s, (wp,), valid, True, prev.frame_id)
