"""The faults of an emulated AGV (:mod:`agv_fleet_manager.sim.emulator`): the standing ones
(:class:`Faults`), checked changes to them (:func:`update_faults`) and the uncontrolled
motion of an AGV that does not follow its commands (:class:`FreeMover`)."""

from __future__ import annotations

import math
import weakref
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace

from ..core.cells import CellGraph, CellId

IGNORE_MODES = ("", "last", "stand", "move")
ACTIONS = ("jump", "share_id")


@dataclass(frozen=True)
class Faults:
    """The standing faults of one AGV (all off by default): what each does is in
    :mod:`agv_fleet_manager.sim.emulator`."""

    drop: float = 0.0
    delay_s: float = 0.0
    future_s: float = 0.0
    freeze: bool = False
    bad_pose: tuple[float, float] | None = None
    ignore_commands: str = ""
    too_fast: float = 0.0
    off_route: bool = False
    breakdown: bool = False

    @property
    def uncontrolled(self) -> bool:
        """It drives by itself (a :class:`FreeMover`), not by its commands."""
        return self.ignore_commands in ("stand", "move") or bool(self.too_fast) or \
            self.off_route or self.breakdown


def _pose(v, what: str, finite: bool = True) -> tuple[float, float]:
    if isinstance(v, str) or not isinstance(v, Sequence) or len(v) != 2 or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v) or (
            finite and not all(math.isfinite(x) for x in v)):
        raise ValueError(f"{what} = {v!r} must be " + ("a pose [x, y] in m, finite, or "
                                                       "'random'" if finite else
                                                       "a pose [x, y] in m (NaN allowed)"))
    return float(v[0]), float(v[1])


def check_number(v, what: str, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
        raise ValueError(f"{what} = {v!r} must be a number in [{lo}, {hi}]")
    return float(v)


def _flag(v, what: str) -> bool:
    if not isinstance(v, bool):
        raise ValueError(f"{what} = {v!r} must be true or false")
    return v


def update_faults(current: Faults, changes: Mapping, agv_id: str = "?"
                  ) -> tuple[Faults, dict]:
    """``current`` with ``changes`` (fault name -> value) applied, and the actions among
    them (``jump``: ``'random'`` or ``(x, y)``; ``share_id``: the same, or None to remove).

    Raises:
        ValueError: an unknown name or a bad value (named, with what it must be).
    """
    known = [f.name for f in fields(Faults)]
    new, actions = {}, {}
    for k, v in changes.items():
        what = f"fault {k!r} of AGV {agv_id}"
        if k in ACTIONS:
            if v is None or v is False:
                if k == "jump":
                    raise ValueError(f"{what} = {v!r}: give [x, y] or 'random'")
                actions[k] = None
            else:
                actions[k] = "random" if v == "random" else _pose(v, what)
        elif k == "drop":
            new[k] = check_number(v, what, 0.0, 1.0)
        elif k in ("delay_s", "future_s"):
            new[k] = check_number(v, what, 0.0, 3600.0)
        elif k == "too_fast":
            new[k] = 0.0 if v in (0, False) else check_number(
                v, what + " (a speed factor)", 1.01, 20.0)
        elif k in ("freeze", "off_route", "breakdown"):
            new[k] = _flag(v, what)
        elif k == "bad_pose":
            new[k] = None if v is None else _pose(v, what, finite=False)
        elif k == "ignore_commands":
            v = {True: "last", False: ""}.get(v, v) if isinstance(v, bool) else v
            if v not in IGNORE_MODES:
                raise ValueError(f"{what} = {v!r}: use one of {list(IGNORE_MODES)} "
                                 "(or true: 'last')")
            new[k] = v
        else:
            raise ValueError(f"unknown fault {k!r} for AGV {agv_id}; known: "
                             f"{known + list(ACTIONS)}")
    return replace(current, **new), actions


_SUCC: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def successors(cells: CellGraph) -> dict[CellId, tuple[CellId, ...]]:
    """Cell -> the cells one directed move away (built once per plant)."""
    s = _SUCC.get(cells)
    if s is None:
        out: dict[CellId, list[CellId]] = {}
        for a, b in sorted(cells.directed_moves):
            out.setdefault(a, []).append(b)
        s = _SUCC[cells] = {a: tuple(b) for a, b in out.items()}
    return s


class FreeMover:
    """Uncontrolled motion: cell to cell along the lanes at ``speed_mps`` (0: it stands),
    first through ``path``, then (``beyond``) at each cell the straightest next move, one
    not in ``avoid`` where there is one. ``release``: stop at the next cell reached."""

    def __init__(self, cells: CellGraph, cell: CellId, xy, yaw: float, speed_mps: float,
                 now_s: float, target: CellId | None = None, path=(), beyond: bool = True):
        self.cells, self.cell, self.target = cells, int(cell), target
        self.xy, self.yaw, self.speed_mps = (float(xy[0]), float(xy[1])), float(yaw), speed_mps
        self.t, self.path, self.beyond = now_s, deque(path), beyond
        self.avoid: frozenset[CellId] = frozenset()
        self.release = False
        self.moving = False

    def follow(self, path: Sequence[CellId]) -> None:
        self.path = deque(path)

    def _next(self) -> CellId | None:
        moves = self.cells.directed_moves
        while self.path and not self.release:
            c = self.path.popleft()
            if c != self.cell:
                if (self.cell, c) in moves:
                    return c
                self.path.clear()
        if self.release or not self.beyond:
            return None
        succ = successors(self.cells).get(self.cell, ())
        succ = [s for s in succ if s not in self.avoid] or list(succ)
        if not succ:
            return None
        x, y = self.cells.xy[self.cell]

        def turn(s):
            d = math.atan2(self.cells.xy[s, 1] - y, self.cells.xy[s, 0] - x) - self.yaw
            return abs(math.atan2(math.sin(d), math.cos(d)))

        return min(succ, key=turn)

    def update(self, now_s: float) -> None:
        left, self.t = self.speed_mps * max(0.0, now_s - self.t), max(self.t, now_s)
        self.moving = False
        while left > 1e-12:
            if self.target is None:
                self.target = self._next()
                if self.target is None:
                    return
            tx, ty = map(float, self.cells.xy[self.target])
            dx, dy = tx - self.xy[0], ty - self.xy[1]
            d = math.hypot(dx, dy)
            self.moving = True
            if d > 1e-12:
                self.yaw = math.atan2(dy, dx)
            if d <= left:
                self.xy, self.cell, self.target, left = (tx, ty), self.target, \
                    None, left - d
                if self.release:
                    return
            else:
                self.xy = (self.xy[0] + dx * left / d, self.xy[1] + dy * left / d)
                left = 0.0
