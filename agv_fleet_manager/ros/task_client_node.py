"""``task_client``: submit tasks to the planner and follow them (what a plant's warehouse
system or MES does), from the command line; JSON lines out.

    python -m agv_fleet_manager.ros.task_client --tasks FILE [--via service|topic]
        [--cancel ID ...] [--follow S] [--timeout S]

``FILE``: JSON, a list of tasks or one task per line, each
``{"task_id": ..., "agv_id": "" (a transport order), "stations": [...], "loop": false}`` or
``{"task_id": ..., "agv_id": ..., "route": ...}``; ``-`` reads standard input.
``--via service`` (default) calls ``/planner/submit_tasks`` (one answer per task, in order,
batched by ``--batch``); ``--via topic`` publishes on ``/tasks`` (reliable, latched,
keep-all) and takes the answers from ``/tasks/status``. ``--cancel`` calls
``/planner/cancel_task`` for each id after the submission. Then it follows
``/tasks/status`` for ``--follow`` s (0: until every submitted task is final or rejected)
within ``--timeout`` s.

Out (stdout, one JSON object per line): ``{"event": "answer", ...}`` per task (service),
``{"event": "status", ...}`` per TaskStatus heard, ``{"event": "cancel", ...}`` per cancel,
and last ``{"event": "summary", ...}`` (answers by state, final states, tasks with no
answer). Exit 0 when every task was answered, 1 otherwise, 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

FINAL = {"done", "failed", "cancelled", "rejected"}


def read_tasks(src: str) -> list[dict]:
    """Tasks from a JSON file (a list, or one object per line); ``-``: standard input.

    Raises:
        ValueError: unreadable, or a task that is not an object with a ``task_id``.
    """
    text = sys.stdin.read() if src == "-" else Path(src).read_text()
    text = text.strip()
    if not text:
        return []
    try:
        data = json.loads(text) if text.startswith("[") else [
            json.loads(line) for line in text.splitlines() if line.strip()]
    except json.JSONDecodeError as exc:
        raise ValueError(f"{src}: not JSON ({exc}); give a list of tasks or one per line"
                         ) from None
    for k, t in enumerate(data):
        if not isinstance(t, dict) or not isinstance(t.get("task_id"), str):
            raise ValueError(f"{src}: task {k} is {t!r}; each task is an object with a "
                             "string 'task_id'")
    return data


def _task_msg(t: dict):
    from agv_fleet_msgs.msg import Task

    m = Task()
    m.task_id = t["task_id"]
    m.agv_id = str(t.get("agv_id", ""))
    m.stations = [str(s) for s in t.get("stations", [])]
    m.loop = bool(t.get("loop", False))
    m.route = str(t.get("route", ""))
    return m


def _status(m) -> dict:
    return {"task_id": m.task_id, "state": m.state, "agv_id": m.agv_id, "reason": m.reason,
            "stamp_s": m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="task_client", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", required=True, help="JSON file of tasks ('-': stdin)")
    ap.add_argument("--via", choices=("service", "topic"), default="service")
    ap.add_argument("--batch", type=int, default=1000, help="tasks per service call")
    ap.add_argument("--cancel", nargs="*", default=[], help="task ids to cancel afterwards")
    ap.add_argument("--follow", type=float, default=0.0,
                    help="s to follow /tasks/status (0: until all are final)")
    ap.add_argument("--timeout", type=float, default=60.0, help="s for the whole run")
    ap.add_argument("--quiet", action="store_true", help="no per-event lines, summary only")
    a, ros_args = ap.parse_known_args(argv)
    try:
        tasks = read_tasks(a.tasks)
    except (OSError, ValueError) as exc:
        print(f"task_client: error: {exc}", file=sys.stderr)
        return 2
    if a.batch < 1 or not a.timeout > 0 or a.follow < 0:
        print("task_client: error: --batch must be >= 1, --timeout > 0, --follow >= 0",
              file=sys.stderr)
        return 2

    import rclpy
    from agv_fleet_msgs.msg import TaskStatus
    from agv_fleet_msgs.srv import CancelTask, SubmitTasks

    from . import qos

    rclpy.init(args=["task_client", *ros_args])
    node = rclpy.create_node("task_client")
    out = sys.stdout
    deadline = time.monotonic() + a.timeout
    answers: dict[str, str] = {}
    last: dict[str, str] = {}
    ids = [t["task_id"] for t in tasks]

    def emit(ev: dict) -> None:
        if not a.quiet or ev["event"] == "summary":
            out.write(json.dumps(ev) + "\n")
            out.flush()

    def on_status(m) -> None:
        s = _status(m)
        last[m.task_id] = m.state
        if a.via == "topic" and m.task_id not in answers:
            answers[m.task_id] = m.state  # the first status of a task is its answer
        emit({"event": "status", **s})

    node.create_subscription(TaskStatus, qos.TASK_STATUS_TOPIC, on_status,
                             qos.task_status_qos())

    def spin_until(pred, limit: float) -> bool:
        while time.monotonic() < min(limit, deadline):
            if pred():
                return True
            rclpy.spin_once(node, timeout_sec=0.05)
        return pred()

    ok = True
    try:
        if a.via == "service":
            cli = node.create_client(SubmitTasks, qos.SUBMIT_TASKS_SERVICE)
            if not spin_until(lambda: cli.service_is_ready(), deadline):
                print(f"task_client: error: no {qos.SUBMIT_TASKS_SERVICE} service within "
                      f"{a.timeout} s; is the planner running on this ROS_DOMAIN_ID?",
                      file=sys.stderr)
                return 1
            for i in range(0, len(tasks), a.batch):
                req = SubmitTasks.Request()
                req.tasks = [_task_msg(t) for t in tasks[i:i + a.batch]]
                fut = cli.call_async(req)
                if not spin_until(fut.done, deadline):
                    break
                for m in fut.result().answers:
                    answers[m.task_id] = m.state
                    emit({"event": "answer", **_status(m)})
        else:
            pub = node.create_publisher(_task_msg({"task_id": ""}).__class__, qos.TASK_TOPIC,
                                        qos.task_qos())
            spin_until(lambda: pub.get_subscription_count() > 0, deadline)
            for t in tasks:
                pub.publish(_task_msg(t))
            spin_until(lambda: all(i in answers for i in ids), deadline)
        if a.cancel:
            cc = node.create_client(CancelTask, qos.CANCEL_TASK_SERVICE)
            spin_until(lambda: cc.service_is_ready(), deadline)
            for tid in a.cancel:
                req = CancelTask.Request()
                req.task_id, req.reason = tid, "cancelled by task_client"
                fut = cc.call_async(req)
                if spin_until(fut.done, deadline):
                    r = fut.result()
                    emit({"event": "cancel", "ok": bool(r.ok), **_status(r.status)})
        if a.follow > 0:
            spin_until(lambda: False, time.monotonic() + a.follow)
        else:
            spin_until(lambda: all(last.get(i, answers.get(i)) in FINAL for i in ids),
                       deadline)
    finally:
        by: dict[str, int] = {}
        for s in answers.values():
            by[s] = by.get(s, 0) + 1
        finals: dict[str, int] = {}
        for i in ids:
            s = last.get(i, answers.get(i, "none"))
            finals[s] = finals.get(s, 0) + 1
        missing = [i for i in ids if i not in answers]
        ok = not missing
        emit({"event": "summary", "tasks": len(tasks), "answered": len(answers),
              "answers": by, "states": finals, "unanswered": missing[:20],
              "unanswered_count": len(missing), "statuses_heard": len(last)})
        node.destroy_node()
        rclpy.try_shutdown()
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
