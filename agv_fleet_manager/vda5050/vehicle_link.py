"""One vehicle of the VDA 5050 master bridge: its state for the planner, its orders and
instant actions from route commands (pure; :mod:`.bridge` has the whole story)."""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

from ..control.messages import (
    EPS_T,
    STATUS_ERROR,
    STATUS_HOLDING,
    STATUS_IDLE,
    STATUS_MOVING,
    STATUS_WORKING,
    CommandSpec,
)
from ..core.cells import CellId
from .cell_nodes import CellNodes, CommandPath
from .factsheet import Factsheet, parse_factsheet, plant_conflicts
from .orders import OrderBuilder, instant_actions_message
from .protocol import ProtocolVersion
from .state import VehicleState, parse_connection, parse_state
from .station_actions import StationQueue
from .vehicle import ERROR_TYPES

__all__ = ["BridgeSettings", "BridgeState", "VehicleLink"]

_STOP_LEVELS = ("FATAL", "CRITICAL")  # the vehicle cannot go on with its order
_NOT_REFUSALS = ("NO_ORDER_TO_CANCEL", "INVALID_INSTANT_ACTION")
_MAX_INSTANT_IDS = 200
_MAX_RESENDS = 3


@dataclass(frozen=True)
class BridgeSettings:
    """What every link shares. ``serials``: AGV id -> serialNumber; None: found from the
    vehicles' messages (serialNumber = AGV id; ``manufacturer`` '' takes any).
    ``footprints``: AGV id -> (length_m, width_m) of its body in the plant file (checked
    against its factsheet); ``station_type``, ``load_type``: the pick and drop parameters
    ('' : left out); ``request_factsheet``: send ``factsheetRequest`` when a vehicle comes
    online."""

    version: ProtocolVersion
    manufacturer: str
    agv_ids: tuple[str, ...]
    serials: Mapping[str, str] | None
    speed_mps: float
    interface: str | None = None
    period_s: float = 3.0
    stale_after_s: float = 1.0
    resend_after_s: float = 1.0
    allowed_deviation_m: float | None = 0.3
    footprints: Mapping[str, tuple[float, float]] | None = None
    station_type: str = "floor"
    load_type: str = "EPAL"
    request_factsheet: bool = True


@dataclass(frozen=True)
class BridgeState:
    """An AGV's state for the planner (AgvState as plain values: m, rad, m/s)."""

    agv_id: str
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    status: int
    cell: CellId
    edge_from: str
    edge_to: str
    edge_offset_m: float
    obstacle: str  # why it is STATUS_ERROR ('' when it is not)
    task_id: str = ""  # its active task, as the planner's task status said


class VehicleLink:
    """One vehicle (see the module doc); ``events`` collects (level, text) for the log."""

    def __init__(self, agv_id: str, manufacturer: str, serial: str, nodes: CellNodes,
                 settings: BridgeSettings, events: list,
                 stations: StationQueue | None = None) -> None:
        self.agv_id, self.manufacturer, self.serial = agv_id, manufacturer, serial
        self.nodes, self.s, self.events = nodes, settings, events
        self.version = settings.version
        self.builder = OrderBuilder(self.version, manufacturer, serial,
                                    allowed_deviation_m=settings.allowed_deviation_m)
        self.connection: str | None = None
        self.state: VehicleState | None = None
        self.heard_s = -float("inf")
        self.pose: tuple[float, float, float] | None = None
        self.speed = 0.0
        self._pose_s = -float("inf")
        self.plan_key: tuple[float, int] | None = None
        self.sent_s: float | None = None  # oldest order message not yet confirmed
        self._resent_s = -float("inf")
        self.pending: dict[str, list] = {}  # actionId -> [kind, action, sent_s, resends]
        self._instant_ids: deque[str] = deque(maxlen=_MAX_INSTANT_IDS)
        self._made = 0  # instant actions made here
        self.hold_pause = False  # paused by us for an emergency hold
        self.resume_at: float | None = None
        self.operator = False
        self.refused = ""  # the vehicle refused our order (why)
        self.lost = ""  # why its newest state gave no position
        self.stations = stations if stations is not None else StationQueue(agv_id, events)
        self.factsheet: Factsheet | None = None
        self._factsheet_due = settings.request_factsheet  # send factsheetRequest when heard

    def _log(self, level: str, text: str) -> None:
        self.events.append((level, f"{self.agv_id} ({self.manufacturer}/{self.serial}): {text}"))

    # --- inbound ----------------------------------------------------------------------------

    def on_state(self, message: Mapping, now_s: float) -> None:
        """Take a ``state`` message. Raises Vda5050ValidationError / ValueError (refused,
        nothing changed)."""
        st = parse_state(message, self.version, frozenset(self._instant_ids))
        if (st.manufacturer, st.serial_number) != (self.manufacturer, self.serial):
            raise ValueError(f"state from {st.manufacturer}/{st.serial_number} on the topic of "
                             f"{self.manufacturer}/{self.serial}")
        if self.state is not None and st.timestamp < self.state.timestamp:
            return  # older than the newest one (a reordered or replayed message)
        self._take_pose(st, now_s)
        self.state, self.heard_s = st, now_s
        self._confirm(st)
        self.stations.on_state(st)

    def on_connection(self, message: Mapping) -> None:
        c = parse_connection(message, self.version)
        if (c.manufacturer, c.serial_number) != (self.manufacturer, self.serial):
            raise ValueError(f"connection of {c.manufacturer}/{c.serial_number} on the topic "
                             f"of {self.manufacturer}/{self.serial}")
        if c.state != self.connection:
            self._log("info" if c.state == "ONLINE" else "warning", f"connection {c.state}")
            if c.state == "ONLINE":
                self._factsheet_due = self.s.request_factsheet
        self.connection = c.state

    def on_factsheet(self, message: Mapping) -> None:
        """Take a ``factsheet``: keep it, log it and where it contradicts the plant.
        Raises Vda5050ValidationError / ValueError (refused, nothing changed)."""
        f = parse_factsheet(message, self.version)
        if (f.manufacturer, f.serial_number) != (self.manufacturer, self.serial):
            raise ValueError(f"factsheet of {f.manufacturer}/{f.serial_number} on the topic "
                             f"of {self.manufacturer}/{self.serial}")
        if f == self.factsheet:
            return  # the same again (retained, or resent)
        self.factsheet = f
        self._log("info", f"factsheet: {f.summary()}")
        body = (self.s.footprints or {}).get(self.agv_id, (None, None))
        for why in plant_conflicts(f, self.s.speed_mps, *body):
            self._log("warning", why)

    def _take_pose(self, st: VehicleState, now_s: float) -> None:
        p, pose = st.position, None
        if p is not None and p.localized and p.map_id == self.nodes.map_id:
            pose = (p.x_m, p.y_m, p.theta_rad)
        elif self.nodes.cell(st.last_node_id) is not None:
            x, y = self.nodes.xy(self.nodes.cell(st.last_node_id))
            pose = (x, y, self.pose[2] if self.pose else 0.0)
        if pose is not None and self.pose is not None and st.driving \
                and now_s - self._pose_s > EPS_T:
            d = ((pose[0] - self.pose[0]) ** 2 + (pose[1] - self.pose[1]) ** 2) ** 0.5
            self.speed = min(d / (now_s - self._pose_s), 2.0 * self.s.speed_mps)
        elif not st.driving:
            self.speed = 0.0
        if pose is not None:
            self.pose, self._pose_s = pose, now_s
        self.lost = "" if pose is not None else (
            f"its newest state has no position on map {self.nodes.map_id!r} (not localised, "
            f"and lastNodeId {st.last_node_id!r} is not a node of the plant)")

    def _confirm(self, st: VehicleState) -> None:
        b = self.builder
        if self.sent_s is not None and st.order_id == b.order_id \
                and st.order_update_id >= b.order_update_id:
            self.sent_s = None
        for action_id in list(self.pending):
            a = st.action(action_id)
            if a is not None and a.status in ("FINISHED", "FAILED"):
                kind = self.pending.pop(action_id)[0]
                if a.status == "FAILED":
                    self._log("warning", f"instant action {kind} ({action_id}) FAILED"
                              + (f": {a.result}" if a.result else ""))
        why = ""
        for e in st.errors:
            if e.error_type in self._refusal_types() and e.reference("topic") in (None, "order") \
                    and e.reference("orderId") in (None, b.order_id):
                why = f"{e.error_type}: {e.description}" if e.description else e.error_type
                break
        if why and why != self.refused:
            self._log("warning", f"refused our order {b.order_id}: {why}")
        self.refused = why

    def _refusal_types(self) -> set[str]:
        return {t[self.version.name] for k, t in ERROR_TYPES.items()
                if k not in _NOT_REFUSALS and t[self.version.name] is not None}

    # --- what the planner sees --------------------------------------------------------------

    def obstacle(self, now_s: float) -> str:
        """Why the planner must treat this AGV as a fixed obstacle ('' when it need not)."""
        why = self._unable(now_s)
        if why:
            return why
        if self.refused:
            return f"it refused our order: {self.refused}"
        if self.sent_s is not None and now_s - self.sent_s > 2 * self.s.resend_after_s:
            return (f"order {self.builder.order_id} update {self.builder.order_update_id} not "
                    f"confirmed for {now_s - self.sent_s:.1f} s")
        return ""

    def _unable(self, now_s: float) -> str:
        """Why it cannot take an order now ('' when it can)."""
        st = self.state
        if self.connection in ("CONNECTION_BROKEN", "OFFLINE"):
            return f"connection {self.connection} (VDA 5050 connection topic)"
        if st is None or self.pose is None:
            return "no state with a position yet"
        if now_s - self.heard_s > self.s.stale_after_s:
            return f"no state for {now_s - self.heard_s:.1f} s (> {self.s.stale_after_s} s)"
        if self.lost:
            return self.lost
        if st.operating_mode != "AUTOMATIC":
            return f"operating mode {st.operating_mode}, not AUTOMATIC"
        fatal = [e for e in st.errors if e.level in _STOP_LEVELS]
        if fatal:
            return f"{fatal[0].level} error {fatal[0].error_type}: {fatal[0].description}"
        if self.operator:
            return "operator stop"
        if st.paused and not self.hold_pause:
            return "paused on the vehicle"
        return ""

    def report(self, now_s: float, at_s: float | None = None) -> BridgeState | None:
        """The AGV's state now, its position at ``at_s`` (default now; see :meth:`_at`);
        None while its position is unknown."""
        if self.pose is None:
            return None
        x, y, yaw = self._at(now_s if at_s is None else at_s)
        why = self.obstacle(now_s)
        st = self.state
        cell, _ = self.nodes.cells.nearest_cell(x, y)
        if why:
            status = STATUS_ERROR
        elif self.stations.working(st, self.nodes.node_id(cell)):
            status = STATUS_WORKING  # a pick or drop: it stands at its station
        elif st.driving:
            status = STATUS_MOVING
        else:
            status = STATUS_HOLDING if st.node_states or st.paused else STATUS_IDLE
        moving = st.driving and status != STATUS_WORKING
        return BridgeState(self.agv_id, x, y, yaw, self.speed if moving else 0.0, status,
                           cell, *self.nodes.lane_of(cell, x, y), why, self.stations.task_id)

    def _at(self, at_s: float) -> tuple[float, float, float]:
        """The pose at ``at_s``: the newest reported one, and while it drives, moved on towards
        the next released node at the plant's speed for the time since the state's own
        timestamp (at most ``stale_after_s``, never past that node): states are published
        for common instants (the monitor checks the fleet instant by instant, the planner
        plans from one), and a report is up to a state period (plus delivery) old."""
        x, y, yaw = self.pose
        st = self.state
        if not (st.driving and not st.paused and st.position is not None and not self.lost):
            return x, y, yaw
        ahead = [n for n in st.node_states if n.released]
        target = self.nodes.cell(ahead[0].node_id) if ahead else None
        dt = min(max(0.0, at_s - st.timestamp.timestamp()), self.s.stale_after_s)
        if target is None or dt <= 0.0:
            return x, y, yaw
        tx, ty = self.nodes.xy(target)
        gap = ((tx - x) ** 2 + (ty - y) ** 2) ** 0.5
        f = 1.0 if gap <= EPS_T else min(1.0, self.s.speed_mps * dt / gap)
        return x + f * (tx - x), y + f * (ty - y), yaw

    # --- outbound ---------------------------------------------------------------------------

    def commandable(self, now_s: float) -> bool:
        return not self._unable(now_s)

    def on_command(self, cmd: CommandSpec, now_s: float) -> list[tuple[str, dict]]:
        """The messages that carry ``cmd`` (see the module doc). Raises ValueError for a
        command that cannot be carried (nothing changed)."""
        key = (cmd.stamp_s, cmd.plan_id)
        if self.plan_key is not None and key <= self.plan_key:
            return []  # not newer than the last one
        if now_s >= cmd.expires_s - EPS_T:
            raise ValueError(f"route command {cmd.plan_id} expired at {cmd.expires_s:.3f} s "
                             f"(now {now_s:.3f} s); is the planner on the same clock?")
        path = self.nodes.path(cmd, self.s.period_s, self.s.speed_mps)
        self.plan_key = key
        if not self.commandable(now_s):
            return []  # the planner holds it as an obstacle; nothing it could take now
        b = self.builder
        if b.order_id is None or b.cancelled or self.refused or (
                self.sent_s is None and self.state.order_id != b.order_id):
            return self._new_order(path, now_s)
        return self._update(path, now_s)

    def _new_order(self, path: CommandPath, now_s: float) -> list[tuple[str, dict]]:
        st, b = self.state, self.builder
        route, k, _ = self.stations.attach(self.nodes.route(path.cells))
        order = b.start(route, path.base_end,
                        dict(path.limits_mps) or None)  # first: it may refuse (no change)
        if k is not None:
            self.stations.sent(b.order_id, 2 * k)
        out = []
        if st.node_states or st.edge_states:  # it still has an order: drop that first
            params = ([{"key": "orderId", "value": st.order_id}]
                      if self.version.major >= 3 else None)
            out.append(self._instant(self._action("cancelOrder", params), "cancelOrder",
                                     now_s))
        out.append(("order", order))
        self.sent_s, self.refused = now_s, ""
        self._log("info", f"new order {b.order_id} from {self.nodes.node_id(path.cells[0])}")
        if self.hold_pause:
            out.append(self._instant(b.resume(), "stopPause", now_s))
            self.hold_pause, self.resume_at = False, None
        return out

    def _update(self, path: CommandPath, now_s: float) -> list[tuple[str, dict]]:
        b, st = self.builder, self.state
        d = b.decision_index
        j = path.index(self.nodes.cell(b.route.nodes[d].node_id))
        ahead = st.base_end is not None  # it still drives towards its base end
        if j is None:
            if len(path.steps) > 1:  # another way than its base: a new order
                return self._new_order(path, now_s)
            self.resume_at = None
            if ahead and not self.hold_pause:  # held short of its base end
                return [self._pause(now_s, "the plan holds it before its base end")]
            return []
        release, order = path.base_end - j, []
        tail, k, added = self.stations.attach(  # a pick or drop at the end of this leg
            self.nodes.route(path.cells[j:]), b.sent_action_ids(d),
            self.stations.recorded_index(b.order_id, d))
        shift = 1 if added else 0  # a node added after the decision point to carry it
        release += shift  # (where the vehicle is, or is about to be): released
        if release > 0:  # built first: it may refuse (then nothing has changed)
            limits = {d + i - j + shift: v for i, v in path.limits_mps.items()
                      if j <= i < path.base_end}
            order = [("order", b.reroute(tail, release, limits or None))]
            if k is not None:
                self.stations.sent(b.order_id, 2 * (d + k))
            self.sent_s = now_s if self.sent_s is None else self.sent_s
        out = []
        if not path.on_time(j):  # the plan waits before the base end: it would be early
            if (ahead or release > 0) and not self.hold_pause:
                out.append(self._pause(now_s, "the plan waits before its base end"))
            if self.hold_pause:  # go on when the plan does
                self.resume_at = path.start_s(j) if ahead else path.steps[j].arrive_s
        elif self.hold_pause:
            out.append(self._instant(b.resume(), "stopPause", now_s))
            self.hold_pause, self.resume_at = False, None
        return out + order

    def _pause(self, now_s: float, why: str) -> tuple[str, dict]:
        self.hold_pause = True
        self._log("warning", f"emergency hold: {why}; startPause")
        return self._instant(self.builder.pause(), "startPause", now_s)

    def _action(self, kind: str, parameters: list | None = None) -> dict:
        """An ``instantActions`` message of one action made here (not by the builder)."""
        self._made += 1
        action = {"actionId": f"{self.builder.prefix}-b-{self._made}", "actionType": kind,
                  "blockingType": "NONE"}
        if parameters:
            action["actionParameters"] = parameters
        return instant_actions_message(self.builder.headers, [action])

    def _instant(self, message: dict, kind: str, now_s: float) -> tuple[str, dict]:
        for a in message["actions"]:
            self._instant_ids.append(a["actionId"])
            self.pending[a["actionId"]] = [kind, a, now_s, 0]
        return "instantActions", message

    def set_operator_stop(self, on: bool, now_s: float) -> list[tuple[str, dict]]:
        """Operator stop on: ``startPause``, an obstacle until off. Off: it stays paused
        until a plan lets it go on from where it stands (as after an emergency hold)."""
        if on == self.operator:
            return []
        self.operator = on
        self._log("warning" if on else "info", f"operator stop {'on' if on else 'off'}")
        if not on:
            self.hold_pause, self.resume_at = True, None
            return []
        return [self._instant(self.builder.pause(), "startPause", now_s)]

    def tick(self, now_s: float) -> list[tuple[str, dict]]:
        """Timed work: a scheduled resume, the factsheet request, and resending what was not
        confirmed."""
        out = []
        if self._factsheet_due and self.connection not in ("CONNECTION_BROKEN", "OFFLINE") \
                and (self.connection == "ONLINE" or self.state is not None):
            self._factsheet_due = False
            out.append(self._instant(self._action("factsheetRequest"), "factsheetRequest",
                                     now_s))
        if self.hold_pause and self.resume_at is not None and now_s >= self.resume_at - EPS_T:
            out.append(self._instant(self.builder.resume(), "stopPause", now_s))
            self.hold_pause, self.resume_at = False, None
        if not self.commandable(now_s):
            return out
        wait = self.s.resend_after_s
        if self.sent_s is not None and now_s - self.sent_s > wait \
                and now_s - self._resent_s > wait and self.heard_s > self.sent_s + EPS_T:
            self._resent_s = now_s
            self._log("warning", f"order {self.builder.order_id} update "
                      f"{self.builder.order_update_id} not in its state after {wait} s: resent")
            out.append(("order", self.builder.resend()))
        for action_id, p in list(self.pending.items()):
            if now_s - p[2] <= wait:
                continue
            if p[3] >= _MAX_RESENDS:
                self._log("warning", f"instant action {p[0]} ({action_id}) never confirmed")
                del self.pending[action_id]
                continue
            p[2], p[3] = now_s, p[3] + 1
            out.append(("instantActions", instant_actions_message(self.builder.headers, [p[1]])))
        return out
