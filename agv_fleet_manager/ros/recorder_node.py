"""The ``bag_recorder`` node: every fleet topic into a rosbag2 bag (MCAP or sqlite3).

Subscribes with ``raw=True`` (CDR bytes, no deserialisation) to ``/agv/<id>/state``,
``/agv/<id>/route_command``, ``/tasks``, ``/planner/status`` and ``/clock`` and writes each
message with its receive time on the node's clock (sim time under ``use_sim_time``). Also
writes one ``/bag/meta`` message (std_msgs/String, JSON: plant name and file, fleet, the
planner's solver, seed and parameters) so that :mod:`agv_fleet_manager.bags.replay` can rerun
the same planner.

Readers' QoS: states reliable + transient-local keep-last 10 (every sample, like the monitor),
commands reliable volatile, tasks and status reliable transient-local, clock best-effort.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

from rclpy.node import Node

from ..bags.io import BagWriter
from ..core.plant import load_plant
from . import _node, qos
from .config import ParamSpec, resolve_plant_file

META_TOPIC = "/bag/meta"
META_TYPE = "std_msgs/msg/String"

RECORDER_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("plant_file", "paper", "plant YAML/.map file, or a shipped plant name", "str"),
    ParamSpec("bag_path", "fleet_bag", "bag directory to create (must not exist)", "str"),
    ParamSpec("storage", "mcap", "mcap or sqlite3", "str"),
    ParamSpec("agv_topic_prefix", "/agv", "prefix of the AGV topics", "str"),
    ParamSpec("meta_file", "", "JSON file with extra /bag/meta fields (planner solver, seed, "
              "params); '' none", "str"),
)


def cdr_string(text: str) -> bytes:
    """CDR (little endian) of a std_msgs/String."""
    b = text.encode() + b"\0"
    return b"\x00\x01\x00\x00" + len(b).to_bytes(4, "little") + b


class RecorderNode(Node):
    def __init__(self, node_name: str = "bag_recorder", **kwargs):
        super().__init__(node_name, **kwargs)
        from agv_fleet_msgs.msg import AgvState, PlannerStatus, RouteCommand, Task
        from rosgraph_msgs.msg import Clock

        v = _node.declare(self, RECORDER_PARAMS)
        plant_path = resolve_plant_file(v["plant_file"])
        plant = load_plant(plant_path)
        ids = [f.agv_id for f in plant.fleet]
        self._lock = threading.Lock()
        self.writer = BagWriter(v["bag_path"], v["storage"])
        self.count = 0
        meta = {"plant": plant.name, "plant_file": str(plant_path), "agv_ids": ids,
                **(json.loads(Path(v["meta_file"]).read_text()) if v["meta_file"] else {})}
        self.writer.write(META_TOPIC, META_TYPE, 0, cdr_string(json.dumps(meta)))
        prefix = v["agv_topic_prefix"]
        subs = [(Clock, qos.CLOCK_TOPIC, "rosgraph_msgs/msg/Clock", qos.clock_qos()),
                (Task, qos.TASK_TOPIC, "agv_fleet_msgs/msg/Task", qos.task_qos()),
                (PlannerStatus, qos.STATUS_TOPIC, "agv_fleet_msgs/msg/PlannerStatus",
                 qos.status_qos())]
        for a in ids:
            subs.append((AgvState, qos.state_topic(prefix, a), "agv_fleet_msgs/msg/AgvState",
                         qos.state_every_reader_qos()))
            subs.append((RouteCommand, qos.command_topic(prefix, a),
                         "agv_fleet_msgs/msg/RouteCommand", qos.command_qos()))
        for cls, topic, name, q in subs:
            self.writer.connection(topic, name)
            self.create_subscription(cls, topic, lambda m, t=topic, n=name: self._on(t, n, m),
                                     q, raw=True)
        self.get_logger().info(f"recording {len(subs)} topics to {v['bag_path']}")

    def _on(self, topic: str, msgtype: str, raw: bytes) -> None:
        t = self.get_clock().now().nanoseconds
        with self._lock:
            if self.writer is not None:
                self.writer.write(topic, msgtype, t, bytes(raw))
                self.count += 1

    def close(self) -> None:
        with self._lock:
            if self.writer is not None:
                self.writer.close()
                self.writer = None


def main(args=None) -> int:
    return _node.run(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
