"""Topic names and the QoS of each topic (the table is in :mod:`agv_fleet_manager.ros`)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

TASK_TOPIC = "/tasks"
TASK_STATUS_TOPIC = "/tasks/status"
SUBMIT_TASKS_SERVICE = "/planner/submit_tasks"
CANCEL_TASK_SERVICE = "/planner/cancel_task"
STATUS_TOPIC = "/planner/status"
DIAGNOSTICS_TOPIC = "/diagnostics"
CLOCK_TOPIC = "/clock"


def state_topic(prefix: str, agv_id: str) -> str:
    return f"{prefix}/{agv_id}/state"


def command_topic(prefix: str, agv_id: str) -> str:
    return f"{prefix}/{agv_id}/route_command"


def _qos(depth: int, reliable: bool, latched: bool, keep_all: bool = False) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def state_writer_qos() -> QoSProfile:
    """AGV state writer: reliable and latched, so that best-effort readers (the planner: the
    latest pose wins) and reliable readers (lockstep clock, monitor: every sample, the latest
    on joining) both match."""
    return _qos(5, True, True)


def state_latest_reader_qos(depth: int = 5) -> QoSProfile:
    """The planner's AGV state reader: best-effort (a late pose is worthless), keep-last 5 so
    that a bad sample is not silently overwritten by the next good one before it is seen
    (``depth``: another depth, e.g. 1 for a large fleet, where the planner cannot take every
    state and the newest should win)."""
    return _qos(depth, False, False)


#: above this many AGVs the planner's state readers keep only the newest state
LARGE_FLEET = 200


def state_queue_depth(n_agvs: int, configured: int = 0) -> int:
    """The planner's state reader depth: ``configured`` when set (> 0), else 5, or 1 for a
    fleet of more than LARGE_FLEET AGVs. There the node cannot take every state (1000 AGVs
    at 1 Hz: measured with ``benchmarks/node_load.py``, the states a plan used were 5 s old
    and the fleet stood still with 5; it drove with 1): the newest must win."""
    if configured > 0:
        return int(configured)
    return 1 if n_agvs > LARGE_FLEET else 5


def state_every_reader_qos() -> QoSProfile:
    return _qos(10, True, True)


def command_qos() -> QoSProfile:
    """Route commands: reliable (a lost plan stops an AGV), volatile (an old plan is useless:
    it carries valid_for)."""
    return _qos(2, True, False)


def task_qos() -> QoSProfile:
    """Tasks: reliable, latched and keep-all (writers and readers), so that no task is lost
    however many come at once (the writer waits for the reader instead of overwriting) and
    a planner that starts (or restarts) late gets every task its publishers have sent; the
    planner answers each on :data:`TASK_STATUS_TOPIC` (a task it already knows is answered
    with its state, not queued again). A publisher keeps what it has sent for late joiners:
    for a long-lived feed of many tasks use the ``submit_tasks`` service instead."""
    return _qos(100, True, True, keep_all=True)


def task_status_qos() -> QoSProfile:
    """Task status events: reliable and keep-all (every answer and transition is delivered;
    one message per event), volatile (the service answers a submitter directly)."""
    return _qos(1000, True, False, keep_all=True)


def status_qos() -> QoSProfile:
    """Planner status: reliable, latched (late joiners see the latest)."""
    return _qos(10, True, True)


def diagnostics_qos() -> QoSProfile:
    return _qos(10, True, False)


def clock_qos() -> QoSProfile:
    """/clock per ROS convention (rclcpp ClockQoS, rclpy TimeSource): best-effort, depth 1."""
    return _qos(1, False, False)
