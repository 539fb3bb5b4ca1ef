"""The VDA 5050 master bridge's logic: vehicles' ``state`` in, the planner's route commands out
as ``order`` updates and ``instantActions`` (pure: no MQTT, no ROS).

One :class:`VehicleLink` per vehicle (manufacturer/serial <-> AGV id, configured or found
from the vehicle's own messages: serialNumber = AGV id), with its own
:class:`~.orders.OrderBuilder`; :class:`FleetBridge` routes MQTT messages to them and turns
their answers into (topic, payload) pairs. The node (:mod:`agv_fleet_manager.ros.
vda5050_bridge_node`) only moves bytes and messages.

State in (:meth:`VehicleLink.on_state`): validated against the official schema
(:func:`~.state.parse_state`), else refused with the reason and nothing changes. Position:
``agvPosition`` / ``mobileRobotPosition`` when localised on our map, else the position of
``lastNodeId``; the cell is the nearest one. States go to the planner for common instants
(the node publishes every AGV at each multiple of its publish period): a driving vehicle's
position is moved on from its newest report towards its next released node at the plant's
speed for the time since the report's timestamp (an estimate for the instant, at most
``stale_after_s`` and one node ahead). Status (AgvState.STATUS_*): MOVING while
driving, HOLDING with an order, IDLE without; ERROR (the planner plans it as a fixed
obstacle and reports it) when its connection is CONNECTION_BROKEN or OFFLINE, its newest
state is older than ``stale_after_s``, it is not in AUTOMATIC mode, it reports a FATAL or
CRITICAL error, it refused our order, an operator stopped it, it paused by itself, or an
order update stays unconfirmed; :meth:`VehicleLink.obstacle` says why.

Route command out (:meth:`VehicleLink.on_command`), per :mod:`.cell_nodes`: the cells the
command reaches by ``stamp + period_s`` are released (the base), its later cells are the
horizon; an order update stitched at the decision point each cycle (``reroute`` from there),
a new order (``start``) only when the vehicle has none of ours; a hold releases nothing (no
message); edge speed limits where the plan is slower than full speed. Emergency: when the
plan holds the AGV short of the base it already has (it lagged and the planner saw it a cell
behind), ``startPause`` now and ``stopPause`` once a plan lets it go on (at the time that plan
sets off); when the plan takes another way than the base, ``cancelOrder`` and a new order.
An operator stop is ``startPause`` / ``stopPause``. Action states confirm instant actions; an
order update or instant action not confirmed after ``resend_after_s`` is sent again.

Stations (:meth:`FleetBridge.on_task_status`, :mod:`.station_actions`): the planner's task
status says which task is active on which AGV; a station-to-station task's ``pick`` (first
station) and ``drop`` (last) go on the node where the order for that leg ends, and while the
vehicle stands there doing it the AGV is STATUS_WORKING (the planner waits for it before the
next leg). Factsheet: requested with ``factsheetRequest`` when a vehicle comes online, kept
per link, logged in one line, and where it contradicts the plant file (speed, body) a warning.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

from ..control.messages import CommandSpec
from .cell_nodes import CellNodes
from .protocol import encode, parse_topic, protocol_version, subscription, topic
from .station_actions import (
    LEAVING_STATES,
    TASK_STATES,
    StationQueue,
    TaskStatusSpec,
    station_actions,
)
from .vehicle_link import BridgeSettings, BridgeState, VehicleLink

__all__ = ["BridgeSettings", "BridgeState", "FleetBridge", "TaskStatusSpec", "VehicleLink"]


class FleetBridge:
    """Every vehicle's link; MQTT topics and payloads in and out (see the module doc)."""

    def __init__(self, settings: BridgeSettings, nodes: CellNodes) -> None:
        self.s, self.nodes = settings, nodes
        self.version = protocol_version(settings.version)
        self.events: list[tuple[str, str]] = []
        self.links: dict[str, VehicleLink] = {}
        self._by_vid: dict[tuple[str, str], str] = {}
        self._ignored: set[tuple[str, str]] = set()
        plant = nodes.cells.plant
        self.station_nodes = {name: str(n) for name, n in plant.stations.items()}
        self.stations = {a: StationQueue(a, self.events) for a in settings.agv_ids}
        if settings.serials is not None:
            for a in settings.agv_ids:
                self._add(a, settings.manufacturer, settings.serials[a])

    def _add(self, agv_id: str, manufacturer: str, serial: str) -> VehicleLink:
        link = VehicleLink(agv_id, manufacturer, serial, self.nodes, self.s, self.events,
                           self.stations[agv_id])
        self.links[agv_id] = link
        self._by_vid[(manufacturer, serial)] = agv_id
        return link

    def subscriptions(self) -> list[str]:
        m = self.s.manufacturer or "+"
        return [subscription(self.version, t, self.s.interface, m)
                for t in ("state", "connection", "factsheet")]

    def _link_for(self, manufacturer: str, serial: str) -> VehicleLink | None:
        agv = self._by_vid.get((manufacturer, serial))
        if agv is not None:
            return self.links[agv]
        if self.s.serials is None and serial in self.s.agv_ids and serial not in self.links \
                and (not self.s.manufacturer or manufacturer == self.s.manufacturer):
            self.events.append(("info", f"{serial}: found vehicle {manufacturer}/{serial}"))
            return self._add(serial, manufacturer, serial)
        if (manufacturer, serial) not in self._ignored:
            self._ignored.add((manufacturer, serial))
            self.events.append(("warning", f"ignoring vehicle {manufacturer}/{serial}: not one "
                                f"of the AGVs {list(self.s.agv_ids)[:10]} (parameters agv_ids"
                                ", serial_numbers, manufacturer)"))
        return None

    def on_mqtt(self, topic_name: str, payload: bytes, now_s: float) -> bool:
        """Apply one MQTT message; False (and a logged reason) when it was refused or is
        not for us."""
        try:
            parts = parse_topic(topic_name, self.version)
            link = self._link_for(parts.manufacturer, parts.serial_number)
            if link is None:
                return False
            message = json.loads(payload.decode("utf-8"), parse_constant=_no_constant)
            if parts.subtopic == "state":
                link.on_state(message, now_s)
            elif parts.subtopic == "connection":
                link.on_connection(message)
            elif parts.subtopic == "factsheet":
                link.on_factsheet(message)
            else:
                return False
            return True
        except (ValueError, UnicodeDecodeError) as exc:  # Vda5050ValidationError included
            self.events.append(("warning", f"refused {topic_name}: {exc}"))
            return False

    def _encode(self, link: VehicleLink, out: Sequence[tuple[str, dict]]
                ) -> list[tuple[str, bytes]]:
        return [(topic(self.version, link.manufacturer, link.serial, sub, self.s.interface),
                 encode(msg)) for sub, msg in out]

    def on_command(self, agv_id: str, cmd: CommandSpec, now_s: float
                   ) -> list[tuple[str, bytes]]:
        """(topic, payload) to publish for a route command; a refused command is logged."""
        link = self.links.get(agv_id)
        if link is None:
            self.events.append(("warning", f"route command for {agv_id}: no vehicle for it "
                                "yet (no state or connection message heard)"))
            return []
        if cmd.agv_id != agv_id:
            self.events.append(("warning", f"route command {cmd.plan_id} on {agv_id}'s topic "
                                f"says agv_id {cmd.agv_id!r}; refused"))
            return []
        try:
            return self._encode(link, link.on_command(cmd, now_s))
        except ValueError as exc:
            self.events.append(("warning", f"{agv_id}: route command {cmd.plan_id} refused: "
                                f"{exc}"))
            return []

    def on_task_status(self, spec: TaskStatusSpec) -> None:
        """A task's new state (the planner's task status): the station actions of the AGV
        it is active on, or none once it leaves that AGV (see :mod:`.station_actions`)."""
        if spec.state not in TASK_STATES:
            self.events.append(("warning", f"task status {spec.task_id}: unknown state "
                                f"{spec.state!r} (one of {', '.join(TASK_STATES)}); ignored"))
            return
        for agv, q in self.stations.items():
            if q.task_id == spec.task_id and (spec.state in LEAVING_STATES or (
                    spec.state in ("assigned", "active") and spec.agv_id != agv)):
                q.clear(f"task {spec.task_id} {spec.state}"
                        + (f" ({spec.reason})" if spec.reason else ""))
        q = self.stations.get(spec.agv_id)
        if spec.state != "active" or q is None or q.task_id == spec.task_id:
            return  # (an AGV that is not ours: another bridge's, or a DDS one)
        try:
            actions = station_actions(spec, self.station_nodes, self.s.station_type,
                                      self.s.load_type)
        except ValueError as exc:
            self.events.append(("warning", f"{spec.agv_id}: {exc}"))
            actions = ()
        q.set_task(spec.task_id, actions)
        if actions:
            self.events.append(("info", f"{spec.agv_id}: task {spec.task_id} active: "
                                + ", then ".join(str(a) for a in actions)))

    def set_operator_stop(self, agv_id: str, on: bool, now_s: float
                          ) -> list[tuple[str, bytes]]:
        link = self.links.get(agv_id)
        return [] if link is None else self._encode(link, link.set_operator_stop(on, now_s))

    def tick(self, now_s: float) -> list[tuple[str, bytes]]:
        out = []
        for link in self.links.values():
            out += self._encode(link, link.tick(now_s))
        return out

    def states(self, now_s: float, at_s: float | None = None) -> list[BridgeState]:
        """Every AGV's state now, positions at ``at_s`` (see :meth:`VehicleLink.report`)."""
        return [r for r in (link.report(now_s, at_s) for link in self.links.values()) if r]

    def take_events(self) -> list[tuple[str, str]]:
        out, self.events[:] = list(self.events), []
        return out


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")
