"""A simulated AGV that follows timed routes on the plant graph (the ``mock_agv`` node's logic).

Motion model: a command's waypoint k says "be at cell c_k at stamp t_k". Between t_k and
t_(k+1) the AGV moves in a straight line from c_k to c_(k+1) (one cell of v·dt, i.e. the
plant's speed). It only ever moves between consecutive waypoints of a command it accepted,
so it never drives through a cell that no command gave it. It checks every command before
accepting it: its own id, newer than the last one, not expired, moves one cell along a lane
per step at most at its speed, and a position "now" that is where the AGV is (or the cell it
is heading to). A refused command stops the AGV (status ERROR) and says why.

When a command expires (``stamp + valid_for`` passed: the planner is gone) the AGV stops where
it is, between cells if need be, and waits for a new command.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

from ..control.messages import (
    EPS_T,
    IN_CELL_SHARE,
    STATUS_ERROR,
    STATUS_HOLDING,
    STATUS_IDLE,
    STATUS_MOVING,
    CommandSpec,
    WaypointSpec,
)
from ..core.cells import CellGraph, CellId


@dataclass(frozen=True)
class AgvStateSpec:
    """An AgvState as plain values (m, s, rad, m/s)."""

    agv_id: str
    stamp_s: float
    x: float
    y: float
    yaw: float
    speed_mps: float
    status: int
    cell: CellId
    edge_from: str = ""
    edge_to: str = ""
    edge_offset_m: float = 0.0
    task_id: str = ""


_TABLES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _tables(cells: CellGraph) -> tuple[dict, dict, dict]:
    """Per plant (built once, shared by every AGV on it): the lane and offset of each
    cell-to-cell move, the lane of each cell inside a lane, and the first move out of each
    cell (for the initial heading)."""
    t = _TABLES.get(cells)
    if t is None:
        of_move: dict[tuple[CellId, CellId], tuple[str, str, float]] = {}
        of_cell: dict[CellId, tuple[str, str, float]] = {}
        L = cells.cell_length_m
        for (a, b), seq in cells.lane_cells.items():
            for i, (c1, c2) in enumerate(zip(seq, seq[1:])):
                of_move[(c1, c2)] = (a, b, i * L)
                if 0 < i:
                    of_cell.setdefault(c1, (a, b, i * L))
        first: dict[CellId, CellId] = {}
        for c1, c2 in sorted(cells.directed_moves):
            first.setdefault(c1, c2)
        t = _TABLES[cells] = (of_move, of_cell, first)
    return t


class MockAgv:
    """One simulated vehicle.

    Args:
        agv_id: its id.
        cells: the discretised plant (lanes, directions, cell positions).
        start_cell: where it stands at start.
        speed_mps: top speed; a command asking for more is refused.
    """

    def __init__(self, agv_id: str, cells: CellGraph, start_cell: CellId, speed_mps: float):
        self.agv_id = agv_id
        self.cells = cells
        self.speed_mps = float(speed_mps)
        self.cell: CellId = int(start_cell)  # the cell it last reached
        self.target: CellId | None = None  # the cell it is driving to, if between cells
        self.xy = tuple(float(v) for v in cells.xy[self.cell])
        self.yaw = self._initial_yaw()
        self.speed = 0.0
        self.cmd: CommandSpec | None = None
        self.k = 0  # index of the waypoint it last reached in cmd
        self.last_key: tuple[float, int] | None = None  # (stamp, plan_id) of the newest seen
        self.status = STATUS_IDLE
        self.event = ""  # the last notable thing that happened, for the log
        self.moves: list[tuple[CellId, CellId]] = []  # every cell-to-cell move, in order
        self.late_accepts = 0  # commands accepted while between cells (plan came late)

    def _initial_yaw(self) -> float:
        c2 = _tables(self.cells)[2].get(self.cell)
        if c2 is None:
            return 0.0
        (x1, y1), (x2, y2) = self.cells.xy[self.cell], self.cells.xy[c2]
        return math.atan2(y2 - y1, x2 - x1)

    @property
    def _lane_of_move(self) -> dict:
        return _tables(self.cells)[0]

    @property
    def _lane_of_cell(self) -> dict:
        return _tables(self.cells)[1]

    # -- commands -------------------------------------------------------------------------

    def on_command(self, cmd: CommandSpec, now_s: float) -> tuple[bool, str]:
        """Accept or refuse ``cmd`` at time ``now_s``; returns (accepted, why not).

        Older or duplicate commands are ignored (not an error). A refusal for any other
        reason stops the AGV with status ERROR.
        """
        if cmd.agv_id != self.agv_id:
            return False, f"command for {cmd.agv_id!r} ignored by {self.agv_id!r}"
        key = (cmd.stamp_s, cmd.plan_id)
        if self.last_key is not None and key <= self.last_key:
            return False, f"plan {cmd.plan_id} is not newer than plan {self.last_key[1]}"
        self.last_key = key
        self.update(now_s)  # be where we are now before switching
        why = self._check(cmd, now_s)
        if why:
            self._stop(STATUS_ERROR, f"refused plan {cmd.plan_id}: {why}; stopped")
            return False, why
        wps = cmd.waypoints
        if not wps:  # hold: stay here until it expires
            wps = (WaypointSpec(now_s, self.xy[0], self.xy[1], self.cell),)
            cmd = CommandSpec(cmd.agv_id, cmd.plan_id, cmd.stamp_s, wps, cmd.valid_for_s,
                              True, cmd.frame_id)
        j = self._index_at(wps, now_s)
        self.cmd, self.k = cmd, j
        self.event = f"plan {cmd.plan_id} accepted"
        if wps[j].cell != self.cell:  # it was on its way to that cell: it is there now
            self.moves.append((self.cell, wps[j].cell))
            self.cell = wps[j].cell
            self.xy = tuple(float(v) for v in self.cells.xy[self.cell])
            self.late_accepts += 1
            self.event = (f"plan {cmd.plan_id} accepted late: it puts the AGV at cell "
                          f"{self.cell}, which it was driving to")
        self.target = None
        return True, ""

    @staticmethod
    def _index_at(wps, t: float) -> int:
        j = 0
        for i, w in enumerate(wps):
            if w.stamp_s <= t + EPS_T:
                j = i
        return j

    def _check(self, cmd: CommandSpec, now_s: float) -> str:
        """Why ``cmd`` cannot be followed from here ('' if it can)."""
        if now_s >= cmd.expires_s - EPS_T:
            return (f"it expired at {cmd.expires_s:.3f} s, before it arrived (now "
                    f"{now_s:.3f} s); is the planner's clock the same as ours?")
        wps = cmd.waypoints
        if not wps:
            return "" if cmd.hold else "no waypoints and hold is false"
        xy = self.cells.xy
        in_cell = IN_CELL_SHARE * self.cells.cell_length_m
        for k, w in enumerate(wps):
            if not 0 <= w.cell < self.cells.num_cells:
                return f"waypoint {k}: cell {w.cell} is not on this plant"
            # "position (in cell)" (TimedWaypoint.msg): the cell's centre, or a place in
            # it (a hold where a vehicle that stopped between two centres stands)
            if math.hypot(w.x - xy[w.cell, 0], w.y - xy[w.cell, 1]) > in_cell:
                return (f"waypoint {k}: position ({w.x:.2f}, {w.y:.2f}) is not in cell "
                        f"{w.cell} at ({xy[w.cell, 0]:.2f}, {xy[w.cell, 1]:.2f})")
        for k, (a, b) in enumerate(zip(wps, wps[1:])):
            dt = b.stamp_s - a.stamp_s
            if dt <= 0:
                return f"waypoint stamps {k} and {k + 1} are not increasing"
            if a.cell == b.cell:
                continue
            if (a.cell, b.cell) not in self.cells.directed_moves:
                return (f"waypoints {k}->{k + 1}: cell {a.cell} -> {b.cell} is not one cell "
                        "along a lane in its direction")
            dist = math.hypot(*(xy[b.cell] - xy[a.cell]))
            if dist > self.speed_mps * dt * (1 + 1e-6) + 1e-9:
                return (f"waypoints {k}->{k + 1}: {dist:.2f} m in {dt:.2f} s exceeds the "
                        f"speed limit {self.speed_mps} m/s")
        here = wps[self._index_at(wps, now_s)].cell
        if now_s < wps[0].stamp_s - EPS_T:
            here = wps[0].cell
        allowed = {self.cell} | ({self.target} if self.target is not None else set())
        if here not in allowed:
            return (f"it puts the AGV at cell {here} at {now_s:.3f} s but the AGV is at cell "
                    f"{self.cell}" + (f" heading to {self.target}" if self.target is not None
                                      else ""))
        return ""

    def _stop(self, status: int, event: str) -> None:
        self.cmd = None
        self.speed = 0.0
        self.status = status
        self.event = event

    # -- motion ---------------------------------------------------------------------------

    def update(self, now_s: float) -> AgvStateSpec:
        """Move along the command up to ``now_s`` (or its expiry) and report the state."""
        self.advance(now_s)
        return self.state(now_s)

    def advance(self, now_s: float) -> None:
        """Move along the command up to ``now_s`` (or its expiry): ``xy`` and ``yaw`` are
        where it is then."""
        cmd = self.cmd
        if cmd is None:
            return
        t = min(now_s, cmd.expires_s)
        wps = cmd.waypoints
        while self.k + 1 < len(wps) and wps[self.k + 1].stamp_s <= t + EPS_T:
            a, b = wps[self.k].cell, wps[self.k + 1].cell
            if a != b:
                self.moves.append((a, b))
            self.k += 1
            self.cell = b
        a = wps[self.k]
        nxt = wps[self.k + 1] if self.k + 1 < len(wps) else None
        # between the waypoints' own positions (the cells' centres, or a place in the
        # cell where a hold keeps it: never a jump back to the centre)
        if a.cell == self.cell:
            x0, y0 = a.x, a.y
        else:
            x0, y0 = (float(v) for v in self.cells.xy[self.cell])
        if nxt is not None and nxt.cell != a.cell and t >= a.stamp_s - EPS_T:
            x1, y1 = nxt.x, nxt.y
            f = min(1.0, max(0.0, (t - a.stamp_s) / (nxt.stamp_s - a.stamp_s)))
            self.xy = (float(x0 + f * (x1 - x0)), float(y0 + f * (y1 - y0)))
            self.target = nxt.cell
            self.yaw = math.atan2(y1 - y0, x1 - x0)
            self.speed = math.hypot(x1 - x0, y1 - y0) / (nxt.stamp_s - a.stamp_s)
            self.status = STATUS_MOVING
        else:
            self.xy = (float(x0), float(y0))
            self.target = None
            self.speed = 0.0
            self.status = STATUS_HOLDING
        if now_s >= cmd.expires_s - EPS_T:
            self._stop(STATUS_HOLDING, f"plan {cmd.plan_id} expired at "
                       f"{cmd.expires_s:.3f} s (no newer plan: planner lost?); stopped")

    def state(self, now_s: float) -> AgvStateSpec:
        edge = ("", "", 0.0)
        if self.target is not None:
            a, b, off = self._lane_of_move[(self.cell, self.target)]
            p0 = self.cells.xy[self.cell]
            edge = (a, b, off + math.hypot(self.xy[0] - p0[0], self.xy[1] - p0[1]))
        elif self.cell in self._lane_of_cell:
            edge = self._lane_of_cell[self.cell]
        speed = self.speed if self.cmd is not None else 0.0
        return AgvStateSpec(self.agv_id, now_s, self.xy[0], self.xy[1], self.yaw, speed,
                            self.status, self.cell, *edge)
