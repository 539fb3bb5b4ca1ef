"""The ``mock_agv`` node: one or several simulated AGVs (parameter ``agv_ids``) that follow
their latest RouteCommand on the plant graph and publish their AgvState at
``publish_rate_hz`` (node clock: plant time under ``use_sim_time``). Logic:
:class:`agv_fleet_manager.ros.mock_vehicle.MockAgv`.

Subscribes ``/agv/<id>/route_command``; publishes ``/agv/<id>/state`` (also right after each
command, so the planner sees the effect at once). Start positions: ``start_nodes`` or the
plant file's fleet section (its ``start`` node, ``start_offset_m`` further along its route:
mid-lane). Run several in one process with ``-p agv_ids:="[agv01, agv02]"``;
give each process its own node name (``-r __node:=mock_agv_1``).

Under ``use_sim_time`` plant time stands still until the clock starts, and so does the state
timer: until it moves, an AGV's state is published again (checked every second of wall time)
whenever its state topic has gained a reader, and once more a second later, so that a node
that matches late (the planner's volatile reader misses the first sample) knows every AGV
before the first cycle, without a stream of states that would keep a large fleet's planner
busy while it takes its tasks.
"""

from __future__ import annotations

from agv_fleet_msgs.msg import AgvState, RouteCommand
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node

from ..core.cells import CellGraph
from ..core.plant import load_plant
from . import _node, convert, qos
from .config import MOCK_AGV_PARAMS, mock_agv_config_from_params, resolve_plant_file
from .mock_vehicle import MockAgv


class MockAgvNode(Node):
    def __init__(self, node_name: str = "mock_agv", **kwargs):
        super().__init__(node_name, **kwargs)
        cfg = mock_agv_config_from_params(_node.declare(self, MOCK_AGV_PARAMS))
        self.cfg = cfg
        plant = load_plant(resolve_plant_file(cfg.plant_file))
        cells = CellGraph(plant, plant.params.speed_mps * 1.0)
        fleet = {f.agv_id: f for f in plant.fleet}
        starts = cfg.start_nodes or tuple(fleet[a].start if a in fleet else ""
                                          for a in cfg.agv_ids)
        self.agvs: dict[str, MockAgv] = {}
        for a, node in zip(cfg.agv_ids, starts):
            if node not in cells.node_cell:
                raise ValueError(
                    f"AGV {a!r}: start node {node!r} is not a node of plant {plant.name!r}; "
                    "set parameter 'start_nodes' or add the AGV to the plant's fleet section")
            cell = cells.node_cell[node]
            fe = fleet.get(a)
            if not cfg.start_nodes and fe is not None and fe.start_offset_m:  # mid-lane
                cell = cells.cell_along(plant.route_hops(fe.route, fe.start), fe.start_offset_m)
            self.agvs[a] = MockAgv(a, cells, cell, plant.params.speed_mps)
        # without rclpy's default QoS-event handlers: fewer entities in every wait set
        quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)
        quiet_sub = SubscriptionEventCallbacks(use_default_callbacks=False)
        self._pubs = {a: self.create_publisher(AgvState, qos.state_topic(cfg.agv_topic_prefix,
                                                                         a),
                                               qos.state_writer_qos(),
                                               event_callbacks=quiet_pub) for a in self.agvs}
        for a in self.agvs:
            self.create_subscription(RouteCommand, qos.command_topic(cfg.agv_topic_prefix, a),
                                     lambda m, a=a: self._on_command(m, a), qos.command_qos(),
                                     event_callbacks=quiet_sub)
        self._events = dict.fromkeys(self.agvs, "")
        self.create_timer(1.0 / cfg.publish_rate_hz, self._tick)
        now = self._now_s()
        for a in self.agvs:
            self._publish(a, now)
        self._t_start = now
        self._readers = dict.fromkeys(self.agvs, 0)  # matched readers of each state topic
        self._again: set[str] = set()  # to publish once more at the next tick
        self._startup = self.create_timer(1.0, self._startup_tick,
                                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"mock AGVs {list(self.agvs)} on plant {plant.name!r}")

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _publish(self, a: str, now: float) -> None:
        agv = self.agvs[a]
        st = agv.update(now)
        if agv.event != self._events[a]:
            self._events[a] = agv.event
            if "expired" in agv.event or "refused" in agv.event or "late" in agv.event:
                self.get_logger().warning(f"{a}: {agv.event}")
        self._pubs[a].publish(convert.agv_state_msg(st, self.cfg.frame_id))

    def _startup_tick(self) -> None:
        """Until plant time moves (wall timer): publish again the state of each AGV whose
        topic has gained a reader since the last tick, or did so the tick before."""
        now = self._now_s()
        if now > self._t_start + 1e-9:
            self._startup.cancel()
            return
        again, self._again = self._again, set()
        for a in self.agvs:
            n = self._pubs[a].get_subscription_count()
            if n > self._readers[a]:
                self._again.add(a)
            self._readers[a] = n
            if a in again or a in self._again:
                self._publish(a, now)

    def _tick(self) -> None:
        """Move every AGV to now and publish its state."""
        now = self._now_s()
        for a in self.agvs:
            self._publish(a, now)

    def _on_command(self, msg: RouteCommand, a: str) -> None:
        """Check and adopt a route command; publish the state right away."""
        now = self._now_s()
        ok, why = self.agvs[a].on_command(convert.command_spec_from_msg(msg), now)
        if not ok and "not newer" not in why and "ignored" not in why:
            self.get_logger().error(f"{a}: refused route command {msg.plan_id}: {why}")
        self._publish(a, now)


def main(args=None) -> int:
    return _node.run(MockAgvNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
