"""The ``replay_driver`` node: feeds one planner epoch of a recorded bag to a live planner.

Used by ``agv-fleet replay BAG --live`` (:func:`agv_fleet_manager.ros.live_bags.replay_live`),
which starts a fresh ``planner`` node (``use_sim_time``) and this node for each planner epoch
of the bag. Lockstep, cycle by cycle: publish the recorded tasks and AGV states the recorded
planner had heard by that cycle (:class:`~agv_fleet_manager.bags.replay.InputFeed`; the very
CDR bytes from the bag; each task until the planner has answered it on ``/tasks/status``),
then ``/clock`` = the cycle's instant, then wait (bounded) for the
planner's status of that cycle and its route commands. Each cycle is printed to stdout as one
JSON line (``{"event": "cycle", ...}``); the parent compares and checks them. The node runs
on wall time; it publishes ``/clock`` only at cycle instants, so the planner's timer fires
exactly there.

Ends by itself: after the epoch's last cycle (``{"event": "done"}``), or when discovery or a
cycle takes longer than its timeout (``{"event": "error", ...}``, exit status 1).
"""

from __future__ import annotations

import json
import sys
import threading
import time

from rclpy.node import Node

from ..bags.io import typestore
from ..bags.replay import InputFeed, parse_bag
from . import _node, convert, qos
from .config import ParamSpec

DRIVER_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("bag_path", "", "the recorded bag", "str"),
    ParamSpec("plant_file", "", "plant to replay on ('' = the recorded one)", "str"),
    ParamSpec("epoch", 0, "planner epoch of the bag to feed (0, then +1 per restart)", "int"),
    ParamSpec("discovery_timeout_s", 60.0, "wall s to wait for the planner's topics", "float"),
    ParamSpec("cycle_timeout_s", 30.0, "wall s to wait for one cycle's status", "float"),
    ParamSpec("command_wait_s", 2.0, "wall s to wait for a cycle's commands after its status",
              "float"),
    ParamSpec("task_answer_s", 1.0, "wall s to wait for the planner's answer to a task before "
              "sending it again (it answers a task it knows with its state)", "float"),
)


def emit(event: dict) -> None:
    sys.stdout.write(json.dumps(event) + "\n")
    sys.stdout.flush()


class ReplayDriverNode(Node):
    def __init__(self, node_name: str = "replay_driver", **kwargs):
        super().__init__(node_name, **kwargs)
        from agv_fleet_msgs.msg import AgvState, PlannerStatus, RouteCommand, Task, TaskStatus
        from rosgraph_msgs.msg import Clock

        v = _node.declare(self, DRIVER_PARAMS)
        self.v = v
        self.data = parse_bag(v["bag_path"], v["plant_file"] or None)
        if not 0 <= v["epoch"] < len(self.data.epochs):
            raise ValueError(f"epoch {v['epoch']} is not in the bag (it has "
                             f"{len(self.data.epochs)} planner epoch(s): 0..)")
        self.epoch = self.data.epochs[v["epoch"]]
        meta = self.data.meta
        self.prefix = meta.get("planner", {}).get("agv_topic_prefix", "/agv")
        self.ids = [f.agv_id for f in self.data.plant.fleet]
        self._ts = typestore()
        self._Clock = Clock
        self._state_pubs = {a: self.create_publisher(AgvState, qos.state_topic(self.prefix, a),
                                                     qos.state_writer_qos()) for a in self.ids}
        self._task_pub = self.create_publisher(Task, qos.TASK_TOPIC, qos.task_qos())
        self._clock_pub = self.create_publisher(Clock, qos.CLOCK_TOPIC, qos.clock_qos())
        self._cv = threading.Condition()
        self._status: dict[int, object] = {}
        self._cmds: dict[int, list] = {}
        self._answered: set[str] = set()  # task ids the planner has answered
        for a in self.ids:
            self.create_subscription(RouteCommand, qos.command_topic(self.prefix, a),
                                     self._on_command, qos.command_qos())
        self.create_subscription(PlannerStatus, qos.STATUS_TOPIC, self._on_status,
                                 qos.status_qos())
        self.create_subscription(TaskStatus, qos.TASK_STATUS_TOPIC, self._on_task_status,
                                 qos.task_status_qos())
        self._thread = threading.Thread(target=self._run, name="replay-driver", daemon=True)
        self._thread.start()

    # -- callbacks --------------------------------------------------------------------------

    def _on_status(self, m) -> None:
        with self._cv:
            self._status[int(m.cycle)] = m
            self._cv.notify_all()

    def _on_task_status(self, m) -> None:
        with self._cv:
            self._answered.add(m.task_id)
            self._cv.notify_all()

    def _on_command(self, m) -> None:
        c = convert.command_spec_from_msg(m)
        with self._cv:
            self._cmds.setdefault(int(c.plan_id), []).append(c)
            self._cv.notify_all()

    # -- the lockstep loop (own thread) -----------------------------------------------------

    def _wait(self, pred, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        with self._cv:
            while not pred():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(min(left, 0.1))  # 0.1: also re-check graph counts
        return True

    def _matched(self) -> bool:
        pubs = [*self._state_pubs.values(), self._task_pub, self._clock_pub]
        if any(p.get_subscription_count() < 1 for p in pubs):
            return False
        topics = [qos.command_topic(self.prefix, a) for a in self.ids] + [qos.STATUS_TOPIC]
        return all(self.count_publishers(t) >= 1 for t in topics) and 0 in self._status

    def _give_tasks(self, tasks, cycle: int, t: float) -> bool:
        """Publish the cycle's tasks and wait (bounded: ``cycle_timeout_s``) until the planner
        has answered each: its executor may take them one by one, and a timer that fired
        before the last would plan that AGV without its task (a replay that depends on
        wall-clock timing). A task not answered within ``task_answer_s`` is sent again. False
        (error emitted) when an answer does not come."""
        v = self.v
        end = time.monotonic() + v["cycle_timeout_s"]
        todo = list(tasks)
        while todo:
            for _, _, msg in todo:
                self._task_pub.publish(bytes(self._ts.serialize_cdr(msg, msg.__msgtype__)))
            ids = [task.task_id for _, task, _ in todo]
            self._wait(lambda ids=ids: all(i in self._answered for i in ids),
                       min(v["task_answer_s"], max(0.0, end - time.monotonic())))
            with self._cv:
                todo = [e for e in todo if e[1].task_id not in self._answered]
            if todo and time.monotonic() >= end:
                emit({"event": "error", "error": f"the planner did not answer task(s) "
                      f"{[e[1].task_id for e in todo]} of cycle {cycle} (t = {t} s) within "
                      f"{v['cycle_timeout_s']} s"})
                return False
        return True

    def _run(self) -> None:
        try:
            self._drive()
        except Exception as exc:  # noqa: BLE001 - reported to the parent, then exit
            emit({"event": "error", "error": f"{type(exc).__name__}: {exc}"})
        finally:
            self.context.try_shutdown()

    def _drive(self) -> None:
        v, ep = self.v, self.epoch
        if not self._wait(self._matched, v["discovery_timeout_s"]):
            emit({"event": "error", "error": "the planner's topics were not matched within "
                  f"{v['discovery_timeout_s']} s (is the planner running on this "
                  "ROS_DOMAIN_ID?)"})
            return
        emit({"event": "matched", "epoch": ep.index})
        feed = InputFeed(self.data, ep)
        held: dict[str, str] = {}  # task id per AGV given so far
        cycles = sorted(set(ep.status) | set(ep.cmds))
        for cycle in cycles:
            st = ep.status.get(cycle)
            rec = ep.cmds.get(cycle)
            t = (getattr(st, "cycle_instant_s", 0.0) if st is not None else 0.0) or (
                rec[0].stamp_s if rec else None)
            if t is None:
                continue
            tasks, states = feed.due(t, st, lambda a: held.get(a, ""))
            for _, task, _msg in tasks:
                held[task.agv_id] = task.task_id
            if not self._give_tasks(tasks, cycle, t):
                return
            last = None
            for _, a, r, msg in states:
                if last is not None and r.stamp_s != last:
                    time.sleep(0.002)  # one instant at a time: the planner keeps the last 5
                last = r.stamp_s
                self._state_pubs[a].publish(
                    bytes(self._ts.serialize_cdr(msg, msg.__msgtype__)))
            time.sleep(0.01)
            self._clock_pub.publish(self._Clock(clock=convert.s_to_time(t)))
            if not self._wait(lambda c=cycle: c in self._status, v["cycle_timeout_s"]):
                emit({"event": "error", "error": f"no status for cycle {cycle} (t = {t} s) "
                      f"within {v['cycle_timeout_s']} s"})
                return
            got = self._status[cycle]
            n = int(got.agv_count) if got.backend != "previous" else 0
            self._wait(lambda c=cycle, n=n: len(self._cmds.get(c, ())) >= n,
                       v["command_wait_s"])
            with self._cv:
                cmds = list(self._cmds.get(cycle, ()))
            emit({"event": "cycle", "epoch": ep.index, "cycle": cycle, "t": t,
                  "status": {"cycle": int(got.cycle), "backend": got.backend,
                             "fallback": got.fallback, "solve_time_s": got.solve_time_s,
                             "agv_count": int(got.agv_count), "feasible": bool(got.feasible),
                             "cycle_instant_s": got.cycle_instant_s},
                  "commands": [{"agv_id": c.agv_id, "plan_id": c.plan_id,
                                "stamp_s": c.stamp_s, "valid_for_s": c.valid_for_s,
                                "hold": c.hold, "frame_id": c.frame_id,
                                "waypoints": [[w.stamp_s, w.x, w.y, w.cell]
                                              for w in c.waypoints]} for c in cmds]})
        emit({"event": "done", "epoch": ep.index, "cycles": len(cycles)})


def main(args=None) -> int:
    return _node.run(ReplayDriverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
