"""Messages to and from the plain values of the node logic (the only place that knows both)."""

from __future__ import annotations

import math

from agv_fleet_msgs.msg import (
    AgvState,
    PlannerStatus,
    RouteCommand,
    Task,
    TaskStatus,
    TimedWaypoint,
)
from builtin_interfaces.msg import Duration, Time

from ..control.messages import CommandSpec, StateReport, TaskSpec, WaypointSpec
from .cdr import split_s
from .mock_vehicle import AgvStateSpec


def time_to_s(t) -> float:
    """builtin_interfaces/Time or Duration → seconds."""
    return float(t.sec) + float(t.nanosec) * 1e-9


def s_to_time(s: float) -> Time:
    sec, ns = split_s(s)
    return Time(sec=sec, nanosec=ns)


def s_to_duration(s: float) -> Duration:
    sec, ns = split_s(s)
    return Duration(sec=sec, nanosec=ns)


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def state_report_from_msg(msg: AgvState) -> StateReport:
    q = msg.pose.orientation
    return StateReport(msg.agv_id, time_to_s(msg.header.stamp), float(msg.pose.position.x),
                       float(msg.pose.position.y), float(msg.speed_mps), int(msg.status),
                       (float(q.x), float(q.y), float(q.z), float(q.w)), msg.task_id)


def agv_state_msg(s: AgvStateSpec, frame_id: str = "map") -> AgvState:
    m = AgvState()
    m.header.stamp = s_to_time(s.stamp_s)
    m.header.frame_id = frame_id
    m.agv_id = s.agv_id
    m.pose.position.x, m.pose.position.y = float(s.x), float(s.y)
    q = yaw_to_quaternion(s.yaw)
    m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = q
    m.edge_from, m.edge_to, m.edge_offset_m = s.edge_from, s.edge_to, float(s.edge_offset_m)
    m.cell = int(s.cell)
    m.speed_mps = float(s.speed_mps)
    m.status = int(s.status)
    m.task_id = s.task_id
    return m


def command_msg(c: CommandSpec) -> RouteCommand:
    m = RouteCommand()
    m.header.stamp = s_to_time(c.stamp_s)
    m.header.frame_id = c.frame_id
    m.agv_id = c.agv_id
    m.plan_id = int(c.plan_id)
    wps = []
    for w in c.waypoints:
        tw = TimedWaypoint()
        tw.stamp = s_to_time(w.stamp_s)
        tw.position.x, tw.position.y = float(w.x), float(w.y)
        tw.cell = int(w.cell)
        wps.append(tw)
    m.waypoints = wps
    m.valid_for = s_to_duration(c.valid_for_s)
    m.hold = bool(c.hold)
    return m


def command_spec_from_msg(m: RouteCommand) -> CommandSpec:
    wps = tuple(WaypointSpec(time_to_s(w.stamp), float(w.position.x), float(w.position.y),
                             int(w.cell)) for w in m.waypoints)
    return CommandSpec(m.agv_id, int(m.plan_id), time_to_s(m.header.stamp), wps,
                       time_to_s(m.valid_for), bool(m.hold), m.header.frame_id)


def task_msg(t: TaskSpec, stamp_s: float = 0.0) -> Task:
    m = Task()
    m.header.stamp = s_to_time(stamp_s)
    m.task_id, m.agv_id = t.task_id, t.agv_id
    m.stations = list(t.stations)
    m.loop, m.route = bool(t.loop), t.route
    return m


def task_spec_from_msg(m: Task) -> TaskSpec:
    return TaskSpec(m.task_id, m.agv_id, tuple(m.stations), bool(m.loop), m.route)


def task_status_msg(ev, spec: TaskSpec | None = None) -> TaskStatus:
    """A :class:`~agv_fleet_manager.control.task_board.TaskEvent` as a TaskStatus, with the
    task as accepted (``spec``; None: a rejected task, not kept)."""
    m = TaskStatus()
    m.header.stamp = s_to_time(ev.stamp_s)
    m.task_id, m.state, m.agv_id, m.reason = ev.task_id, str(ev.state), ev.agv_id, ev.reason
    if spec is not None:
        m.stations, m.loop, m.route = list(spec.stations), bool(spec.loop), spec.route
    return m


def status_msg(*, stamp_s: float, cycle: int, backend: str, solve_time_s: float,
               objective: float, feasible: bool, fallback: str, working_rate: float,
               agv_count: int, stale_agvs, message: str, inputs=(),
               cycle_instant_s: float = 0.0) -> PlannerStatus:
    """``inputs``: (AGV, newest state stamp or None, task id) per AGV, see
    :class:`~agv_fleet_manager.control.tracking.SnapshotResult`."""
    m = PlannerStatus()
    m.header.stamp = s_to_time(stamp_s)
    m.header.frame_id = ""
    m.cycle = int(cycle)
    m.backend = backend
    m.solve_time_s = float(solve_time_s)
    m.objective = float(objective)
    m.feasible = bool(feasible)
    m.fallback = fallback
    m.working_rate = float(working_rate)
    m.agv_count = int(agv_count)
    m.stale_agvs = list(stale_agvs)
    m.message = message
    m.cycle_instant_s = float(cycle_instant_s)
    m.input_agvs = [a for a, _, _ in inputs]
    m.input_state_stamps_s = [-1.0 if t is None else float(t) for _, t, _ in inputs]
    m.input_task_ids = [k for _, _, k in inputs]
    return m
