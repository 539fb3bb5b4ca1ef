"""A vehicle's ``state`` and ``connection`` messages as small domain values (pure).

:func:`parse_state` validates a state message of either version and keeps what a master
needs: order progress (orderId, orderUpdateId, lastNodeId, lastNodeSequenceId, the remaining
nodeStates/edgeStates), the position (``agvPosition`` in 2.1, ``mobileRobotPosition`` in 3.0),
driving, paused, action states (order and instant ones, told apart), errors and the operating
mode. :func:`parse_connection` does the same for ``connection`` ('CONNECTIONBROKEN' in 2.1 and
'CONNECTION_BROKEN' in 3.0 are both :attr:`Connection.state` ``"CONNECTION_BROKEN"``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from .protocol import ProtocolVersion, parse_timestamp, protocol_version, validate

__all__ = ["ActionStateInfo", "Connection", "EdgeStateInfo", "ErrorInfo", "NodeStateInfo",
           "Position", "VehicleState", "parse_connection", "parse_state"]


@dataclass(frozen=True)
class Position:
    """Where the vehicle says it is: x, y in m and theta in rad on map ``map_id``;
    ``localized`` False means x, y, theta cannot be trusted."""

    x_m: float
    y_m: float
    theta_rad: float
    map_id: str
    localized: bool


@dataclass(frozen=True)
class NodeStateInfo:
    node_id: str
    sequence_id: int
    released: bool


@dataclass(frozen=True)
class EdgeStateInfo:
    edge_id: str
    sequence_id: int
    released: bool


@dataclass(frozen=True)
class ActionStateInfo:
    """One action's status; ``instant`` for an instant action (3.0 reports them apart; in
    2.1 they share ``actionStates`` and are told apart by the order's action ids)."""

    action_id: str
    status: str
    action_type: str = ""
    result: str = ""
    instant: bool = False


@dataclass(frozen=True)
class ErrorInfo:
    error_type: str
    level: str
    description: str = ""
    references: tuple[tuple[str, str], ...] = ()

    def reference(self, key: str) -> str | None:
        """The value of reference ``key`` (``"orderId"``, ``"actionId"``, ...), or None."""
        for k, v in self.references:
            if k == key:
                return v
        return None


@dataclass(frozen=True)
class VehicleState:
    """A parsed ``state`` message."""

    manufacturer: str
    serial_number: str
    header_id: int
    timestamp: datetime
    order_id: str
    order_update_id: int
    last_node_id: str
    last_node_sequence_id: int
    node_states: tuple[NodeStateInfo, ...]
    edge_states: tuple[EdgeStateInfo, ...]
    position: Position | None
    driving: bool
    paused: bool
    new_base_request: bool
    action_states: tuple[ActionStateInfo, ...]
    errors: tuple[ErrorInfo, ...]
    operating_mode: str

    @property
    def base_end(self) -> NodeStateInfo | None:
        """The last released node still ahead (where the vehicle will stop), or None when
        its base is done."""
        released = [n for n in self.node_states if n.released]
        return released[-1] if released else None

    @property
    def has_horizon(self) -> bool:
        return any(not n.released for n in self.node_states)

    def action(self, action_id: str) -> ActionStateInfo | None:
        for a in self.action_states:
            if a.action_id == action_id:
                return a
        return None

    def error_types(self) -> tuple[str, ...]:
        return tuple(e.error_type for e in self.errors)


@dataclass(frozen=True)
class Connection:
    """A parsed ``connection`` message; ``state`` is ONLINE, OFFLINE, CONNECTION_BROKEN or
    HIBERNATING (3.0 only)."""

    manufacturer: str
    serial_number: str
    header_id: int
    timestamp: datetime
    state: str


def _actions(items: list[Mapping[str, Any]], v: ProtocolVersion, instant: bool,
             instant_ids: frozenset[str]) -> list[ActionStateInfo]:
    return [ActionStateInfo(
        action_id=a["actionId"], status=a["actionStatus"], action_type=a.get("actionType", ""),
        result=a.get(v.action_result_field, ""),
        instant=instant or a["actionId"] in instant_ids) for a in items]


def parse_state(message: Mapping[str, Any], version: str | ProtocolVersion,
                instant_action_ids: frozenset[str] = frozenset()) -> VehicleState:
    """Validate and parse a ``state`` message.

    Args:
        instant_action_ids: for 2.1, the ids of the instant actions this master sent (2.1
            reports them among the order's actions).

    Raises:
        Vda5050ValidationError: the message is not a valid state of ``version``.
    """
    v = protocol_version(version)
    validate(message, "state", v)
    p = message.get(v.position_field)
    position = None if p is None else Position(
        float(p["x"]), float(p["y"]), float(p["theta"]), p["mapId"],
        bool(p[v.position_valid_field]))
    actions = _actions(message["actionStates"], v, False, instant_action_ids)
    if v.instant_actions_apart:
        actions += _actions(message["instantActionStates"], v, True, frozenset())
    return VehicleState(
        manufacturer=message["manufacturer"],
        serial_number=message["serialNumber"],
        header_id=message["headerId"],
        timestamp=parse_timestamp(message["timestamp"]),
        order_id=message["orderId"],
        order_update_id=message["orderUpdateId"],
        last_node_id=message["lastNodeId"],
        last_node_sequence_id=message["lastNodeSequenceId"],
        node_states=tuple(NodeStateInfo(n["nodeId"], n["sequenceId"], n["released"])
                          for n in message["nodeStates"]),
        edge_states=tuple(EdgeStateInfo(e["edgeId"], e["sequenceId"], e["released"])
                          for e in message["edgeStates"]),
        position=position,
        driving=message["driving"],
        paused=bool(message.get("paused", False)),
        new_base_request=bool(message.get("newBaseRequest", False)),
        action_states=tuple(actions),
        errors=tuple(ErrorInfo(
            e["errorType"], e["errorLevel"], e.get("errorDescription", ""),
            tuple((r["referenceKey"], r["referenceValue"])
                  for r in e.get("errorReferences", ()))) for e in message["errors"]),
        operating_mode=message["operatingMode"],
    )


def parse_connection(message: Mapping[str, Any],
                     version: str | ProtocolVersion) -> Connection:
    """Validate and parse a ``connection`` message.

    Raises:
        Vda5050ValidationError: the message is not a valid connection of ``version``.
    """
    v = protocol_version(version)
    validate(message, "connection", v)
    return Connection(message["manufacturer"], message["serialNumber"], message["headerId"],
                      parse_timestamp(message["timestamp"]),
                      v.connection_domain(message["connectionState"]))
