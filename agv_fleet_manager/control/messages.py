"""The planner's inputs and outputs as plain values (no ROS): AGV state reports, tasks, bad
input, and the timed route commands it hands out. :mod:`agv_fleet_manager.ros.convert` turns
them into messages and back."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..core.cells import CellGraph, CellId
from ..core.types import FleetSnapshot, Plan

EPS_T = 1e-6  # s: stamps closer than this are the same instant

STATUS_IDLE, STATUS_MOVING, STATUS_HOLDING, STATUS_ERROR = 0, 1, 2, 3
STATUS_WORKING = 4  # at a station, executing a station action (pick, drop): stands there


@dataclass(frozen=True)
class StateReport:
    """An AgvState, as plain values (m, s, m/s)."""

    agv_id: str
    stamp_s: float
    x: float
    y: float
    speed_mps: float = 0.0
    status: int = STATUS_IDLE
    quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    task_id: str = ""


#: a waypoint's position lies within this share of a cell's length of its cell's centre
#: (TimedWaypoint.msg: "position (in cell)"; an AGV refuses a command that breaks it)
IN_CELL_SHARE = 0.5


def yaw_of(q: tuple[float, float, float, float]) -> float:
    """The heading (rad, about z) of an orientation quaternion (x, y, z, w)."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True)
class TaskSpec:
    """A Task: visit ``stations`` in order (``loop``: forever), or follow route ``route``."""

    task_id: str
    agv_id: str
    stations: tuple[str, ...] = ()
    loop: bool = True
    route: str = ""


@dataclass(frozen=True)
class InputProblem:
    """Bad input, reported on the status topic and logged: ``detail`` has the bad value and
    the fix."""

    kind: str  # malformed | off_plant | unknown_agv | off_route | bad_task | agv_error
    agv_id: str
    detail: str

    def __str__(self) -> str:
        return f"{self.kind} {self.agv_id}: {self.detail}"


def check_state_report(r: StateReport, topic_agv: str | None = None) -> InputProblem | None:
    """A problem with ``r`` that makes it unusable, or None.

    ``topic_agv`` is the AGV whose topic the report came on (ids must match).
    """
    who = topic_agv or r.agv_id or "?"
    if not isinstance(r.agv_id, str) or not r.agv_id:
        return InputProblem("malformed", who, "empty agv_id; set AgvState.agv_id to the "
                            "AGV's id")
    if topic_agv is not None and r.agv_id != topic_agv:
        return InputProblem("malformed", who, f"state on {topic_agv!r}'s topic says agv_id "
                            f"{r.agv_id!r}; each AGV publishes on its own topic")
    for name, v in (("header.stamp", r.stamp_s), ("pose.position.x", r.x),
                    ("pose.position.y", r.y), ("speed_mps", r.speed_mps)):
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            return InputProblem("malformed", who, f"{name} = {v!r} is not a finite number; "
                                "fix the AGV's state publisher")
    if not all(math.isfinite(q) for q in r.quaternion):
        return InputProblem("malformed", who, f"orientation {r.quaternion!r} is not finite; "
                            "fix the AGV's state publisher (a unit quaternion)")
    if r.stamp_s < 0:
        return InputProblem("malformed", who, f"header.stamp = {r.stamp_s} s is negative; "
                            "stamps are times since the clock's epoch (>= 0): fix the AGV's "
                            "clock or its state publisher")
    if r.speed_mps < 0:
        return InputProblem("malformed", who, f"speed_mps = {r.speed_mps} is negative; "
                            "report the speed magnitude (>= 0)")
    if r.status not in (STATUS_IDLE, STATUS_MOVING, STATUS_HOLDING, STATUS_ERROR,
                        STATUS_WORKING):
        return InputProblem("malformed", who, f"status = {r.status} is not one of "
                            "AgvState.STATUS_* (0..4)")
    return None


@dataclass(frozen=True)
class WaypointSpec:
    stamp_s: float
    x: float
    y: float
    cell: CellId


@dataclass(frozen=True)
class CommandSpec:
    """A RouteCommand as plain values: be at ``waypoints[k]`` at its stamp; expires at
    ``stamp_s + valid_for_s``."""

    agv_id: str
    plan_id: int
    stamp_s: float
    waypoints: tuple[WaypointSpec, ...]
    valid_for_s: float
    hold: bool
    frame_id: str = "map"

    @property
    def expires_s(self) -> float:
        return self.stamp_s + self.valid_for_s


def command_cell_at(cmd: CommandSpec, t_s: float) -> CellId | None:
    """The cell an AGV following ``cmd`` has reached at ``t_s``: the last waypoint stamped at
    or before ``min(t_s, expiry)`` (it stops at expiry); None before the first waypoint."""
    t = min(t_s, cmd.expires_s)
    cell = None
    for w in cmd.waypoints:
        if w.stamp_s <= t + EPS_T:
            cell = w.cell
        else:
            break
    return cell


def command_xy_at(cmd: CommandSpec, t_s: float) -> tuple[float, float]:
    """Where ``cmd``'s timed route puts the AGV at ``t_s`` (m): between two waypoints on the
    straight line, at the first before it starts, at the last after it ends or expires."""
    t = min(t_s, cmd.expires_s)
    wps = cmd.waypoints
    k = 0
    while k + 1 < len(wps) and wps[k + 1].stamp_s <= t + EPS_T:
        k += 1
    w0 = wps[k]
    if k + 1 == len(wps):
        return w0.x, w0.y
    w1 = wps[k + 1]
    f = min(max((t - w0.stamp_s) / max(w1.stamp_s - w0.stamp_s, EPS_T), 0.0), 1.0)
    return w0.x + f * (w1.x - w0.x), w0.y + f * (w1.y - w0.y)


def build_commands(plan: Plan, plan_time_s: float, cells: CellGraph, dt_s: float,
                   valid_for_s: float, plan_id: int, frame_id: str = "map"
                   ) -> list[CommandSpec]:
    """One timed route per AGV of ``plan``: waypoint k at ``plan_time_s + k·dt_s`` is the
    plan's cell at step k; ``hold`` when the AGV does not move over the whole horizon."""
    out = []
    xy = cells.xy_list()
    for i, a in enumerate(plan.agv_ids):
        traj = list(map(int, plan.trajectories[i].tolist()))
        wps = tuple(WaypointSpec(plan_time_s + k * dt_s, xy[c][0], xy[c][1], c)
                    for k, c in enumerate(traj))
        out.append(CommandSpec(a, plan_id, plan_time_s, wps, valid_for_s,
                               all(c == traj[0] for c in traj), frame_id))
    return out


def executed_working_rate(plan: Plan, snapshot: FleetSnapshot, execute_steps: int) -> float:
    """Fraction of the AGVs with a task (active) that advance in the executed part of the
    plan (steps 0..E)."""
    active = [i for i, a in enumerate(snapshot.agvs) if a.active]
    if not active:
        return 0.0
    tr = plan.trajectories
    moved = sum(1 for i in active if (tr[i, 1:execute_steps + 1] != tr[i, :execute_steps]).any())
    return moved / len(active)


