"""The ``fleet_monitor`` node: watches the fleet independently and speaks JSON lines.

It subscribes to every AGV's state and route commands, the planner's status and
/diagnostics, feeds :class:`agv_fleet_manager.ros.fleet_observer.FleetObserver` (safety
distance, collisions, working rate, waiting per cell) and prints one JSON object per line on
stdout: ``ready``, ``status``, ``command``, ``diagnostics``, ``state`` (if ``emit_states``),
``param_result``, ``watching`` (once it has a state from every AGV), ``tasks`` (with
``goals``: once it has seen a task on ``/tasks`` for every AGV, and with every further round
of them), ``report`` (with ``final: true`` at the end of ``duration_s``, or with
``stop_at_goals`` once every AGV stands at its goal; the window starts at the first motion
command, or with ``watch_commands`` false, which drops the command subscriptions, at the
first cycle that planned every AGV). With ``goals`` the reports carry each AGV's arrival for
good at its goal, sum of costs and makespan
(:meth:`~agv_fleet_manager.ros.fleet_observer.FleetObserver.goal_report`).

It also reads JSON commands on stdin (for tests and scripts):
``{"cmd": "set_param", "node": "/planner", "name": "solver", "value": "highs"}``,
``{"cmd": "publish_state", "topic": "/agv/x/state", "agv_id": "x", "x": 1.0, "y": 2.0,
"speed_mps": 0.0}`` (stamp: the newest instant seen, or ``stamp``; any field may be NaN to
test bad input; it waits up to
``match_timeout_s`` until every reader of the topic, and at least ``min_subscribers``,
has matched),
``{"cmd": "emit_states", "on": true}``, ``{"cmd": "report"}`` and ``{"cmd": "quit"}``.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import rclpy
from agv_fleet_msgs.msg import AgvState, PlannerStatus, RouteCommand, Task
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import SetParameters
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core.cells import CellGraph
from ..core.plant import load_plant
from . import _node, convert, qos
from .config import MONITOR_PARAMS, monitor_config_from_params, resolve_plant_file
from .fleet_observer import FleetObserver
from .task_feeds import goal_node


class FleetMonitorNode(Node):
    def __init__(self, node_name: str = "fleet_monitor", out=None, **kwargs):
        super().__init__(node_name, **kwargs)
        vals = _node.declare(self, MONITOR_PARAMS)
        self.plant = load_plant(resolve_plant_file(vals["plant_file"]))
        self.cfg = monitor_config_from_params(vals, [f.agv_id for f in self.plant.fleet])
        cells = CellGraph(self.plant, self.plant.params.speed_mps * self.cfg.dt_s)
        goals = {a: self.plant.xy(goal_node(self.plant, g)) for a, g in self.cfg.goals}
        self.obs = FleetObserver(self.plant, cells, self.cfg.agv_ids, self.cfg.dt_s,
                                 self.plant.params.safety_distance_m,
                                 self.plant.params.agv_length_m, goals=goals,
                                 substeps=self.cfg.substeps)
        self._tasks_seen: dict[str, int] = {}  # AGV -> how many times its task was seen
        self._out = out or sys.stdout
        self._lock = threading.Lock()
        self._latest: dict[str, float] = {}
        self._done = False
        self._emit_states = self.cfg.emit_states
        p = self.cfg.agv_topic_prefix
        # Per-AGV entities without rclpy's default QoS-event handlers (each one more entity
        # in every wait set the executor builds, per message, on a big fleet).
        quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
        for a in self.cfg.agv_ids:
            self.create_subscription(AgvState, qos.state_topic(p, a), self._on_state,
                                     qos.state_every_reader_qos(), event_callbacks=quiet)
            if self.cfg.watch_commands:
                self.create_subscription(RouteCommand, qos.command_topic(p, a),
                                         self._on_command, qos.command_qos(),
                                         event_callbacks=quiet)
        self.create_subscription(PlannerStatus, qos.STATUS_TOPIC, self._on_status,
                                 qos.status_qos())
        self.create_subscription(DiagnosticArray, qos.DIAGNOSTICS_TOPIC, self._on_diag,
                                 qos.diagnostics_qos())
        if self.cfg.goals:  # room for every AGV's task in the queue (a fleet's burst)
            tq = qos.task_qos()
            tq.depth = max(tq.depth, 2 * len(self.cfg.agv_ids))
            self.create_subscription(Task, qos.TASK_TOPIC, self._on_task, tq)
        # Writers for injecting states (tests), made now: DDS matching is not instantaneous
        # or symmetric, and a best-effort reader drops samples of a writer it has not matched.
        quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)
        self._state_pubs: dict[str, object] = {
            qos.state_topic(p, a): self.create_publisher(AgvState, qos.state_topic(p, a),
                                                         qos.state_writer_qos(),
                                                         event_callbacks=quiet_pub)
            for a in (self.cfg.agv_ids if self.cfg.state_writers else ())}
        self._param_clients: dict[str, object] = {}
        self._idle = threading.Event()  # never set: a sleep the executor can't be stuck in
        self._stdin = threading.Thread(target=self._read_stdin, name="monitor-stdin",
                                       daemon=True)
        self._stdin.start()
        self.emit({"event": "ready", "agvs": list(self.cfg.agv_ids)})

    def emit(self, obj: dict) -> None:
        with self._lock:
            self._out.write(json.dumps(_node.json_clean(obj)) + "\n")
            self._out.flush()

    # -- subscriptions --------------------------------------------------------------------

    def _on_state(self, m: AgvState) -> None:
        """Record a state (safety and working rate are checked per instant)."""
        t = convert.time_to_s(m.header.stamp)
        x, y = float(m.pose.position.x), float(m.pose.position.y)
        watching = False
        with self._lock:
            self.obs.add_state(m.agv_id, t, x, y)
            if m.agv_id in self._latest:
                self._latest[m.agv_id] = max(t, self._latest[m.agv_id])
            elif m.agv_id in self.obs.steps:
                self._latest[m.agv_id] = t
                if len(self._latest) == len(self.cfg.agv_ids):
                    watching = True
        if watching:
            self.emit({"event": "watching", "agvs": sorted(self._latest)})
        if self._emit_states:
            self.emit({"event": "state", "agv": m.agv_id, "t": t, "x": x, "y": y,
                       "speed": m.speed_mps, "status": m.status, "cell": m.cell})
        self._maybe_finish()

    def _on_command(self, m: RouteCommand) -> None:
        """Record a command; the first one starts the measured window."""
        t = convert.time_to_s(m.header.stamp)
        valid = convert.time_to_s(m.valid_for)
        with self._lock:
            if self.obs.window is None and not m.hold:  # measure from the first motion
                self.obs.set_window(t, self.cfg.duration_s or 1e12)
            self.obs.add_command(m.agv_id, t, valid, [int(w.cell) for w in m.waypoints],
                                 m.plan_id)
        if self.cfg.emit_commands:
            self.emit({"event": "command", "agv": m.agv_id, "t": t, "plan_id": m.plan_id,
                       "valid_for": valid, "hold": m.hold, "n": len(m.waypoints),
                       "cells": [int(w.cell) for w in m.waypoints]})

    def _on_task(self, m: Task) -> None:
        """Note which AGVs have a task: with goals, ``tasks`` (``rounds``: how many times
        each has been sent at least) once every one has, and again with every round."""
        with self._lock:
            if m.agv_id not in self.obs.goal_xy:
                return
            n = self._tasks_seen[m.agv_id] = self._tasks_seen.get(m.agv_id, 0) + 1
            rounds = min(self._tasks_seen.values()) if len(self._tasks_seen) == len(
                self.obs.goal_xy) else 0
            new_round = rounds == n  # this one completed a round
        if rounds and new_round:
            self.emit({"event": "tasks", "n": len(self._tasks_seen), "rounds": rounds})

    def _on_status(self, m: PlannerStatus) -> None:
        t = convert.time_to_s(m.header.stamp)
        with self._lock:
            if m.cycle > 0:
                self.obs.add_status(t, m.cycle, m.backend, m.solve_time_s, m.fallback,
                                    list(m.stale_agvs), m.message)
                planned = set(m.input_agvs) >= set(self.cfg.agv_ids)
                complete = planned and not m.stale_agvs and all(m.input_task_ids)
                self.obs.note_cycle(m.cycle_instant_s, complete)
                if complete and self.obs.window is None and not self.cfg.watch_commands:
                    self.obs.set_window(m.cycle_instant_s, self.cfg.duration_s or 1e12)
            extra = {}
            if self.obs.goal_xy:
                extra = {"at_goal": self.obs.n_at_goal(),
                         "without_task": [a for a, tid in zip(m.input_agvs, m.input_task_ids)
                                          if not tid][:20]}
        self.emit({"event": "status", "t": t, "cycle": m.cycle, "backend": m.backend,
                   "solve_time_s": m.solve_time_s, "feasible": m.feasible,
                   "fallback": m.fallback, "working_rate": m.working_rate,
                   "agv_count": m.agv_count, "stale": list(m.stale_agvs),
                   "message": m.message, "instant": m.cycle_instant_s, **extra})

    def _on_diag(self, m: DiagnosticArray) -> None:
        for s in m.status:
            self.emit({"event": "diagnostics", "name": s.name, "level": int.from_bytes(
                bytes(s.level), "little") if isinstance(s.level, bytes) else int(s.level),
                "message": s.message, "values": {kv.key: kv.value for kv in s.values}})

    def _maybe_finish(self) -> None:
        if self._done:
            return
        if self.cfg.stop_at_goals and self.obs.all_at_goal_s is not None:
            with self._lock:
                self._done = True
        else:
            if not self.cfg.duration_s or self.obs.window is None:
                return
            end = self.obs.window[1]
            with self._lock:
                if len(self._latest) < len(self.cfg.agv_ids) or \
                        min(self._latest.values()) < end:
                    return
                self._done = True
        self.report(final=True)
        rclpy.try_shutdown()

    def report(self, final: bool = False) -> None:
        with self._lock:
            if final:
                self.obs.finish()
            rep = self.obs.report()
        rep.update(event="report", final=final)
        self.emit(rep)

    # -- stdin commands -------------------------------------------------------------------

    def _read_stdin(self) -> None:
        for line in sys.stdin:
            line = line.strip()
            if not line:
                continue
            try:
                self._command(json.loads(line))
            except Exception as exc:  # a bad command line is reported, not fatal
                self.emit({"event": "error", "line": line, "error": f"{type(exc).__name__}: "
                                                                   f"{exc}"})
        # stdin closed: nothing more to be told

    def _command(self, c: dict) -> None:
        kind = c.get("cmd")
        if kind == "emit_states":
            self._emit_states = bool(c.get("on", True))
            self.emit({"event": "emit_states", "on": self._emit_states})
        elif kind == "report":
            self.report()
        elif kind == "quit":
            self.report(final=True)
            rclpy.try_shutdown()
        elif kind == "publish_state":
            self._publish_state(c)
        elif kind == "set_param":
            self._set_param(c)
        else:
            raise ValueError(f"unknown cmd {kind!r}; use set_param, publish_state, "
                             "emit_states, report, quit")

    def _publish_state(self, c: dict) -> None:
        """Inject an AgvState (tests): on ``c['topic']``, once its readers have matched."""
        topic = c["topic"]
        pub = self._state_pubs.get(topic)
        if pub is None:
            pub = self._state_pubs[topic] = self.create_publisher(
                AgvState, topic, qos.state_writer_qos())
        # A new writer must be matched by every reader in the graph first, or a volatile
        # reader (the planner's) never sees the sample.
        want = int(c.get("min_subscribers", 1))
        deadline = time.monotonic() + float(c.get("match_timeout_s", 10.0))
        while time.monotonic() < deadline and pub.get_subscription_count() < max(
                want, self.count_subscribers(topic)):
            self._idle.wait(0.05)  # this stdin thread only; bounded by the deadline
        m = AgvState()
        # Stamp: the newest instant seen (our own /clock may lag the fleet's states; an
        # older stamp would be dropped by the planner as out of order).
        with self._lock:
            newest = max(self._latest.values(), default=0.0)
        now = max(self.get_clock().now().nanoseconds * 1e-9, newest)
        m.header.stamp = convert.s_to_time(float(c.get("stamp", now)))
        m.header.frame_id = "map"
        m.agv_id = c.get("agv_id", "")
        m.pose.position.x = float(c.get("x", 0.0))
        m.pose.position.y = float(c.get("y", 0.0))
        m.pose.orientation.w = 1.0
        m.speed_mps = float(c.get("speed_mps", 0.0))
        pub.publish(m)
        self.emit({"event": "published", "topic": topic})

    def _set_param(self, c: dict) -> None:
        """Set a parameter of another node (``c['node']``) through its service; the answer
        comes as a ``param_result`` event."""
        node = c.get("node", "/planner")
        cli = self._param_clients.get(node)
        if cli is None:
            cli = self._param_clients[node] = self.create_client(SetParameters,
                                                           f"{node}/set_parameters")
        if not cli.wait_for_service(timeout_sec=5.0):
            self.emit({"event": "param_result", "name": c["name"], "successful": False,
                       "reason": f"no parameter service on {node}"})
            return
        req = SetParameters.Request()
        req.parameters = [Parameter(c["name"], value=c["value"]).to_parameter_msg()]
        fut = cli.call_async(req)

        def done(f, name=c["name"], value=c["value"]):
            r = f.result().results[0]
            self.emit({"event": "param_result", "name": name, "value": value,
                       "successful": r.successful, "reason": r.reason})

        fut.add_done_callback(done)


def main(args=None) -> int:
    return _node.run(FleetMonitorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
