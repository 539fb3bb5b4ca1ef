"""The chain of commands since an AGV's newest state (issue 15 item 1): under the command
protocol an AGV follows each command it is sent, and each new one goes on from where the
one before put it; so an AGV whose state is older than the plan's instant is where the chain
has taken it by then (:func:`predict`), and stops at the last one's expiry.

The tracker keeps an AGV's last few commands (``Vehicle.commands``) to judge its states by;
the chain since its newest state is folded as commands leave that history (:func:`fold`:
``Vehicle.chain``, ``chain_broken``, and the cells they took it through, ``chain_cells``),
so that a silent AGV is predicted along every command it was sent, however many (the soak's
bug A: five commands on, it was planned back at its last reported cell).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..core.cells import CellId
from ..core.types import PlanningConfig
from .messages import EPS_T, CommandSpec, command_cell_at
from .regions import command_visits
from .vehicle import Vehicle


def predict(tr: Vehicle, now_s: float, config: PlanningConfig, anywhere: bool = False
            ) -> tuple[int | None, CellId] | None:
    """(path index, cell) of an AGV at ``now_s`` whose last state is older: under the
    command protocol it follows its commands (each new one goes on from where the one
    before put it), and stops at the last one's expiry. None when its state does not
    show it following the command then in force, or when the last command does not go
    on from that one (then it stands where it was seen). ``anywhere``: also when the
    cell is not ahead on its task path (index None)."""
    cmd = tr.command
    if (cmd is None or not cmd.waypoints or (tr.followed is None and not tr.idle_seen)
            or tr.chain_broken):
        return None
    then = tr.chain if tr.chain is not None else tr.followed
    for k, c in enumerate(tr.commands):
        ok, then = chain_step(tr, then, c, tr.commands[k + 1:])
        if not ok:
            return None
    c_now = command_cell_at(cmd, now_s)
    if c_now is None or c_now == tr.cell:
        return None
    if tr.path is not None:
        for k in range(1, 2 * (config.horizon_steps + 1) + int(
                (now_s - tr.stamp_s) / config.dt_s)):
            if tr.cell_at(tr.index + k) == c_now:
                return tr.index + k, c_now
    return (None, c_now) if anywhere else None


def chain_step(tr: Vehicle, then: CommandSpec | None, c: CommandSpec,
               later: Sequence[CommandSpec]) -> tuple[bool, CommandSpec | None]:
    """One step along the chain of commands since ``tr``'s newest state, from ``then``
    (the chain's last command; None: it stood where it was seen) to ``c`` (``later``:
    the commands sent after ``c``): (False, None) when ``c`` does not go on from where
    ``then`` put the AGV, else (True, the chain's last command). A command that began
    at or before that state, or was replaced before it began, is passed over."""
    # (with no command in force at its state, every command sent since counts; those
    # already known then all begin after it)
    since = tr.followed.waypoints[0].stamp_s if tr.followed is not None else -math.inf
    t0 = c.waypoints[0].stamp_s if c.waypoints else -math.inf
    if (c is then or t0 <= since + EPS_T
            or any((d.waypoints[0].stamp_s if d.waypoints else -math.inf) <= t0 + EPS_T
                   for d in later)):
        return True, then
    was = command_cell_at(then, t0) if then is not None else tr.cell
    return (True, c) if was == c.waypoints[0].cell else (False, None)


def fold(tr: Vehicle, c: CommandSpec, later: Sequence[CommandSpec]) -> None:
    """``c`` leaves ``tr``'s command history: take it into the chain (bug A of the soak:
    with only the history, a silent AGV five commands on was planned back at its last
    reported cell, where it no longer was)."""
    if tr.chain_broken or (tr.followed is None and not tr.idle_seen):
        return
    ok, then = chain_step(tr, tr.chain if tr.chain is not None else tr.followed,
                                c, later)
    if not ok:
        tr.chain, tr.chain_broken, tr.chain_cells = None, True, {}
    elif then is c:  # followed until the next command began: its trail
        tr.chain = c
        for cell, t in command_visits(c, later, math.inf):
            tr.chain_cells[cell] = max(t, tr.chain_cells.get(cell, -math.inf))
