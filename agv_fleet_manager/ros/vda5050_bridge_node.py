"""The ``vda5050_bridge`` node: VDA 5050 vehicles on an MQTT broker, seen by the planner as
any AGV. Wiring only: the logic is :class:`agv_fleet_manager.vda5050.bridge.FleetBridge`.

Publishes ``/agv/<id>/state`` (AgvState: the vehicle's position, status; STATUS_ERROR makes
it a fixed obstacle for the planner, the reason is logged and on ``/diagnostics``) for every
AGV at each multiple of ``publish_period_s`` of the node clock, all stamped with that
instant (the fleet monitor checks the fleet instant by instant); subscribes
``/agv/<id>/route_command`` (turned into ``order`` updates and ``instantActions``) and
``/agv/<id>/operator_stop`` (std_msgs/Bool: true pauses the vehicle and makes it an
obstacle) and ``/tasks/status`` (the planner's TaskStatus: a station-to-station task active on
an AGV gets its ``pick`` and ``drop`` as VDA 5050 node actions on the orders' station nodes,
and the AGV reports STATUS_WORKING while it stands there doing one, so the planner waits;
see :mod:`agv_fleet_manager.vda5050.station_actions`). Each vehicle's ``factsheet`` is
requested when it comes online (``request_factsheet``), logged in one line, and checked
against the plant file (speed, body). ``/diagnostics``: one status per AGV (ERROR: an
obstacle; WARN: its last pick or drop FAILED, with the vehicle's reason) and one for the
broker, every second.

Threads: paho-mqtt's network thread only queues what arrives (topic, payload); the executor
drains the queue every 20 ms (and before each route command), so the bridge logic runs on
one thread. The node runs on wall time: the vehicles drive and report on their own clocks
(VDA 5050 timestamps are UTC), so the lockstep ``sim_clock`` has nothing to wait for.

Parameters: :data:`agv_fleet_manager.ros.config.BRIDGE_PARAMS`; the broker password comes
from ``password_file`` or the environment variable ``password_env``, never a parameter.
A broker that refuses the login, or is not there, stops the node at start with the reason
(exit status 2); later outages are ridden out (paho reconnects, the vehicles drive to the
end of their base and wait).
"""

from __future__ import annotations

import os
from dataclasses import replace

from agv_fleet_msgs.msg import AgvState, RouteCommand, TaskStatus
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from std_msgs.msg import Bool

from ..core.cells import CellGraph
from ..core.plant import load_plant
from ..vda5050.bridge import BridgeSettings, FleetBridge, TaskStatusSpec
from ..vda5050.cell_nodes import CellNodes
from ..vda5050.endpoint import parse_broker_url
from ..vda5050.mqtt import BridgeConnection, MqttConnectError
from ..vda5050.protocol import protocol_version
from . import _node, convert, qos
from .config import BRIDGE_PARAMS, bridge_config_from_params, bridge_password, resolve_plant_file
from .mock_vehicle import AgvStateSpec

_TICK_S = 0.02
_MAX_CATCH_UP = 10  # grid instants published at once after a stall, at most


class Vda5050BridgeNode(Node):
    def __init__(self, node_name: str = "vda5050_bridge", **kwargs):
        super().__init__(node_name, **kwargs)
        values = _node.declare(self, BRIDGE_PARAMS)
        plant = load_plant(resolve_plant_file(values["plant_file"]))
        cfg = bridge_config_from_params(values, [f.agv_id for f in plant.fleet])
        self.cfg = cfg
        cells = CellGraph(plant, plant.params.speed_mps * 1.0)
        bodies = {a: (plant.footprint(a).length_m, plant.footprint(a).width_m)
                  for a in cfg.agv_ids}
        settings = BridgeSettings(
            protocol_version(cfg.version), cfg.manufacturer, cfg.agv_ids, cfg.serials,
            plant.params.speed_mps, cfg.interface, cfg.period_s, cfg.stale_after_s,
            cfg.resend_after_s, cfg.allowed_deviation_m, bodies, cfg.station_type,
            cfg.load_type, cfg.request_factsheet)
        self.bridge = FleetBridge(settings, CellNodes(cells, cfg.map_id or plant.name))
        p = cfg.agv_topic_prefix
        self._pubs = {a: self.create_publisher(AgvState, qos.state_topic(p, a),
                                               qos.state_writer_qos()) for a in cfg.agv_ids}
        for a in cfg.agv_ids:
            self.create_subscription(RouteCommand, qos.command_topic(p, a),
                                     lambda m, a=a: self._on_command(m, a), qos.command_qos())
            self.create_subscription(Bool, f"{p}/{a}/operator_stop",
                                     lambda m, a=a: self._on_stop(m, a), qos.command_qos())
        self.create_subscription(TaskStatus, qos.TASK_STATUS_TOPIC, self._on_task_status,
                                 qos.task_status_qos())
        self._diag_pub = self.create_publisher(DiagnosticArray, qos.DIAGNOSTICS_TOPIC,
                                               qos.diagnostics_qos())
        self._period_ns = int(round(cfg.publish_period_s * 1e9))
        self._last_ns = 0
        self._online = False
        self._logged: dict[str, float] = {}
        self._why: dict[str, str] = {}  # per AGV: why it is an obstacle, as last logged
        self.conn = self._connect()
        self.client = self.conn.client
        self.create_timer(_TICK_S, self._tick)
        self.create_timer(1.0, self._diagnose)
        if self.get_parameter("use_sim_time").value:
            self.get_logger().warning("use_sim_time is set, but VDA 5050 vehicles report on "
                                      "wall time; run the bridge and the planner on wall time")
        self.get_logger().info(
            f"VDA 5050 {cfg.version} bridge for {list(cfg.agv_ids)} on {self.client.endpoint.url}"
            f" (serials {'from the vehicles' if cfg.serials is None else 'configured'})")

    def _connect(self) -> BridgeConnection:
        cfg = self.cfg
        endpoint = parse_broker_url(cfg.broker_url, None, cfg.ca_file, cfg.cert_file,
                                    cfg.key_file)
        endpoint = replace(endpoint, username=cfg.username,
                           password=bridge_password(cfg, os.environ))
        conn = BridgeConnection(self.bridge, endpoint)  # paho's thread only queues
        try:
            conn.connect(10.0)
        except MqttConnectError as exc:  # a configuration error: say it and stop
            raise ValueError(f"vda5050_bridge: {exc} (parameters 'broker_url', 'username', "
                             "'password_file' / 'password_env', 'ca_file')") from None
        return conn

    # -- executor thread ------------------------------------------------------------------

    def _now(self) -> tuple[int, float]:
        ns = self.get_clock().now().nanoseconds
        return ns, ns * 1e-9

    def _drain(self, now_s: float) -> None:
        self.conn.drain(now_s)

    def _send(self, out) -> None:
        for t in self.conn.send(out):
            self._log("warning", f"not sent (broker not connected): {t}")

    def _log(self, level: str, text: str, every_s: float = 10.0) -> None:
        _, now = self._now()
        if now - self._logged.get(text, -1e18) < every_s:
            return
        if len(self._logged) > 1000:
            self._logged.clear()
        self._logged[text] = now
        if level == "info":  # one call site per severity (rclpy's logger insists)
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)

    def _flush_events(self) -> None:
        for level, text in self.bridge.take_events():
            self._log(level, text)

    def _tick(self) -> None:
        """Take what arrived, resend what is due, publish the states of a new instant."""
        now_ns, now = self._now()
        self._drain(now)
        online = self.client.connected
        if online != self._online:
            self._online = online
            self._log("info" if online else "warning",
                      f"broker {self.client.endpoint.url} {'connected' if online else 'lost'}",
                      every_s=0.0)
        if online:
            self._send(self.bridge.tick(now))
        inst = now_ns // self._period_ns * self._period_ns
        if inst > self._last_ns:
            first = max(self._last_ns + self._period_ns,
                        inst - (_MAX_CATCH_UP - 1) * self._period_ns)
            for k in range(first, inst + 1, self._period_ns):
                self._publish(self.bridge.states(now, k * 1e-9), k)
            self._last_ns = inst
        self._flush_events()

    def _publish(self, states, stamp_ns: int) -> None:
        stamp = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        for s in states:
            spec = AgvStateSpec(s.agv_id, stamp_ns * 1e-9, s.x_m, s.y_m, s.yaw_rad,
                                s.speed_mps, s.status, s.cell, s.edge_from, s.edge_to,
                                s.edge_offset_m, s.task_id)
            m = convert.agv_state_msg(spec, self.cfg.frame_id)
            m.header.stamp = stamp
            self._pubs[s.agv_id].publish(m)

    def _on_command(self, msg: RouteCommand, agv: str) -> None:
        """A route command: as an order update (and instant actions) to the vehicle."""
        _, now = self._now()
        self._drain(now)
        if not self.client.connected:
            self._log("warning", f"{agv}: route command {msg.plan_id} not carried: the broker "
                      "is not connected")
            return
        self._send(self.bridge.on_command(agv, convert.command_spec_from_msg(msg), now))
        self._flush_events()

    def _on_task_status(self, msg: TaskStatus) -> None:
        """A task's new state: the station actions of the AGV it is active on."""
        self.bridge.on_task_status(task_status_spec(msg))
        self._flush_events()

    def _on_stop(self, msg: Bool, agv: str) -> None:
        """Operator stop on or off."""
        _, now = self._now()
        self._send(self.bridge.set_operator_stop(agv, bool(msg.data), now))
        self._flush_events()

    def _diagnose(self) -> None:
        """One status per AGV (ERROR: an obstacle, with why) and one for the broker."""
        _, now = self._now()
        out = []
        for a in self.cfg.agv_ids:
            link = self.bridge.links.get(a)
            d = DiagnosticStatus(name=f"{self.get_name()}: {a}", hardware_id=a)
            why = link.obstacle(now) if link is not None else "no vehicle heard yet"
            if why != self._why.get(a, ""):
                self._log("warning" if why else "info", f"{a}: " + (
                    f"an obstacle for the planner: {why}" if why else "no longer an obstacle"),
                    every_s=0.0)
                self._why[a] = why
            q = self.bridge.stations[a]
            d.level = DiagnosticStatus.ERROR if why else (
                DiagnosticStatus.WARN if q.failure else DiagnosticStatus.OK)
            d.message = (why or q.failure or "ok")[:500]
            if link is not None:
                st, b = link.state, link.builder
                kv = {"manufacturer": link.manufacturer, "serial": link.serial,
                      "connection": link.connection or "", "order_id": b.order_id or "",
                      "order_update_id": b.order_update_id,
                      "last_node_id": st.last_node_id if st else "",
                      "paused": bool(st and st.paused), "task_id": q.task_id,
                      "station_actions": ", ".join(str(x) for x in q.pending),
                      "factsheet": link.factsheet.summary() if link.factsheet else ""}
                d.values = [KeyValue(key=k, value=str(v)) for k, v in kv.items()]
            out.append(d)
        online = self.client.connected
        out.append(DiagnosticStatus(
            name=f"{self.get_name()}: broker", hardware_id="mqtt",
            level=DiagnosticStatus.OK if online else DiagnosticStatus.ERROR,
            message=f"{self.client.endpoint.url} {'connected' if online else 'not connected'}"))
        arr = DiagnosticArray(status=out)
        arr.header.stamp = convert.s_to_time(now)
        self._diag_pub.publish(arr)

    def close(self) -> None:
        """Disconnect from the broker."""
        self.client.close()


def task_status_spec(m: TaskStatus) -> TaskStatusSpec:
    """A TaskStatus message as plain values."""
    return TaskStatusSpec(m.task_id, m.state, m.agv_id, tuple(m.stations), bool(m.loop),
                          m.route, m.reason)


def main(args=None) -> int:
    return _node.run(Vda5050BridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
