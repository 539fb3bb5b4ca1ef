"""Pick and drop at stations: a transport task's VDA 5050 node actions (pure).

A station-to-station task (agv_fleet_msgs/TaskStatus with two or more ``stations`` and
``loop`` false) is picked up at its first station and dropped at its last. While such a task
is ``active`` on an AGV, its :class:`StationQueue` holds the actions still to do, in order:
``pick`` at the first station's node, then ``drop`` at the last one's. The queue is cleared
when the task is done, failed or cancelled, goes back to the queue, or another task becomes
active on that AGV.

Orders (:meth:`StationQueue.attach`): the planner drives such a task one station at a time,
each route command ending at the station where the AGV must stop. When an order (or order
update) for the AGV ends at the node of the next pending action, the action goes on that
node: actionType ``pick`` / ``drop``, blockingType 'HARD' (the vehicle stands still and does
nothing else meanwhile), actionId ``<task_id>-pick`` / ``<task_id>-drop`` (the same in every
order update, so the vehicle knows it already has it) and the predefined parameters of the
standard (§6.2.3.1 in 3.0, §6.8.1 in 2.1) this fleet manager knows: ``stationName`` (the
plant's station), ``stationType`` and ``loadType`` (configured; 2.1 requires both for a pick,
3.0 makes them optional). Once attached, it
stays on the same node of the order in later updates. When the node is the decision point
of an update (the vehicle is there or on its way, and the node went out without the action),
the update adds a second node at the same place that carries it (§6.1.2, Figure 7 in 3.0).

The vehicle's state (:meth:`StationQueue.on_state`): the action FINISHED is done (popped);
FAILED ends the task's station actions (a drop without the load makes no sense), with the
vehicle's reason logged and kept in :attr:`StationQueue.failure` for the diagnostics.
:meth:`StationQueue.working` says when the AGV is to be reported ``STATUS_WORKING`` (the
planner then waits before the next leg): while it runs a pick or drop, and from the moment it
stands at the node of the next pending action until that action is FINISHED or FAILED.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from .orders import NodeAction, Route
from .state import VehicleState

__all__ = ["DROP", "LEAVING_STATES", "PICK", "TASK_STATES", "StationAction", "StationQueue",
           "TaskStatusSpec", "station_actions"]

PICK, DROP = "pick", "drop"
TASK_STATES = ("accepted", "rejected", "assigned", "active", "done", "failed", "cancelled")
#: task states in which the task is no longer on its AGV
LEAVING_STATES = ("accepted", "rejected", "done", "failed", "cancelled")
_BUSY = ("INITIALIZING", "RUNNING", "PAUSED", "RETRIABLE")
_DONE = ("FINISHED", "FAILED")
_REMEMBERED = 200  # finished action ids kept (a task re-activated does not pick twice)


@dataclass(frozen=True)
class TaskStatusSpec:
    """A TaskStatus message as plain values (see agv_fleet_msgs/msg/TaskStatus.msg)."""

    task_id: str
    state: str
    agv_id: str = ""
    stations: tuple[str, ...] = ()
    loop: bool = False
    route: str = ""
    reason: str = ""

    @property
    def station_to_station(self) -> bool:
        return len(self.stations) >= 2 and not self.loop and not self.route


@dataclass
class StationAction:
    """One pick or drop still to do. ``order_id`` / ``sequence_id``: the order and the node
    (its sequenceId) it was last sent on (None: not sent yet)."""

    task_id: str
    kind: str  # PICK | DROP
    station: str
    node_id: str
    parameters: tuple[tuple[str, Any], ...] = ()
    order_id: str | None = None
    sequence_id: int | None = None

    @property
    def action_id(self) -> str:
        return f"{self.task_id}-{self.kind}"

    def node_action(self) -> NodeAction:
        return NodeAction(self.kind, "HARD", self.parameters, self.action_id)

    def __str__(self) -> str:
        return f"{self.kind} at station {self.station} (node {self.node_id}, task {self.task_id})"


def station_actions(spec: TaskStatusSpec, stations: Mapping[str, str], station_type: str = "",
                    load_type: str = "") -> tuple[StationAction, ...]:
    """The pick and the drop of a station-to-station task; () for any other task.

    Args:
        stations: the plant's station name -> VDA 5050 node id.
        station_type, load_type: the ``stationType`` and ``loadType`` parameters ('' : left
            out).

    Raises:
        ValueError: a station the plant does not have (the message names it).
    """
    if not spec.station_to_station:
        return ()
    out = []
    for kind, name in ((PICK, spec.stations[0]), (DROP, spec.stations[-1])):
        if name not in stations:
            raise ValueError(f"task {spec.task_id}: station {name!r} is not a station of the "
                             f"plant ({sorted(stations)[:10]}); no {kind} is sent")
        params: list[tuple[str, Any]] = [("stationName", name)]
        if station_type:
            params.append(("stationType", station_type))
        if load_type:
            params.append(("loadType", load_type))
        out.append(StationAction(spec.task_id, kind, name, stations[name], tuple(params)))
    return tuple(out)


class StationQueue:
    """One AGV's pending station actions (see the module doc); ``events`` collects
    (level, text) for the log."""

    def __init__(self, agv_id: str, events: list) -> None:
        self.agv_id, self.events = agv_id, events
        self.task_id = ""  # its active task ('' : none known)
        self.pending: list[StationAction] = []
        self.failure = ""  # why its task's last station action failed ('' : none did)
        self._finished: deque[str] = deque(maxlen=_REMEMBERED)

    def _log(self, level: str, text: str) -> None:
        self.events.append((level, f"{self.agv_id}: {text}"))

    @property
    def next(self) -> StationAction | None:
        return self.pending[0] if self.pending else None

    def set_task(self, task_id: str, actions: tuple[StationAction, ...]) -> None:
        """Task ``task_id`` is active on this AGV now (its station actions, maybe none)."""
        if task_id == self.task_id:
            return
        if self.pending:
            self._log("info", f"task {task_id} replaces task {self.task_id}: "
                      f"{', '.join(str(a) for a in self.pending)} dropped")
        self.task_id, self.failure = task_id, ""
        self.pending = [a for a in actions if a.action_id not in self._finished]

    def clear(self, why: str) -> None:
        if self.pending:
            self._log("info", f"{', '.join(str(a) for a in self.pending)} dropped: {why}")
        self.task_id, self.pending, self.failure = "", [], ""

    # --- orders ---------------------------------------------------------------------------

    def recorded_index(self, order_id: str | None, first: int) -> int | None:
        """Where the next action went last time, as an index into a route whose first node
        is node ``first`` of order ``order_id`` (None: not on that order)."""
        a = self.next
        if a is None or a.order_id is None or a.order_id != order_id or order_id is None:
            return None
        k = a.sequence_id // 2 - first
        return k if k >= 0 else None

    def attach(self, route: Route, first_action_ids: tuple[str, ...] | None = None,
               recorded: int | None = None) -> tuple[Route, int | None, bool]:
        """``route`` with the next action on its node (see the module doc).

        Args:
            first_action_ids: for an order update, the actions its first node (the decision
                point, resent unchanged) already carries; None for a new order.
            recorded: :meth:`recorded_index` for this route.

        Returns:
            (route, index of the node that carries the action or None, whether a node was
            added after the first one to carry it).
        """
        a = self.next
        if a is None:
            return route, None, False
        nodes = route.nodes
        k = recorded if recorded is not None and recorded < len(nodes) \
            and nodes[recorded].node_id == a.node_id else None
        if k is None:
            if nodes[-1].node_id != a.node_id:
                return route, None, False
            k = len(nodes) - 1
        if k == 0 and first_action_ids is not None:
            if a.action_id in first_action_ids:
                return route, 0, False
            extra = replace(nodes[0], actions=(a.node_action(),))
            return Route((nodes[0], extra, *nodes[1:])), 1, True
        if any(x.action_id == a.action_id for x in nodes[k].actions):
            return route, k, False
        node = replace(nodes[k], actions=(*nodes[k].actions, a.node_action()))
        return Route((*nodes[:k], node, *nodes[k + 1:])), k, False

    def sent(self, order_id: str, sequence_id: int) -> None:
        """The next action went out on node ``sequence_id`` of order ``order_id``."""
        a = self.next
        if a is not None:
            a.order_id, a.sequence_id = order_id, sequence_id

    # --- the vehicle's state --------------------------------------------------------------

    def on_state(self, st: VehicleState) -> None:
        """Pop the next action when its state says FINISHED; FAILED ends them all."""
        a = self.next
        if a is None or a.order_id is None or st.order_id != a.order_id:
            return
        s = st.action(a.action_id)
        if s is None or s.status not in _DONE:
            return
        self._finished.append(a.action_id)
        if s.status == "FINISHED":
            self.pending.pop(0)
            self._log("info", f"{a} FINISHED")
            return
        rest = [str(x) for x in self.pending[1:]]
        self.failure = f"{a} FAILED" + (f": {s.result}" if s.result else "")
        self._log("warning", self.failure + (f"; {', '.join(rest)} not sent" if rest else ""))
        self.pending = []

    def working(self, st: VehicleState, at_node: str | None = None) -> bool:
        """Whether to report the AGV as STATUS_WORKING (see the module doc).

        Args:
            at_node: the node id of the cell the bridge puts the vehicle on now (its
                position is estimated between reports).
        """
        if any(x.action_type in (PICK, DROP) and x.status in _BUSY and not x.instant
               for x in st.action_states):
            return True  # busy with a pick or drop (also one of a task that ended meanwhile)
        a = self.next
        if a is None:
            return False
        mine = st.action(a.action_id) if st.order_id == a.order_id else None
        if mine is not None and mine.status in _DONE:
            return False
        base = [n for n in st.node_states if n.released]
        if not st.driving and st.last_node_id == a.node_id \
                and all(n.node_id == a.node_id for n in base):
            return True  # it stands at the station: the action runs or is about to be sent
        return (mine is not None and st.driving and bool(base) and at_node == a.node_id
                and base[-1].node_id == a.node_id and base[-1].sequence_id == a.sequence_id)
