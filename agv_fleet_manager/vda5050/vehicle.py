"""A mock VDA 5050 vehicle: the logic, pure and stepped by time (no MQTT, no clock of its own).

:class:`MockVehicle` takes ``order`` and ``instantActions`` messages
(:meth:`~MockVehicle.receive`), moves when told (:meth:`~MockVehicle.step` by ``dt_s``) and
writes ``state`` and ``connection`` messages. :mod:`.mqtt` runs it on a broker
(``python -m agv_fleet_manager.vda5050.mock_vehicle``).

What it does, per the standard (3.0 section numbers; 2.1 in brackets):

- Driving: straight lines between node positions at ``speed_mps`` (or an edge's speed limit if
  lower), only over released nodes and edges; it stops at the end of the base (the decision
  point) and goes on when an order update releases more (§6.1.2 [§6.6.2]). The first node of
  an order counts as traversed on acceptance and is not in ``nodeStates``; reaching a node
  removes it and the edge before it from ``nodeStates``/``edgeStates`` and sets ``lastNodeId``
  and ``lastNodeSequenceId`` (§6.6.2 [§6.10.2]).
- Actions (:mod:`.vehicle_actions`, its base class): node actions ``pick`` and ``drop``
  ('WAITING', 'INITIALIZING', 'RUNNING' for ``pick_s`` / ``drop_s``, 'FINISHED'; they load
  and unload, and hold the vehicle while they run), the instant actions ``cancelOrder``,
  ``startPause``/``stopPause``, ``stateRequest``, ``factsheetRequest`` (its factsheet from its
  parameters) and in 3.0 ``clearInstantActions``.
- Order rejection, §6.1.4 [§6.6.4], checked in the order of Figure 8; a refused order changes
  nothing but ``errors``, where its error stays until an order is accepted. The error types:

  =================================  ===============================  ===================
  case                               3.0                              2.1
  =================================  ===============================  ===================
  malformed (schema, header, graph)  VALIDATION_FAILURE (§6.1.4.1)    validationError
  action it cannot perform           INVALID_ORDER_ACTION (§6.1.4.3)  orderError (§6.6.4.2)
  not in an automatic mode           MOBILE_ROBOT_NOT_AVAILABLE       orderError
  node on a map it does not have     UNKNOWN_MAP_ID (§6.1.4.10)       orderError
  node it cannot reach               NO_ROUTE_TO_TARGET (§6.1.4.8)    noRouteError
  lower orderUpdateId                OUTDATED_ORDER_UPDATE            orderUpdateError
                                     (§6.1.4.4)                       (§6.6.4.3)
  update after cancelOrder           ORDER_UPDATE_FOLLOWING_CANCEL    orderUpdateError
  same orderUpdateId, same content   ignored (§6.1.4.5)               ignored (§6.6.4.3)
  same orderUpdateId, other content  SAME_ORDER_UPDATE_ID             ignored
  new orderId while not idle         OTHER_ORDER_ACTIVE (§6.1.4.6)    orderUpdateError
  new orderId, orderUpdateId not 0   VALIDATION_FAILURE               (accepted)
  start node out of deviation range  START_NODE_OUT_OF_RANGE          noRouteError
                                     (§6.1.4.7)
  update not at the decision point   VALIDATION_FAILURE               orderUpdateError
  =================================  ===============================  ===================

  The 2.1 text names only validationError, orderError, orderUpdateError and noOrderToCancel;
  where it names none (its Figure 8 is a picture, not in our copy) the table follows the
  common 2.x implementations: noRouteError for a start out of range, orderUpdateError for an
  order that does not fit the current one. The 3.0 text names no type for an update that is
  not stitched at the decision point nor for a new order with orderUpdateId > 0:
  VALIDATION_FAILURE, with the reason in ``errorDescription``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from .protocol import (
    Headers,
    ProtocolVersion,
    Vda5050ValidationError,
    protocol_version,
    validate,
)
from .vehicle_actions import DONE as _DONE
from .vehicle_actions import VehicleAction, VehicleActions

__all__ = ["ERROR_TYPES", "MockVehicle", "Outcome"]

EPS = 1e-9

#: rejection case (3.0 error type, or our name) -> error type per version name; None: ignore
ERROR_TYPES: dict[str, dict[str, str | None]] = {
    "VALIDATION_FAILURE": {"3.0": "VALIDATION_FAILURE", "2.1": "validationError"},
    "INVALID_ORDER_ACTION": {"3.0": "INVALID_ORDER_ACTION", "2.1": "orderError"},
    "MOBILE_ROBOT_NOT_AVAILABLE": {"3.0": "MOBILE_ROBOT_NOT_AVAILABLE", "2.1": "orderError"},
    "UNKNOWN_MAP_ID": {"3.0": "UNKNOWN_MAP_ID", "2.1": "orderError"},
    "NO_ROUTE_TO_TARGET": {"3.0": "NO_ROUTE_TO_TARGET", "2.1": "noRouteError"},
    "OUTDATED_ORDER_UPDATE": {"3.0": "OUTDATED_ORDER_UPDATE", "2.1": "orderUpdateError"},
    "ORDER_UPDATE_FOLLOWING_CANCEL": {"3.0": "ORDER_UPDATE_FOLLOWING_CANCEL",
                                      "2.1": "orderUpdateError"},
    "SAME_ORDER_UPDATE_ID": {"3.0": "SAME_ORDER_UPDATE_ID", "2.1": None},
    "OTHER_ORDER_ACTIVE": {"3.0": "OTHER_ORDER_ACTIVE", "2.1": "orderUpdateError"},
    "NEW_ORDER_NOT_AT_UPDATE_0": {"3.0": "VALIDATION_FAILURE", "2.1": None},
    "START_NODE_OUT_OF_RANGE": {"3.0": "START_NODE_OUT_OF_RANGE", "2.1": "noRouteError"},
    "NOT_AT_DECISION_POINT": {"3.0": "VALIDATION_FAILURE", "2.1": "orderUpdateError"},
    "NO_ORDER_TO_CANCEL": {"3.0": "NO_ORDER_TO_CANCEL", "2.1": "noOrderToCancel"},
    "INVALID_INSTANT_ACTION": {"3.0": "INVALID_INSTANT_ACTION", "2.1": None},
}
_ORDER_MODES = ("AUTOMATIC", "SEMIAUTOMATIC", "INTERVENED")  # §6.1.4.9: modes taking orders


@dataclass(frozen=True)
class Outcome:
    """What became of one received message: ``accepted``; ``ignored`` (a resent order);
    else refused with ``case`` (a key of :data:`ERROR_TYPES`), ``error_type`` (the version's
    name, as in ``state.errors``) and ``reason``."""

    accepted: bool
    ignored: bool = False
    case: str | None = None
    error_type: str | None = None
    reason: str = ""


@dataclass
class _Node:
    node_id: str
    seq: int
    released: bool
    x: float | None
    y: float | None
    map_id: str | None
    deviation: Any  # None, a radius (2.1) or {a, b, theta} (3.0)
    actions: list[str]


@dataclass
class _Edge:
    edge_id: str
    seq: int
    released: bool
    max_speed: float | None


class MockVehicle(VehicleActions):
    """One mock vehicle (see the module doc).

    Args:
        version: "2.1" or "3.0".
        x_m, y_m, theta_rad, map_id: where it starts.
        speed_mps: driving speed (an edge's limit can lower it).
        action_duration_s: how long a pick or a drop takes, unless ``pick_s`` / ``drop_s``
            say otherwise.
        length_m, width_m: its body (for the factsheet); series: its factsheet's seriesName;
            state_period_s: its longest time between states (the factsheet says so).
        tolerance_m: how close to a node it must be for the node to count as reached when the
            node gives no (or a zero) ``allowedDeviationXY``.
        maps: the map ids it knows (default: ``map_id`` only).
        last_node_id: the node it stands on at start ("" for none).
        clock: the header clock (aware datetimes), for tests.
    """

    def __init__(self, version: str | ProtocolVersion, manufacturer: str, serial_number: str,
                 *, x_m: float = 0.0, y_m: float = 0.0, theta_rad: float = 0.0,
                 map_id: str = "map", speed_mps: float = 1.0, action_duration_s: float = 2.0,
                 tolerance_m: float = 0.1, maps: tuple[str, ...] | None = None,
                 last_node_id: str = "", clock: Callable[[], datetime] | None = None,
                 pick_s: float | None = None, drop_s: float | None = None,
                 length_m: float = 1.0, width_m: float = 0.6, series: str = "mock",
                 state_period_s: float = 1.0) -> None:
        self.version = protocol_version(version)
        self.headers = Headers(self.version, manufacturer, serial_number, clock)
        for name, value in (("x_m", x_m), ("y_m", y_m), ("theta_rad", theta_rad)):
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} = {value!r} is not a finite number")
        pick_s = action_duration_s if pick_s is None else pick_s
        drop_s = action_duration_s if drop_s is None else drop_s
        for name, value in (("speed_mps", speed_mps), ("action_duration_s", action_duration_s),
                            ("tolerance_m", tolerance_m), ("pick_s", pick_s),
                            ("drop_s", drop_s), ("length_m", length_m), ("width_m", width_m),
                            ("state_period_s", state_period_s)):
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} = {value!r}; give a positive number")
        self.x, self.y, self.theta = float(x_m), float(y_m), float(theta_rad)
        self.map_id = map_id
        self.maps = tuple(maps) if maps is not None else (map_id,)
        self.speed_mps = float(speed_mps)
        self.pick_s, self.drop_s = float(pick_s), float(drop_s)
        self.length_m, self.width_m = float(length_m), float(width_m)
        self.series, self.state_period_s = series, float(state_period_s)
        self.tolerance_m = float(tolerance_m)
        self.operating_mode = "AUTOMATIC"
        self.order_id = ""
        self.order_update_id = 0
        self.last_node_id = last_node_id
        self.last_node_sequence_id = 0
        self.driving = False
        self.paused = False
        self.cancelled = False
        self.load: dict[str, str] | None = None  # the load it carries (loadId, loadType)
        self._nodes: list[_Node] = []  # ahead, in order (nodeStates)
        self._edges: list[_Edge] = []  # ahead (edgeStates)
        self._decision: tuple[str, int] | None = None  # last base node (nodeId, sequenceId)
        self._order_body: dict | None = None  # the last accepted order without its header
        self._actions: dict[str, VehicleAction] = {}  # actionStates (2.1: instant ones too)
        self._instant: dict[str, VehicleAction] = {}  # 3.0 instantActionStates
        self._queue: list[str] = []  # triggered order actions, run one at a time
        self._errors: list[tuple[str, dict]] = []  # (clears on: "order" | "instant", error)

    # --- what it is doing -----------------------------------------------------------------

    @property
    def manufacturer(self) -> str:
        return self.headers.manufacturer

    @property
    def serial_number(self) -> str:
        return self.headers.serial_number

    @property
    def idle(self) -> bool:
        """No nodes or edges ahead and every order action done (§6.6.8)."""
        return not self._nodes and not self._edges and all(
            a.status in _DONE for a in self._actions.values() if not a.instant)

    def error_types(self) -> tuple[str, ...]:
        return tuple(e["errorType"] for _, e in self._errors)

    def set_operating_mode(self, mode: str) -> None:
        """Switch the operating mode (MANUAL, SERVICE, ... clear the order, §6.6.6)."""
        if mode not in self.version.operating_modes:
            raise ValueError(f"operating mode {mode!r} is not one of VDA 5050 "
                             f"{self.version.name}'s {self.version.operating_modes}")
        self.operating_mode = mode
        if mode not in _ORDER_MODES:
            self._clear_order()

    # --- inbound --------------------------------------------------------------------------

    def receive(self, subtopic: str, message: Mapping[str, Any] | bytes | str) -> Outcome:
        """Take one ``order`` or ``instantActions`` message (parsed, or its raw payload)."""
        if isinstance(message, (bytes, bytearray, str)):
            try:
                message = json.loads(message)
            except ValueError as e:
                return self._refuse("VALIDATION_FAILURE", {}, subtopic,
                                    f"payload is not JSON ({e})")
        if subtopic == "order":
            return self.receive_order(message)
        if subtopic == "instantActions":
            return self.receive_instant_actions(message)
        raise ValueError(f"a vehicle receives order and instantActions, not {subtopic!r}")

    def receive_order(self, message: Mapping[str, Any]) -> Outcome:
        """Accept, ignore or refuse an order (the module doc has the cases)."""
        v = self.version
        try:
            validate(message, "order", v)
        except Vda5050ValidationError as e:
            return self._refuse("VALIDATION_FAILURE", message, "order", str(e), e.field)
        if (message["manufacturer"], message["serialNumber"]) != (self.manufacturer,
                                                                  self.serial_number):
            return self._refuse("VALIDATION_FAILURE", message, "order",
                                f"order for {message['manufacturer']}/"
                                f"{message['serialNumber']}, not this vehicle "
                                f"({self.manufacturer}/{self.serial_number})")
        if self.operating_mode not in _ORDER_MODES:
            return self._refuse("MOBILE_ROBOT_NOT_AVAILABLE", message, "order",
                                f"operating mode {self.operating_mode} takes no orders")
        bad = self._unsupported_action(message)
        if bad:
            return self._refuse("INVALID_ORDER_ACTION", message, "order", bad[1],
                                action_id=bad[0])
        for i, n in enumerate(message["nodes"]):
            pos = n.get("nodePosition")
            if pos is None:
                if i > 0 or n["nodeId"] != self.last_node_id:
                    return self._refuse("NO_ROUTE_TO_TARGET", message, "order",
                                        f"nodes[{i}] ({n['nodeId']}) has no nodePosition; "
                                        "this vehicle drives to node positions")
            elif pos["mapId"] not in self.maps:
                return self._refuse("UNKNOWN_MAP_ID", message, "order",
                                    f"nodes[{i}] is on map {pos['mapId']!r}; this vehicle "
                                    f"has {list(self.maps)}")
            elif pos["mapId"] != self.map_id:
                return self._refuse("NO_ROUTE_TO_TARGET", message, "order",
                                    f"nodes[{i}] is on map {pos['mapId']!r}, the vehicle on "
                                    f"{self.map_id!r} (no lifts here)")
        order_id, update_id = message["orderId"], message["orderUpdateId"]
        if order_id != self.order_id:
            if not self.idle:
                return self._refuse("OTHER_ORDER_ACTIVE", message, "order",
                                    f"order {self.order_id} is still active; wait until it is "
                                    "done, update it, or cancel it first")
            if update_id != 0 and v.major >= 3:
                return self._refuse("NEW_ORDER_NOT_AT_UPDATE_0", message, "order",
                                    f"new order {order_id} with orderUpdateId {update_id}; a "
                                    "new order starts at 0")
            first = message["nodes"][0]
            if not self._reaches(first):
                return self._refuse("START_NODE_OUT_OF_RANGE", message, "order",
                                    f"the first node {first['nodeId']} is out of range of the "
                                    f"vehicle at ({self.x:.3f}, {self.y:.3f}) on "
                                    f"{self.map_id}")
            self._accept_new(message)
            return Outcome(True)
        if update_id < self.order_update_id:
            return self._refuse("OUTDATED_ORDER_UPDATE", message, "order",
                                f"orderUpdateId {update_id} < {self.order_update_id}, the one "
                                "the vehicle holds")
        if self.cancelled and v.major >= 3:
            return self._refuse("ORDER_UPDATE_FOLLOWING_CANCEL", message, "order",
                                f"order {order_id} was cancelled; send a new order")
        if update_id == self.order_update_id:
            if _body(message) == self._order_body or v.major < 3:
                return Outcome(False, ignored=True, reason="already has this order update")
            return self._refuse("SAME_ORDER_UPDATE_ID", message, "order",
                                f"orderUpdateId {update_id} again, with other content")
        if self.cancelled:
            return self._refuse("ORDER_UPDATE_FOLLOWING_CANCEL", message, "order",
                                f"order {order_id} was cancelled; send a new order")
        first = message["nodes"][0]
        if self._decision != (first["nodeId"], first["sequenceId"]):
            at = self._decision or ("", 0)
            return self._refuse("NOT_AT_DECISION_POINT", message, "order",
                                f"the update starts at {first['nodeId']} (sequenceId "
                                f"{first['sequenceId']}), not at the decision point {at[0]} "
                                f"(sequenceId {at[1]})")
        self._accept_update(message)
        return Outcome(True)

    def receive_instant_actions(self, message: Mapping[str, Any]) -> Outcome:
        """Run the instant actions (the module doc says which)."""
        try:
            validate(message, "instantActions", self.version)
        except Vda5050ValidationError as e:
            return self._refuse("VALIDATION_FAILURE", message, "instantActions", str(e),
                                e.field)
        if (message["manufacturer"], message["serialNumber"]) != (self.manufacturer,
                                                                  self.serial_number):
            return self._refuse("VALIDATION_FAILURE", message, "instantActions",
                                f"instant actions for {message['manufacturer']}/"
                                f"{message['serialNumber']}, not this vehicle")
        for a in message["actions"]:
            self._instant_action(a)
        return Outcome(True)

    # --- time -----------------------------------------------------------------------------

    def step(self, dt_s: float) -> None:
        """Let ``dt_s`` seconds pass: run actions, drive."""
        if not isinstance(dt_s, (int, float)) or not math.isfinite(dt_s) or dt_s < 0:
            raise ValueError(f"dt_s = {dt_s!r}; give a time step >= 0 in s")
        t = float(dt_s)
        moved = False
        for _ in range(2 * (len(self._nodes) + len(self._queue)) + 4):
            if t <= EPS or self.paused:
                break
            if self._blocked():
                t = self._work(t, until_unblocked=True)
                continue
            used, reached = self._drive(t)
            self._work(used)  # actions that allow driving ran meanwhile
            moved = moved or used > 0
            t -= used
            if reached is None:
                self._work(t)
                break
            self._traverse(reached)  # its actions start now
        self.driving = (moved and not self.paused and not self._blocked()
                        and self._target() is not None)

    # --- outbound -------------------------------------------------------------------------

    def state_message(self) -> dict:
        """The next ``state`` message (validated)."""
        v = self.version
        message = {
            **self.headers.next("state"),
            "orderId": self.order_id,
            "orderUpdateId": self.order_update_id,
            "lastNodeId": self.last_node_id,
            "lastNodeSequenceId": self.last_node_sequence_id,
            "nodeStates": [{"nodeId": n.node_id, "sequenceId": n.seq, "released": n.released}
                           for n in self._nodes],
            "edgeStates": [{"edgeId": e.edge_id, "sequenceId": e.seq, "released": e.released}
                           for e in self._edges],
            v.position_field: {"x": self.x, "y": self.y, "theta": _wrap(self.theta),
                               "mapId": self.map_id, v.position_valid_field: True},
            "driving": self.driving,
            "paused": self.paused,
            "loads": [] if self.load is None else [dict(self.load)],
            "actionStates": [self._action_state(a) for a in self._actions.values()],
            v.power_field: {v.charge_field: 100.0, "charging": False},
            "operatingMode": self.operating_mode,
            "errors": [dict(e) for _, e in self._errors],
            "safetyState": {v.estop_field: "NONE", "fieldViolation": False},
        }
        if v.instant_actions_apart:
            message["instantActionStates"] = [self._action_state(a)
                                              for a in self._instant.values()]
        validate(message, "state", v)
        return message

    def connection_message(self, state: str = "ONLINE") -> dict:
        """The next ``connection`` message; ``state`` ONLINE, OFFLINE or CONNECTION_BROKEN
        (the last will)."""
        message = {**self.headers.next("connection"),
                   "connectionState": self.version.connection_wire(state)}
        validate(message, "connection", self.version)
        return message

    def event_key(self) -> tuple:
        """Changes when something happens that the standard publishes a state for (§6.6):
        order or update, a node reached, driving, paused, action states, errors, mode."""
        return (self.order_id, self.order_update_id, self.last_node_id,
                self.last_node_sequence_id, len(self._nodes), len(self._edges), self.driving,
                self.paused, self.operating_mode,
                None if self.load is None else tuple(sorted(self.load.items())),
                tuple(a.status for a in self._actions.values()),
                tuple(a.status for a in self._instant.values()), self.error_types())

    # --- inside: orders -------------------------------------------------------------------

    def _refuse(self, case: str, message: Mapping[str, Any], subtopic: str, reason: str,
                field_name: str = "", action_id: str | None = None) -> Outcome:
        error_type = ERROR_TYPES[case][self.version.name]
        if error_type is None:
            return Outcome(False, ignored=True, case=case, reason=reason)
        refs = [{"referenceKey": "topic", "referenceValue": subtopic}]
        for key in ("headerId", "orderId", "orderUpdateId"):
            if isinstance(message, Mapping) and isinstance(message.get(key), (str, int)) \
                    and not isinstance(message.get(key), bool):
                refs.append({"referenceKey": key, "referenceValue": str(message[key])})
        if field_name:
            refs.append({"referenceKey": "field", "referenceValue": field_name})
        if action_id is not None:
            refs.append({"referenceKey": "actionId", "referenceValue": action_id})
        error = {"errorType": error_type, "errorLevel": "WARNING",
                 "errorDescription": reason, "errorReferences": refs}
        clears = "instant" if case == "INVALID_INSTANT_ACTION" else "order"
        self._errors = [(c, e) for c, e in self._errors if e["errorType"] != error_type]
        self._errors.append((clears, error))
        return Outcome(False, case=case, error_type=error_type, reason=reason)

    def _reaches(self, node: Mapping[str, Any]) -> bool:
        """Whether the vehicle stands on ``node`` or within its deviation range (§6.1.1)."""
        pos = node.get("nodePosition")
        if pos is None:
            return node["nodeId"] == self.last_node_id
        if pos["mapId"] != self.map_id:
            return False
        dx, dy = pos["x"] - self.x, pos["y"] - self.y
        dev = pos.get("allowedDeviationXY")
        tol = self.tolerance_m
        if isinstance(dev, Mapping):  # 3.0: an ellipse, a along its rotated x axis
            a, b = max(dev["a"], tol), max(dev["b"], tol)
            c, s = math.cos(dev["theta"]), math.sin(dev["theta"])
            u, w = dx * c + dy * s, -dx * s + dy * c
            return (u / a) ** 2 + (w / b) ** 2 <= 1.0 + EPS
        radius = max(float(dev), tol) if dev is not None else tol
        return math.hypot(dx, dy) <= radius + EPS

    def _nodes_of(self, message, skip_first: bool) -> list[_Node]:
        out = []
        for n in message["nodes"][1 if skip_first else 0:]:
            pos = n.get("nodePosition") or {}
            out.append(_Node(n["nodeId"], n["sequenceId"], n["released"], pos.get("x"),
                             pos.get("y"), pos.get("mapId"), pos.get("allowedDeviationXY"),
                             [a["actionId"] for a in n["actions"]]))
            for a in n["actions"]:
                self._actions[a["actionId"]] = self._order_action(a)
        return out

    def _edges_of(self, message) -> list[_Edge]:
        return [_Edge(e["edgeId"], e["sequenceId"], e["released"],
                      e.get(self.version.edge_max_speed)) for e in message["edges"]]

    def _set_decision(self, message) -> None:
        base = [n for n in message["nodes"] if n["released"]]
        self._decision = (base[-1]["nodeId"], base[-1]["sequenceId"])

    def _accept_new(self, message) -> None:
        if self.version.instant_actions_apart:
            self._actions = {}
        else:  # 2.1 keeps running instant actions only
            self._actions = {k: a for k, a in self._actions.items()
                             if a.instant and a.status not in _DONE}
        self._queue = []
        nodes = self._nodes_of(message, skip_first=False)
        self._edges = self._edges_of(message)
        self.order_id = message["orderId"]
        self.order_update_id = message["orderUpdateId"]
        self.cancelled = False
        self._order_body = _body(message)
        self._set_decision(message)
        self._errors = [(c, e) for c, e in self._errors if c != "order"]
        first, self._nodes = nodes[0], nodes[1:]
        self._traverse(first)

    def _accept_update(self, message) -> None:
        dropped = [n for n in self._nodes if not n.released]
        for n in dropped:  # the old horizon and its actions go (§6.6.9.1)
            for action_id in n.actions:
                self._actions.pop(action_id, None)
        self._nodes = [n for n in self._nodes if n.released]
        self._edges = [e for e in self._edges if e.released]
        self._nodes += self._nodes_of(message, skip_first=True)
        self._edges += self._edges_of(message)
        self.order_update_id = message["orderUpdateId"]
        self._order_body = _body(message)
        self._set_decision(message)
        self._errors = [(c, e) for c, e in self._errors if c != "order"]

    def _clear_order(self) -> None:
        """Drop nodes, edges and order actions (cancelOrder, a manual mode); §6.6.7."""
        for a in self._actions.values():
            if not a.instant and a.status not in _DONE:
                a.status = "FAILED"
        self._queue = []
        self._nodes, self._edges = [], []
        self.driving = False

    # --- inside: motion and actions -------------------------------------------------------

    def _target(self) -> tuple[_Node, _Edge] | None:
        """The next node and the edge to it, if both are released."""
        if not self._nodes or not self._edges:
            return None
        n, e = self._nodes[0], self._edges[0]
        if not (n.released and e.released) or e.seq != n.seq - 1:
            return None
        return n, e

    def _drive(self, t: float) -> tuple[float, _Node | None]:
        """Drive up to ``t`` s towards the next node: (time used, the node if it got there)."""
        target = self._target()
        if target is None:
            return 0.0, None
        n, e = target
        speed = self.speed_mps if e.max_speed is None else min(self.speed_mps, e.max_speed)
        if speed <= EPS:
            return 0.0, None
        dx, dy = n.x - self.x, n.y - self.y
        dist = math.hypot(dx, dy)
        if dist > EPS:
            self.theta = math.atan2(dy, dx)
        if dist <= speed * t + EPS:
            self.x, self.y = n.x, n.y
            return dist / speed, n
        f = speed * t / dist
        self.x += dx * f
        self.y += dy * f
        return t, None

    def _traverse(self, n: _Node) -> None:
        if self._nodes and self._nodes[0] is n:
            self._nodes.pop(0)
            self._edges.pop(0)
        self.last_node_id, self.last_node_sequence_id = n.node_id, n.seq
        self._queue += [k for k in n.actions if k in self._actions]


def _body(message: Mapping[str, Any]) -> dict:
    """An order without its header fields (what "the same content" compares, §6.1.4.5)."""
    return {k: v for k, v in message.items() if k not in ("headerId", "timestamp")}


def _wrap(theta: float) -> float:
    return math.atan2(math.sin(theta), math.cos(theta))
