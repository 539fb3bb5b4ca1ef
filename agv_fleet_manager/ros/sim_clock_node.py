"""The ``sim_clock`` node: a lockstep /clock (rosgraph_msgs/Clock) for ``use_sim_time`` runs.

Plant time advances in steps of ``step_s`` as soon as the AGVs have reported each instant
and, every ``sync_period_s``, the planner has published that cycle's status: faster than real
time when the nodes keep up (optionally capped by ``max_real_time_factor``), never ahead of
them. This is a simulation device, honest about it: a plant runs on wall time. With
``sync_commands`` a cycle also waits until every AGV has its route command: a state after
it (see :mod:`agv_fleet_manager.ros.lockstep`, the logic). While the planner's status says
it has not heard from AGVs that the clock hears (DDS has not matched them yet: at start-up,
after a planner restart), plant time runs no faster than wall time. The node itself runs on
wall time.
"""

from __future__ import annotations

import threading
import time

from agv_fleet_msgs.msg import AgvState, PlannerStatus
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from ..core.plant import load_plant
from . import _node, convert, qos
from .config import CLOCK_PARAMS, clock_config_from_params, resolve_plant_file
from .lockstep import LockstepClock, PendingAgvs, commanded_agvs, planner_unheard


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
        self._commanded: set[str] | None = None  # by the newest status's cycle
        self._unheard: list[str] = []  # AGVs we hear that the newest status has not heard
        self._at_newest: dict[str, int] = {}  # states seen per AGV at its newest stamp
        self._pending = PendingAgvs()  # wake-up filter
        self._t_states = self._t_status = None  # when this instant's states / status came
        self._prof = {"steps": 0, "wall_s": 0.0, "states_s": 0.0, "planner_s": 0.0,
                      "commands_s": 0.0, "cycles": 0}
        # Per-AGV subscriptions without rclpy's default QoS-event handlers: each handler is
        # one more entity in every wait set the executor builds (per message, on a big fleet).
        quiet = SubscriptionEventCallbacks(use_default_callbacks=False)
        for a in self.cfg.agv_ids:
            self.create_subscription(AgvState, qos.state_topic(self.cfg.agv_topic_prefix, a),
                                     lambda m, a=a: self._on_state(m, a),
                                     qos.state_every_reader_qos(), event_callbacks=quiet)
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
            old = self._stamps.get(a, -1e18)
            if t > old + 1e-9:
                self._stamps[a], self._at_newest[a] = t, 1
            elif t > old - 1e-9:
                self._at_newest[a] = self._at_newest.get(a, 0) + 1
            if self._pending.update(a, self._stamps[a], self._at_newest[a]):
                if self._t_states is None:
                    self._t_states = time.monotonic()
                self._cv.notify_all()

    def _on_status(self, msg: PlannerStatus) -> None:
        """Note the planner's newest cycle."""
        t = convert.time_to_s(msg.header.stamp)
        with self._cv:
            self._status_seen = True
            newest = msg.cycle > 0 and t >= (self._status_stamp or -1e18)
            if newest or msg.cycle == 0:  # cycle 0: a planner (re)starting
                # (its start-up status says nothing of its inputs: [] until its first cycle)
                self._unheard = planner_unheard(
                    list(msg.input_agvs), list(msg.input_state_stamps_s),
                    self.logic.live(self.now_s, self._stamps)) or []
            if newest:
                self._status_stamp = t
                self._t_status = time.monotonic()
                if self.cfg.sync_commands:
                    self._commanded = commanded_agvs(
                        int(msg.agv_count), msg.backend, list(msg.input_agvs),
                        list(msg.input_state_stamps_s))
                    if self._commanded is None:
                        self.get_logger().warning(
                            f"cycle {msg.cycle}: cannot tell which AGVs got a command "
                            f"({msg.agv_count} commands); not waiting for them this cycle",
                            throttle_duration_sec=60.0)
                    elif abs(t - self.now_s) < 1e-6:
                        self._pending.commanded(self._commanded, self._stamps,
                                                self._at_newest)
            self._cv.notify_all()

    def _missing(self, t: float, present: bool) -> list[str]:
        """What instant ``t`` still waits for (under the lock)."""
        commanded = None
        if self.cfg.sync_commands and self._status_stamp is not None \
                and self._status_stamp >= t - 1e-6:
            commanded = self._commanded
        return self.logic.missing(t, self._stamps, self._status_stamp, present,
                                  commanded=commanded, states_at_t=self._at_newest)

    def _publish(self, t: float) -> None:
        m = Clock()
        m.clock = convert.s_to_time(t)
        self._pub.publish(m)

    def _loop(self) -> None:
        try:
            self._run()
        except Exception:
            if self._stop.is_set() or not self.context.ok():
                return  # shutting down (SIGTERM): the context went first
            raise

    def _run(self) -> None:
        log = self.get_logger()
        cfg = self.cfg
        t_end = time.monotonic() + cfg.startup_timeout_s
        while not self._stop.is_set():
            self._publish(self.now_s)
            subs = self.count_subscribers(qos.CLOCK_TOPIC)
            with self._cv:
                miss = self.logic.startup_missing(self._stamps, self._status_seen, subs,
                                                  unheard=self._unheard)
                if not miss:
                    break
                if time.monotonic() > t_end:
                    log.warning(f"starting without {', '.join(miss)} (startup_timeout_s)")
                    break
                self._cv.wait(0.25)
        log.info(f"lockstep clock from {self.now_s} s in steps of {cfg.step_s} s")
        wall0, plant0 = time.monotonic(), self.now_s
        paced: tuple[float, float] | None = None  # (wall, plant) since the planner is deaf
        for t in self.logic.times():
            if self._stop.is_set():
                return
            due = self.logic.plan_due(t)
            present = not due or self.count_publishers(qos.STATUS_TOPIC) > 0
            with self._cv:
                self.now_s = t
                self._pending.start(t, self.logic.live(t, self._stamps), self._stamps,
                                    self._at_newest)
                self._t_states = None if self._pending.pending else time.monotonic()
                self._t_status = None
                t0 = time.monotonic()
            self._publish(t)
            wait_s = cfg.plan_wait_timeout_s if due else cfg.wait_timeout_s
            deadline = t0 + wait_s
            with self._cv:
                check = True
                while not self._stop.is_set():
                    if check or not self._pending.pending:  # else: not complete yet
                        miss = self._missing(t, present)
                        if not miss:
                            break
                    left = deadline - time.monotonic()
                    if left <= 0:
                        log.warning(f"t = {t:.3f} s: advancing without {', '.join(miss)} "
                                    f"after {wait_s} s")
                        break
                    check = not self._cv.wait(min(left, 0.25))
                    if check:
                        self._publish(t)  # /clock is best-effort: say it again
                self._profile(t0, due)
            if cfg.max_real_time_factor > 0:
                ahead = (t - plant0) / cfg.max_real_time_factor - (time.monotonic() - wall0)
                if ahead > 0:
                    self._stop.wait(ahead)
            paced = self._pace_for_planner(t, paced)
        log.info(f"end time {cfg.end_time_s} s reached; the clock stays there")

    def _pace_for_planner(self, t: float, paced: tuple[float, float] | None
                          ) -> tuple[float, float] | None:
        """After instant ``t``: while the planner's newest status says it has not heard from
        AGVs that we hear, wait so that plant time runs no faster than wall time from then on
        (its readers match theirs on wall time; the planner holds every AGV until it has
        heard them all). Returns the new pacing start (None: not pacing)."""
        with self._cv:
            unheard = list(self._unheard)
        if not unheard:
            if paced is not None:
                self.get_logger().info(f"t = {t:.3f} s: the planner hears every AGV; full "
                                       "speed again")
            return None
        if paced is None:
            paced = (time.monotonic(), t)
            more = f" and {len(unheard) - 10} more" if len(unheard) > 10 else ""
            self.get_logger().warning(
                f"t = {t:.3f} s: the planner has not heard from {', '.join(unheard[:10])}"
                f"{more} yet (not matched by DDS yet, or their states do not reach it): "
                "plant time runs no faster than wall time until it has")
        self._stop.wait(self.logic.pace(t, paced, time.monotonic()))
        return paced

    def _profile(self, t0: float, due: bool) -> None:
        """Where the lockstep waits (under the lock), logged after 10, 50, then every 100
        steps: wall s per step until the AGVs' states were in, then (cycles) until the
        planner's status, then until the commands and the states after them."""
        p, end = self._prof, time.monotonic()
        p["steps"] += 1
        p["wall_s"] += end - t0
        states = min(self._t_states or end, end)
        p["states_s"] += states - t0
        if due:
            status = min(max(self._t_status or end, states), end)
            p["cycles"] += 1
            p["planner_s"] += status - states
            p["commands_s"] += end - status
        if p["steps"] in (10, 50) or p["steps"] % 100 == 0:
            n, c = p["steps"], max(p["cycles"], 1)
            self.get_logger().info(
                f"lockstep profile, {n} steps: {p['wall_s'] / n:.3f} s/step wall; AGV states "
                f"{p['states_s'] / n:.3f} s/step, planner {p['planner_s'] / c:.3f} s/cycle, "
                f"commands and states after them {p['commands_s'] / c:.3f} s/cycle")

    def close(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        self._thread.join(timeout=5.0)


def main(args=None) -> int:
    return _node.run(SimClockNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
