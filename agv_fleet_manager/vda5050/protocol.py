"""The VDA 5050 protocol per version: topics, headers, field names, validation.

Pure (no MQTT, no ROS). One :class:`ProtocolVersion` per supported version (2.1 and 3.0),
chosen by name with :func:`protocol_version`; everything that differs between the two is a
field of it, read from the official schemas in ``schemas/`` (and the specification text where
the schemas are silent), 2.1 / 3.0:

- topic layout: ``uagv/v2/<manufacturer>/<serial>/<topic>`` (2.1's example interface name),
  ``vda5050/v3/...`` (3.0's); topics order, instantActions, state, visualization, connection,
  factsheet, and in 3.0 also zoneSet, responses;
- header timestamp (§6.4 / §7.2): ``YYYY-MM-DDTHH:mm:ss.ffZ`` / ``...ss.fffZ``;
- order edges: speed limit ``maxSpeed`` / ``maximumSpeed``; ``startNodeId`` and ``endNodeId``
  required / removed; node ``allowedDeviationXY`` a radius (m) / an ellipse ``{a, b, theta}``;
  instant actions' ``blockingType`` NONE, SOFT, HARD / NONE only;
- state: ``agvPosition.positionInitialized`` / ``mobileRobotPosition.localized``; instant
  actions in ``actionStates`` / in ``instantActionStates`` (required);
  ``batteryState.batteryCharge`` / ``powerSupply.stateOfCharge``; ``safetyState.eStop`` /
  ``safetyState.activeEmergencyStop``; an action's ``resultDescription`` / ``actionResult``;
  action status without / with 'PAUSED' and 'RETRIABLE'; error levels WARNING, FATAL /
  WARNING, URGENT, CRITICAL, FATAL; operating mode 'TEACHIN' / 'TEACH_IN' (3.0 adds
  'STARTUP', 'INTERVENED');
- connection: 'CONNECTIONBROKEN' / 'CONNECTION_BROKEN' (3.0 adds 'HIBERNATING').

:func:`validate` checks a message against the official schema of its topic and version, then
the header (timestamp, protocol major version) and, for an ``order``, the graph rules of
§6.1.1 (3.0) / §6.6.1 (2.1) that a schema cannot express. Any failure is a
:class:`Vda5050ValidationError` that names the field and says how to fix it; a caller refuses
the whole message (never applies part of it).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime, timezone
from functools import cache
from importlib import resources
from typing import Any

__all__ = [
    "CONNECTION_STATES",
    "VERSIONS",
    "Headers",
    "ProtocolVersion",
    "TopicParts",
    "Vda5050ValidationError",
    "check_order_graph",
    "decode",
    "encode",
    "format_timestamp",
    "parse_timestamp",
    "parse_topic",
    "protocol_version",
    "schema",
    "subscription",
    "topic",
    "validate",
]

UINT32_MAX = 2**32 - 1

#: the connection states of the standard, in the domain's spelling (3.0's)
CONNECTION_STATES = ("ONLINE", "OFFLINE", "CONNECTION_BROKEN", "HIBERNATING")


@dataclass(frozen=True)
class ProtocolVersion:
    """One version of VDA 5050: its wire names and rules (see the module's table)."""

    name: str  # "2.1" | "3.0": the parameter value that picks it
    version: str  # the header's "version" field
    major_tag: str  # the topic's majorVersion level ("v2")
    default_interface: str  # the interfaceName of the standard's examples
    schema_dir: str  # folder under schemas/
    topics: tuple[str, ...]
    timestamp_digits: int  # fraction digits of the header timestamp
    edge_max_speed: str
    edge_has_node_ids: bool  # edges carry startNodeId/endNodeId
    deviation_is_ellipse: bool  # allowedDeviationXY is {a, b, theta} (else a radius)
    position_field: str
    position_valid_field: str
    instant_actions_apart: bool  # instant actions reported in instantActionStates
    power_field: str
    charge_field: str
    estop_field: str
    action_result_field: str
    action_statuses: tuple[str, ...]
    error_levels: tuple[str, ...]
    operating_modes: tuple[str, ...]
    connection_names: Mapping[str, str]  # domain state -> wire value

    @property
    def major(self) -> int:
        return int(self.version.split(".")[0])

    def connection_wire(self, state: str) -> str:
        """The wire value of connection ``state`` (one of :data:`CONNECTION_STATES`)."""
        try:
            return self.connection_names[state]
        except KeyError:
            raise ValueError(f"connection state {state!r} does not exist in VDA 5050 "
                             f"{self.name}; use one of {sorted(self.connection_names)}") from None

    def connection_domain(self, wire: str) -> str:
        """The domain name (:data:`CONNECTION_STATES`) of wire value ``wire``."""
        for domain, name in self.connection_names.items():
            if name == wire:
                return domain
        raise ValueError(f"connectionState {wire!r} is not a VDA 5050 {self.name} value; "
                         f"expected one of {sorted(self.connection_names.values())}")


_TOPICS_2 = ("order", "instantActions", "state", "visualization", "connection", "factsheet")

V2_1 = ProtocolVersion(
    name="2.1", version="2.1.0", major_tag="v2", default_interface="uagv", schema_dir="2.1.0",
    topics=_TOPICS_2, timestamp_digits=2,
    edge_max_speed="maxSpeed", edge_has_node_ids=True, deviation_is_ellipse=False,
    position_field="agvPosition", position_valid_field="positionInitialized",
    instant_actions_apart=False, power_field="batteryState", charge_field="batteryCharge",
    estop_field="eStop", action_result_field="resultDescription",
    action_statuses=("WAITING", "INITIALIZING", "RUNNING", "FINISHED", "FAILED"),
    error_levels=("WARNING", "FATAL"),
    operating_modes=("AUTOMATIC", "SEMIAUTOMATIC", "MANUAL", "SERVICE", "TEACHIN"),
    connection_names={"ONLINE": "ONLINE", "OFFLINE": "OFFLINE",
                      "CONNECTION_BROKEN": "CONNECTIONBROKEN"},
)
V3_0 = ProtocolVersion(
    name="3.0", version="3.0.0", major_tag="v3", default_interface="vda5050",
    schema_dir="3.0.0", topics=(*_TOPICS_2, "zoneSet", "responses"), timestamp_digits=3,
    edge_max_speed="maximumSpeed", edge_has_node_ids=False, deviation_is_ellipse=True,
    position_field="mobileRobotPosition", position_valid_field="localized",
    instant_actions_apart=True, power_field="powerSupply", charge_field="stateOfCharge",
    estop_field="activeEmergencyStop", action_result_field="actionResult",
    action_statuses=("WAITING", "INITIALIZING", "RUNNING", "PAUSED", "RETRIABLE", "FINISHED",
                     "FAILED"),
    error_levels=("WARNING", "URGENT", "CRITICAL", "FATAL"),
    operating_modes=("STARTUP", "AUTOMATIC", "SEMIAUTOMATIC", "INTERVENED", "MANUAL",
                     "SERVICE", "TEACH_IN"),
    connection_names={"ONLINE": "ONLINE", "OFFLINE": "OFFLINE",
                      "CONNECTION_BROKEN": "CONNECTION_BROKEN", "HIBERNATING": "HIBERNATING"},
)

#: the supported versions by name ("2.1", "3.0")
VERSIONS: dict[str, ProtocolVersion] = {V2_1.name: V2_1, V3_0.name: V3_0}


def protocol_version(name: str | ProtocolVersion) -> ProtocolVersion:
    """The version called ``name`` ("2.1" or "3.0"; "2.1.0" and "3.0.0" work too).

    Raises:
        ValueError: for another name (the message lists the known ones).
    """
    if isinstance(name, ProtocolVersion):
        return name
    if not isinstance(name, str):
        raise TypeError(f"VDA 5050 version must be a string such as '3.0', got {name!r}")
    for v in VERSIONS.values():
        if name.strip() in (v.name, v.version):
            return v
    raise ValueError(f"unknown VDA 5050 version {name!r}; known: {', '.join(VERSIONS)}")


# --- topics -------------------------------------------------------------------------------

# §6.3 (2.1) / §4.2 (3.0): no '/' in a level, and neither '$' nor the MQTT wildcards
_BAD_LEVEL = re.compile(r"[/+#$\x00]")
# serialNumber: "A-Z a-z 0-9 _ . : -" (the same table in both versions)
_SERIAL = re.compile(r"[A-Za-z0-9_.:-]+")


@dataclass(frozen=True)
class TopicParts:
    """``interfaceName/majorVersion/manufacturer/serialNumber/topic``, split."""

    interface: str
    major_tag: str
    manufacturer: str
    serial_number: str
    subtopic: str


def _check_level(what: str, value: str) -> None:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{what} must be a non-empty string, got {value!r}")
    if _BAD_LEVEL.search(value):
        raise ValueError(f"{what} {value!r} contains one of '/', '+', '#', '$', which VDA 5050 "
                         "forbids in a topic level; remove it")


def topic(version: str | ProtocolVersion, manufacturer: str, serial_number: str,
          subtopic: str, interface: str | None = None) -> str:
    """The MQTT topic ``interfaceName/majorVersion/manufacturer/serialNumber/subtopic``.

    Args:
        version: "2.1" or "3.0".
        interface: the interfaceName; None gives the standard's example ("uagv" for 2.1,
            "vda5050" for 3.0).

    Raises:
        ValueError: a level with a forbidden character, a serial number outside
            ``A-Z a-z 0-9 _ . : -``, or a subtopic the version does not have.
    """
    v = protocol_version(version)
    interface = v.default_interface if interface is None else interface
    _check_level("interfaceName", interface)
    _check_level("manufacturer", manufacturer)
    _check_level("serialNumber", serial_number)
    if not _SERIAL.fullmatch(serial_number):
        raise ValueError(f"serialNumber {serial_number!r} may only use A-Z a-z 0-9 _ . : - "
                         "(VDA 5050 topic levels)")
    if subtopic not in v.topics:
        raise ValueError(f"VDA 5050 {v.name} has no topic {subtopic!r}; "
                         f"its topics: {', '.join(v.topics)}")
    return f"{interface}/{v.major_tag}/{manufacturer}/{serial_number}/{subtopic}"


def subscription(version: str | ProtocolVersion, subtopic: str, interface: str | None = None,
                 manufacturer: str = "+", serial_number: str = "+") -> str:
    """An MQTT subscription filter for ``subtopic`` of every vehicle (``+`` levels) or one."""
    v = protocol_version(version)
    interface = v.default_interface if interface is None else interface
    _check_level("interfaceName", interface)
    for what, value in (("manufacturer", manufacturer), ("serialNumber", serial_number)):
        if value != "+":
            _check_level(what, value)
    if subtopic not in v.topics:
        raise ValueError(f"VDA 5050 {v.name} has no topic {subtopic!r}; "
                         f"its topics: {', '.join(v.topics)}")
    return f"{interface}/{v.major_tag}/{manufacturer}/{serial_number}/{subtopic}"


def parse_topic(name: str, version: str | ProtocolVersion | None = None) -> TopicParts:
    """Split a VDA 5050 topic; with ``version``, also check its majorVersion and subtopic.

    Raises:
        ValueError: not five levels, or (with ``version``) another major version or subtopic.
    """
    parts = name.split("/")
    if len(parts) != 5 or not all(parts):
        raise ValueError(f"topic {name!r} is not interfaceName/majorVersion/manufacturer/"
                         "serialNumber/topic (five non-empty levels)")
    out = TopicParts(*parts)
    if version is not None:
        v = protocol_version(version)
        if out.major_tag != v.major_tag:
            raise ValueError(f"topic {name!r} is for {out.major_tag}, not VDA 5050 {v.name} "
                             f"({v.major_tag})")
        if out.subtopic not in v.topics:
            raise ValueError(f"topic {name!r}: VDA 5050 {v.name} has no topic "
                             f"{out.subtopic!r}")
    return out


# --- header -------------------------------------------------------------------------------


def format_timestamp(when: datetime, version: str | ProtocolVersion) -> str:
    """``when`` as the header's ISO 8601 UTC timestamp with the version's fraction digits
    (2.1: ``2017-04-15T11:40:03.12Z``, 3.0: ``2017-04-15T11:40:03.123Z``)."""
    v = protocol_version(version)
    if when.tzinfo is None:
        raise ValueError(f"timestamp {when!r} has no time zone; pass an aware datetime "
                         "(datetime.now(timezone.utc))")
    when = when.astimezone(timezone.utc)
    frac = f"{when.microsecond:06d}"[: v.timestamp_digits]
    return when.strftime("%Y-%m-%dT%H:%M:%S") + f".{frac}Z"


_TIMESTAMP = re.compile(r"\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d+)?(Z|[+-]\d{2}:\d{2})")


def parse_timestamp(text: str) -> datetime:
    """An ISO 8601 timestamp with a time zone (``Z`` or ``+hh:mm``) as an aware datetime.

    Raises:
        ValueError: another form, or no time zone.
    """
    if not isinstance(text, str) or not _TIMESTAMP.fullmatch(text):
        raise ValueError(f"{text!r} is not an ISO 8601 timestamp with a time zone "
                         "(YYYY-MM-DDTHH:mm:ss.fffZ)")
    head, _, rest = text.partition(".")
    if rest:  # fromisoformat in 3.10 takes 3 or 6 fraction digits only
        digits = re.match(r"\d+", rest).group(0)
        text = f"{head}.{(digits + '000000')[:6]}{rest[len(digits):]}"
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


class Headers:
    """The header of each message one sender publishes: ``headerId`` counts per topic
    (0, 1, 2, ... for every message sent on it), ``timestamp`` now, ``version``,
    ``manufacturer``, ``serialNumber`` (§6.4 in 2.1, §7.2 in 3.0).

    Args:
        clock: returns the current time as an aware datetime (tests pass a fixed clock).
    """

    def __init__(self, version: str | ProtocolVersion, manufacturer: str, serial_number: str,
                 clock: Callable[[], datetime] | None = None) -> None:
        self.version = protocol_version(version)
        _check_level("manufacturer", manufacturer)
        _check_level("serialNumber", serial_number)
        self.manufacturer = manufacturer
        self.serial_number = serial_number
        self._clock = clock or (lambda: datetime.now(timezone.utc))
        self._next: dict[str, int] = {}

    def next(self, subtopic: str) -> dict[str, Any]:
        """The header for the next message on ``subtopic`` (its headerId is then used up)."""
        if subtopic not in self.version.topics:
            raise ValueError(f"VDA 5050 {self.version.name} has no topic {subtopic!r}; "
                             f"its topics: {', '.join(self.version.topics)}")
        n = self._next.get(subtopic, 0)
        self._next[subtopic] = (n + 1) % (UINT32_MAX + 1)  # uint32 wraps
        return {
            "headerId": n,
            "timestamp": format_timestamp(self._clock(), self.version),
            "version": self.version.version,
            "manufacturer": self.manufacturer,
            "serialNumber": self.serial_number,
        }

    def peek(self, subtopic: str) -> int:
        """The headerId the next message on ``subtopic`` will get."""
        return self._next.get(subtopic, 0)


# --- validation ---------------------------------------------------------------------------


class Vda5050ValidationError(ValueError):
    """A message that does not follow VDA 5050: refuse all of it.

    Attributes:
        topic: the message's topic (``order``, ``state``, ...).
        version: "2.1" or "3.0".
        field: where (``nodes[2].sequenceId``; ``""`` for the message as a whole).
        reason: what is wrong and how to fix it.
    """

    def __init__(self, topic: str, version: str, field: str, reason: str) -> None:
        self.topic, self.version, self.field, self.reason = topic, version, field, reason
        where = f"{field}: " if field else ""
        super().__init__(f"VDA 5050 {version} {topic} message refused: {where}{reason}")


@cache
def _schema(schema_dir: str, subtopic: str) -> dict:
    path = resources.files(__package__) / "schemas" / schema_dir / f"{subtopic}.schema"
    return json.loads(path.read_text(encoding="utf-8"))


@cache
def _validator(schema_dir: str, subtopic: str):
    from jsonschema import Draft202012Validator  # a dependency of this layer (core.txt)

    schema = _schema(schema_dir, subtopic)
    Draft202012Validator.check_schema(schema)
    return Draft202012Validator(schema)


def schema(version: str | ProtocolVersion, subtopic: str) -> dict:
    """The official JSON schema of ``subtopic`` in ``version`` (parsed; do not modify)."""
    v = protocol_version(version)
    if subtopic not in v.topics:
        raise ValueError(f"VDA 5050 {v.name} has no topic {subtopic!r}; "
                         f"its topics: {', '.join(v.topics)}")
    return _schema(v.schema_dir, subtopic)


def _path(parts) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _schema_error(err) -> tuple[str, str]:
    """(field, reason) of one jsonschema error, the missing property named for 'required'."""
    field = _path(err.absolute_path)
    if err.validator == "required" and isinstance(err.instance, dict):
        missing = [p for p in err.validator_value if p not in err.instance]
        if missing:
            name = f"{field}.{missing[0]}" if field else missing[0]
            return name, "is required and missing; add it"
    if err.validator == "enum":
        return field, f"{err.instance!r} is not one of {err.validator_value}"
    if err.validator == "type":
        return field, f"{err.instance!r} is not of type {err.validator_value!r}"
    return field, err.message


def _refuse(subtopic: str, v: ProtocolVersion, field: str, reason: str):
    return Vda5050ValidationError(subtopic, v.name, field, reason)


def validate(message: Any, subtopic: str, version: str | ProtocolVersion) -> None:
    """Check ``message`` (a parsed JSON object) as a ``subtopic`` message of ``version``.

    The official schema first, then the header (ISO 8601 timestamp with a time zone, headerId
    in uint32, a protocol ``version`` of the same major), then for ``order`` the graph rules
    (:func:`check_order_graph`).

    Raises:
        Vda5050ValidationError: the first problem found, naming the field.
        ValueError: ``subtopic`` is not a topic of ``version``.
    """
    v = protocol_version(version)
    if subtopic not in v.topics:
        raise ValueError(f"VDA 5050 {v.name} has no topic {subtopic!r}; "
                         f"its topics: {', '.join(v.topics)}")
    if not isinstance(message, Mapping):
        raise _refuse(subtopic, v, "", f"expected a JSON object, got {type(message).__name__}")
    from jsonschema.exceptions import best_match

    err = best_match(_validator(v.schema_dir, subtopic).iter_errors(message))
    if err is not None:
        field, reason = _schema_error(err)
        raise _refuse(subtopic, v, field, reason)
    _check_floats(message, subtopic, v, "")
    header_id = message.get("headerId")
    if isinstance(header_id, int) and not 0 <= header_id <= UINT32_MAX:
        raise _refuse(subtopic, v, "headerId", f"{header_id} is outside uint32 "
                      f"[0, {UINT32_MAX}]")
    if "timestamp" in message:
        try:
            parse_timestamp(message["timestamp"])
        except ValueError as e:
            raise _refuse(subtopic, v, "timestamp", str(e)) from None
    ver = message.get("version")
    if isinstance(ver, str):
        m = re.fullmatch(r"(\d+)\.(\d+)\.(\d+)", ver)
        if not m:
            raise _refuse(subtopic, v, "version", f"{ver!r} is not [Major].[Minor].[Patch]")
        if int(m.group(1)) != v.major:
            raise _refuse(subtopic, v, "version", f"{ver!r} is another major version than "
                          f"VDA 5050 {v.name}; the sender must use {v.version} (or pick "
                          f"version '{ver.rsplit('.', 1)[0]}' here)")
    if subtopic == "order":
        check_order_graph(message, v)


def _check_floats(value: Any, subtopic: str, v: ProtocolVersion, where: str) -> None:
    """§7.1.4 (3.0): NaN and infinity are not numbers of the protocol."""
    if isinstance(value, float) and not math.isfinite(value):
        raise _refuse(subtopic, v, where, f"{value} is not a finite number")
    if isinstance(value, Mapping):
        for k, x in value.items():
            _check_floats(x, subtopic, v, f"{where}.{k}" if where else str(k))
    elif isinstance(value, list):
        for i, x in enumerate(value):
            _check_floats(x, subtopic, v, f"{where}[{i}]")


def check_order_graph(order: Mapping[str, Any], version: str | ProtocolVersion) -> None:
    """The rules of an order's node-edge list that the schema cannot express (§6.1.1 in 3.0,
    §6.6.1/§6.6.2 in 2.1): at least one node; one edge fewer than nodes; sequenceIds
    continuous, nodes even and edges odd, the edge between its two nodes; a new order
    (orderUpdateId 0) starts at sequenceId 0; the first node released; an edge released only
    between released nodes and nothing released after something unreleased; in 2.1 each
    edge's startNodeId/endNodeId are the nodes around it; actionIds unique.

    Assumes the schema check passed (:func:`validate` runs it first).

    Raises:
        Vda5050ValidationError: naming the first field that breaks a rule.
    """
    v = protocol_version(version)
    nodes, edges = order["nodes"], order["edges"]

    def refuse(field: str, reason: str):
        return _refuse("order", v, field, reason)

    if not nodes:
        raise refuse("nodes", "an order needs at least one node")
    if len(edges) != len(nodes) - 1:
        raise refuse("edges", f"{len(edges)} edges for {len(nodes)} nodes; an order has "
                     "exactly one edge fewer than nodes (one between each two)")
    first = nodes[0]["sequenceId"]
    if first % 2:
        raise refuse("nodes[0].sequenceId", f"{first} is odd; nodes have even sequenceIds "
                     "(0, 2, 4, ...) and edges odd ones")
    if order["orderUpdateId"] == 0 and first != 0:
        raise refuse("nodes[0].sequenceId", f"{first}: a new order (orderUpdateId 0) starts "
                     "at sequenceId 0")
    for i, n in enumerate(nodes):
        if n["sequenceId"] != first + 2 * i:
            raise refuse(f"nodes[{i}].sequenceId", f"{n['sequenceId']}, expected "
                         f"{first + 2 * i}: sequenceIds run 0, 1, 2, ... over nodes and "
                         "edges in turn, without gaps")
    for i, e in enumerate(edges):
        if e["sequenceId"] != first + 2 * i + 1:
            raise refuse(f"edges[{i}].sequenceId", f"{e['sequenceId']}, expected "
                         f"{first + 2 * i + 1}: the edge between nodes[{i}] and "
                         f"nodes[{i + 1}]")
        if v.edge_has_node_ids:
            for key, node in (("startNodeId", nodes[i]), ("endNodeId", nodes[i + 1])):
                if e[key] != node["nodeId"]:
                    raise refuse(f"edges[{i}].{key}", f"{e[key]!r} is not the nodeId of the "
                                 f"node it joins ({node['nodeId']!r})")
    if not nodes[0]["released"]:
        raise refuse("nodes[0].released", "the first node of an order is always released")
    seen_unreleased = None
    for i in range(len(nodes)):
        for kind, items, j in (("nodes", nodes, i), ("edges", edges, i)):
            if j >= len(items):
                continue
            item = items[j]
            if item["released"] and seen_unreleased:
                raise refuse(f"{kind}[{j}].released", f"released after {seen_unreleased}, "
                             "which is not; the base (released) comes before the horizon")
            if not item["released"] and seen_unreleased is None:
                seen_unreleased = f"{kind}[{j}]"
    for i, e in enumerate(edges):
        if e["released"] and not (nodes[i]["released"] and nodes[i + 1]["released"]):
            raise refuse(f"edges[{i}].released", "an edge is released only if both its "
                         "nodes are")
    ids: dict[str, str] = {}
    for kind, items in (("nodes", nodes), ("edges", edges)):
        for i, item in enumerate(items):
            for k, a in enumerate(item["actions"]):
                where = f"{kind}[{i}].actions[{k}].actionId"
                if a["actionId"] in ids:
                    raise refuse(where, f"{a['actionId']!r} is used twice (also at "
                                 f"{ids[a['actionId']]}); actionIds are unique")
                ids[a["actionId"]] = where


def encode(message: Mapping[str, Any]) -> bytes:
    """``message`` as the UTF-8 JSON of an MQTT payload (NaN refused)."""
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode("utf-8")


def decode(payload: bytes | str, subtopic: str, version: str | ProtocolVersion) -> dict:
    """Parse an MQTT payload and :func:`validate` it.

    Raises:
        Vda5050ValidationError: not UTF-8 JSON, or not a valid ``subtopic`` message.
    """
    v = protocol_version(version)
    try:
        text = payload.decode("utf-8") if isinstance(payload, (bytes, bytearray)) else payload
        message = json.loads(text, parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError) as e:
        raise _refuse(subtopic, v, "", f"payload is not UTF-8 JSON ({e})") from None
    validate(message, subtopic, v)
    return message


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")
