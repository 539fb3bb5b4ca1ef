"""The ``task_dispatcher`` node: publishes each AGV's Task on ``/tasks`` (latched).

``mode: loops`` (default): the paper's fixed loops from the plant file's fleet section, once.
``mode: random``: station-to-station tasks; an AGV gets its next one when its state shows it
stopped at its destination station. Logic: :mod:`agv_fleet_manager.ros.dispatch_logic`.
"""

from __future__ import annotations

import math

from agv_fleet_msgs.msg import AgvState, Task
from rclpy.node import Node

from ..core.plant import load_plant
from . import _node, convert, qos
from .config import DISPATCHER_PARAMS, dispatcher_config_from_params, resolve_plant_file
from .dispatch_logic import RandomStationTasks, loop_tasks


class TaskDispatcherNode(Node):
    def __init__(self, node_name: str = "task_dispatcher", **kwargs):
        super().__init__(node_name, **kwargs)
        vals = _node.declare(self, DISPATCHER_PARAMS)
        self.plant = load_plant(resolve_plant_file(vals["plant_file"]))
        cfg = dispatcher_config_from_params(vals, [f.agv_id for f in self.plant.fleet])
        self.cfg = cfg
        self._pub = self.create_publisher(Task, qos.TASK_TOPIC, qos.task_qos())
        self.random = None
        if cfg.mode == "loops":
            for t in loop_tasks(self.plant, cfg.agv_ids):
                self._send(t)
        else:
            self.random = RandomStationTasks(self.plant, cfg.agv_ids, cfg.seed)
            for a in cfg.agv_ids:
                self.create_subscription(AgvState, qos.state_topic(cfg.agv_topic_prefix, a),
                                         self._on_state, qos.state_latest_reader_qos())
                self._send(self.random.next_task(a))
        self.get_logger().info(f"dispatching {cfg.mode} tasks to {list(cfg.agv_ids)}")

    def _send(self, t) -> None:
        self._pub.publish(convert.task_msg(t, self.get_clock().now().nanoseconds * 1e-9))
        self.get_logger().info(f"task {t.task_id} -> {t.agv_id}")

    def _on_state(self, msg: AgvState) -> None:
        """Next random task when the AGV has stopped at its destination."""
        node = self.random.destination_node(msg.agv_id)
        if node is None or msg.status == AgvState.STATUS_MOVING:
            return
        x, y = self.plant.xy(node)
        if math.hypot(msg.pose.position.x - x, msg.pose.position.y - y) <= \
                self.cfg.arrival_tolerance_m:
            station = next(s for s, n in self.plant.stations.items() if n == node)
            self._send(self.random.next_task(msg.agv_id, at_station=station))


def main(args=None) -> int:
    return _node.run(TaskDispatcherNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
