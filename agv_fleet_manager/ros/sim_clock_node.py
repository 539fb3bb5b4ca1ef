"""The ``sim_clock`` node: a lockstep /clock (rosgraph_msgs/Clock) for ``use_sim_time`` runs.

Plant time advances in steps of ``step_s`` as soon as the AGVs have reported each instant
and, every ``sync_period_s``, the planner has published that cycle's status: faster than real
time when the nodes keep up (optionally capped by ``max_real_time_factor``), never ahead of
them. This is a simulation device, honest about it: a plant runs on wall time. Logic:
:mod:`agv_fleet_manager.ros.clock_logic`. The node itself runs on wall time.
"""

from __future__ import annotations

import threading
import time

from agv_fleet_msgs.msg import AgvState, PlannerStatus
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from ..core.plant import load_plant
from . import _node, convert, qos
from .clock_logic import LockstepClock
from .config import CLOCK_PARAMS, clock_config_from_params, resolve_plant_file


class SimClockNode(Node):
    def __init__(self, node_name: str = "sim_clock", **kwargs):
        super().__init__(node_name, **kwargs)
        vals = _node.declare(self, CLOCK_PARAMS)
        fleet = []
        if not vals.get("agv_ids"):
            fleet = [f.agv_id for f in load_plant(resolve_plant_file(vals["plant_file"])).fleet]
        self.cfg = clock_config_from_params(vals, fleet)
        self.logic = LockstepClock(self.cfg)
        self._pub = self.create_publisher(Clock, qos.CLOCK_TOPIC, qos.clock_qos())
        self._cv = threading.Condition()
        self._stamps: dict[str, float] = {}
        self._status_stamp: float | None = None
        self._status_seen = False
        for a in self.cfg.agv_ids:
            self.create_subscription(AgvState, qos.state_topic(self.cfg.agv_topic_prefix, a),
                                     lambda m, a=a: self._on_state(m, a),
                                     qos.state_every_reader_qos())
        self.create_subscription(PlannerStatus, qos.STATUS_TOPIC, self._on_status,
                                 qos.status_qos())
        self.now_s = self.cfg.start_time_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="sim-clock", daemon=True)
        self._thread.start()

    def _on_state(self, msg: AgvState, a: str) -> None:
        """Note the newest instant each AGV has reported."""
        t = convert.time_to_s(msg.header.stamp)
        with self._cv:
            self._stamps[a] = max(t, self._stamps.get(a, -1e18))
            self._cv.notify_all()

    def _on_status(self, msg: PlannerStatus) -> None:
        """Note the planner's newest cycle."""
        t = convert.time_to_s(msg.header.stamp)
        with self._cv:
            self._status_seen = True
            if msg.cycle > 0:
                self._status_stamp = max(t, self._status_stamp or -1e18)
            self._cv.notify_all()

    def _publish(self, t: float) -> None:
        m = Clock()
        m.clock = convert.s_to_time(t)
        self._pub.publish(m)

    def _loop(self) -> None:
        log = self.get_logger()
        cfg = self.cfg
        t_end = time.monotonic() + cfg.startup_timeout_s
        while not self._stop.is_set():
            self._publish(self.now_s)
            subs = self.count_subscribers(qos.CLOCK_TOPIC)
            with self._cv:
                miss = self.logic.startup_missing(self._stamps, self._status_seen, subs)
                if not miss:
                    break
                if time.monotonic() > t_end:
                    log.warning(f"starting without {', '.join(miss)} (startup_timeout_s)")
                    break
                self._cv.wait(0.25)
        log.info(f"lockstep clock from {self.now_s} s in steps of {cfg.step_s} s")
        wall0, plant0 = time.monotonic(), self.now_s
        for t in self.logic.times():
            if self._stop.is_set():
                return
            self.now_s = t
            self._publish(t)
            due = self.logic.plan_due(t)
            wait_s = cfg.plan_wait_timeout_s if due else cfg.wait_timeout_s
            deadline = time.monotonic() + wait_s
            present = not due or self.count_publishers(qos.STATUS_TOPIC) > 0
            with self._cv:
                while not self._stop.is_set():
                    miss = self.logic.missing(t, self._stamps, self._status_stamp, present)
                    if not miss:
                        break
                    left = deadline - time.monotonic()
                    if left <= 0:
                        log.warning(f"t = {t:.3f} s: advancing without {', '.join(miss)} "
                                    f"after {wait_s} s")
                        break
                    if not self._cv.wait(min(left, 0.25)):
                        self._publish(t)  # /clock is best-effort: say it again
            if cfg.max_real_time_factor > 0:
                ahead = (t - plant0) / cfg.max_real_time_factor - (time.monotonic() - wall0)
                if ahead > 0:
                    self._stop.wait(ahead)
        log.info(f"end time {cfg.end_time_s} s reached; the clock stays there")

    def close(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        self._thread.join(timeout=5.0)


def main(args=None) -> int:
    return _node.run(SimClockNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
