"""The ``task_dispatcher`` node: publishes each AGV's Task on ``/tasks`` (latched).

``mode: loops`` (default): the paper's fixed loops from the plant file's fleet section, once.
``mode: random``: station-to-station tasks; an AGV gets its next one when its state shows it
stopped at its destination station.
``mode: goals`` (one-shot): one task per AGV, to its entry of ``goals``. They are sent once
``/tasks`` has ``wait_for_subscribers`` readers and the planner has said it is up (its
start-up status), at most ``send_rate_hz`` in small batches: the topic keeps the last 100
tasks, fewer than a large fleet's, for late joiners and in each reader's queue, so a burst
would overwrite tasks a busy reader has not taken yet (the planner adopts one in 10-100 ms on
a 5700-node grid: a path search). So they go out in two rounds, the second (four times as
fast: a task the planner has already costs it nothing) for what the first lost; and a task is
sent again whenever a planner status shows that the planner planned its AGV with another
task or none (a restarted planner, a lost sample). With ``via: service`` they go instead in
batches to ``/planner/submit_tasks``, each task answered: a planner busy with many AGVs takes
one ``/tasks`` sample per round of its callbacks (one per AGV state), a batch per call.
Logic: :mod:`agv_fleet_manager.ros.task_feeds`.
"""

from __future__ import annotations

import math
import threading
import time

from agv_fleet_msgs.msg import AgvState, PlannerStatus, Task
from agv_fleet_msgs.srv import SubmitTasks
from rclpy.duration import Duration
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from ..core.plant import load_plant
from . import _node, convert, qos
from .config import DISPATCHER_PARAMS, dispatcher_config_from_params, resolve_plant_file
from .task_feeds import OneShotTasks, RandomStationTasks, loop_tasks

BATCH = 5  # tasks sent together (the topic's history keeps 100)
RESEND_AFTER_S = 2.0  # wall s before the same AGV's task is sent again
PLANNER_SETTLE_S = 2.0  # wall s after the planner's start-up status before the first batch
SEND_TRIES = 5  # a refused publish (the reader behind) is tried this often, RETRY_WAIT_S apart
RETRY_WAIT_S = 0.5
SERVICE_TIMEOUT_S = 60.0  # wall s for the planner to answer one batch (via 'service')


class TaskDispatcherNode(Node):
    def __init__(self, node_name: str = "task_dispatcher", **kwargs):
        super().__init__(node_name, **kwargs)
        vals = _node.declare(self, DISPATCHER_PARAMS)
        self.plant = load_plant(resolve_plant_file(vals["plant_file"]))
        cfg = dispatcher_config_from_params(vals, [f.agv_id for f in self.plant.fleet])
        self.cfg = cfg
        self._pub = self.create_publisher(Task, qos.TASK_TOPIC, qos.task_qos())
        self.random = None
        self.one_shot = None
        self._stop = threading.Event()
        self._thread = None
        self._sent_at: dict[str, float] = {}
        self._lock = threading.Lock()
        self._refused = 0  # publishes /tasks refused (a reader behind)
        self._planner_up = threading.Event()
        if cfg.mode == "loops":
            for t in loop_tasks(self.plant, cfg.agv_ids):
                self._send(t)
        elif cfg.mode == "goals":
            self.one_shot = OneShotTasks(self.plant, cfg.goals)
            self.create_subscription(PlannerStatus, qos.STATUS_TOPIC, self._on_status,
                                     qos.status_qos())
            self._thread = threading.Thread(target=self._send_goals, name="dispatch-goals",
                                            daemon=True)
            self._thread.start()
        else:
            self.random = RandomStationTasks(self.plant, cfg.agv_ids, cfg.seed)
            for a in cfg.agv_ids:
                self.create_subscription(AgvState, qos.state_topic(cfg.agv_topic_prefix, a),
                                         self._on_state, qos.state_latest_reader_qos())
                self._send(self.random.next_task(a))
        self.get_logger().info(f"dispatching {cfg.mode} tasks to {len(cfg.agv_ids)} AGVs: "
                               f"{list(cfg.agv_ids)[:10]}")

    def _send(self, t, log: bool = True) -> bool:
        """Publish task ``t``; False when the topic refused it (reliable and keep-all: a
        reader that has not taken the last ones yet holds the writer back, and after DDS's
        blocking time the publish fails). The task then counts as not sent: it goes again
        with the next planner status that lacks it (node_load, 1000 AGVs: the dispatcher
        died of this)."""
        try:
            self._pub.publish(convert.task_msg(t, self.get_clock().now().nanoseconds * 1e-9))
        except _rclpy.RCLError as exc:
            self._refused += 1
            if self._refused in (1, 10, 100, 1000):
                self.get_logger().warning(
                    f"/tasks refused task {t.task_id} ({exc}; {self._refused} so far): a "
                    "reader is behind; it is sent again when the planner's status lacks it")
            return False
        with self._lock:
            self._sent_at[t.agv_id] = time.monotonic()
        if log:
            self.get_logger().info(f"task {t.task_id} -> {t.agv_id}")
        return True

    def _send_goals(self) -> None:
        """Mode 'goals' (own thread): wait for the readers, then send in acknowledged
        batches."""
        log, cfg = self.get_logger(), self.cfg
        end = time.monotonic() + cfg.match_timeout_s
        while (self._pub.get_subscription_count() < cfg.wait_for_subscribers
               and time.monotonic() < end and not self._stop.is_set()):
            self._stop.wait(0.1)  # bounded by match_timeout_s; DDS matching has no event here
        n = self._pub.get_subscription_count()
        if n < cfg.wait_for_subscribers:
            log.warning(f"only {n} of {cfg.wait_for_subscribers} /tasks readers after "
                        f"{cfg.match_timeout_s} s (match_timeout_s); sending anyway")
        if cfg.wait_for_subscribers and not self._planner_up.wait(
                max(0.0, end - time.monotonic())):
            log.warning("no planner status (the planner says it is up when it spins) within "
                        "match_timeout_s; sending anyway")
        elif cfg.wait_for_subscribers:
            self._stop.wait(PLANNER_SETTLE_S)  # from its start-up status to its spinning
        tasks = self.one_shot.all()
        t0 = time.monotonic()
        if cfg.via == "service":
            self._submit_goals(tasks, end)
            return
        for rate in (cfg.send_rate_hz, 4 * cfg.send_rate_hz):  # see the module docstring
            for i in range(0, len(tasks), BATCH):
                if self._stop.is_set():
                    return
                for t in tasks[i:i + BATCH]:
                    for _ in range(SEND_TRIES):  # backpressure: the reader catches up
                        if self._send(t, log=False) or self._stop.wait(RETRY_WAIT_S):
                            break
                if rate > 0:  # paced, never catching up in a burst
                    self._stop.wait(BATCH / rate)
        # (acknowledgements come with DDS heartbeats, every few seconds: checked once)
        acked = self._pub.wait_for_all_acked(Duration(seconds=30.0))
        log.info(f"sent {len(tasks)} one-shot tasks twice to {n} reader(s) in "
                 f"{time.monotonic() - t0:.1f} s" + ("" if acked else "; not acknowledged by "
                                                     "every reader within 30 s"))

    def _submit_goals(self, tasks, end: float) -> None:
        """Mode 'goals' via 'service' (own thread): the tasks in batches of ``batch`` per
        call of /planner/submit_tasks, each task answered; the AGVs of tasks the planner
        did not accept, or of a call that went unanswered, are left to the resending on
        the planner's statuses."""
        log, cfg = self.get_logger(), self.cfg
        cli = self.create_client(SubmitTasks, qos.SUBMIT_TASKS_SERVICE)
        while not cli.service_is_ready() and time.monotonic() < end:
            if self._stop.wait(0.1):  # bounded by match_timeout_s
                return
        if not cli.service_is_ready():
            log.error(f"no {qos.SUBMIT_TASKS_SERVICE} service within match_timeout_s; "
                      "is the planner running on this ROS_DOMAIN_ID? (or set via 'topic')")
            return
        t0, states = time.monotonic(), {}
        for i in range(0, len(tasks), cfg.batch):
            part = tasks[i:i + cfg.batch]
            req = SubmitTasks.Request()
            req.tasks = [convert.task_msg(t, self.get_clock().now().nanoseconds * 1e-9)
                         for t in part]
            done = threading.Event()
            fut = cli.call_async(req)
            fut.add_done_callback(lambda _f, ev=done: ev.set())
            if not done.wait(SERVICE_TIMEOUT_S) or fut.result() is None:
                log.warning(f"tasks {i}..{i + len(part) - 1}: no answer within "
                            f"{SERVICE_TIMEOUT_S} s; sent again when a status lacks them")
                continue
            now = time.monotonic()
            for t, m in zip(part, fut.result().answers):
                states[m.state] = states.get(m.state, 0) + 1
                with self._lock:
                    self._sent_at[t.agv_id] = now
            if self._stop.is_set():
                return
        log.info(f"submitted {len(tasks)} one-shot tasks in {time.monotonic() - t0:.1f} s: "
                 f"answers by state {states}")

    def _on_status(self, msg: PlannerStatus) -> None:
        """Send again the task of every AGV the planner planned without it."""
        self._planner_up.set()
        if msg.cycle == 0 or self._thread is None or self._thread.is_alive():
            return
        now = time.monotonic()
        again = [t for t in self.one_shot.missing(list(msg.input_agvs),
                                                   list(msg.input_task_ids))
                 if now - self._sent_at.get(t.agv_id, -1e9) >= RESEND_AFTER_S]
        for t in again:
            self._send(t, log=False)
        if again:
            self.get_logger().warning(
                f"cycle {msg.cycle}: the planner lacked the tasks of {len(again)} AGV(s) "
                f"({[t.agv_id for t in again][:10]}); sent again")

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

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)


def main(args=None) -> int:
    return _node.run(TaskDispatcherNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
