"""The planner's task interface over loopback DDS (issue 15 item 3, issue 16 item 4): the
``submit_tasks`` service and the ``/tasks`` topic each take 10 000 tasks at once and answer
every one (on the service's reply and on ``/tasks/status``), bad tasks are rejected with the
reason, cancel answers. The planner and the client (``task_client``, what a plant system
would run) are separate processes on a private ROS_DOMAIN_ID."""

from __future__ import annotations

import json
import os
import subprocess
import time

import pytest

from agv_fleet_manager.ros import env as ros_env
from agv_fleet_manager.ros import processes

from .conftest import PAPER

DOMAIN = int(os.environ.get("AGV_TEST_TASK_DOMAIN_ID", 60 + os.getpid() % 40))
N = 10_000
STATIONS = ["dock1", "dock2", "dock3", "dock4"]


@pytest.fixture(scope="module")
def planner(tmp_path_factory):
    env = ros_env.ros_environment(DOMAIN)
    why = ros_env.ros_import_problem(env)
    if why:
        pytest.skip(why)
    fleet = processes.Fleet(log_dir=tmp_path_factory.mktemp("task_iface"))
    fleet.start("planner", ros_env.node_command(
        "planner_node", *processes.ros_params(plant_file=str(PAPER), solver="greedy",
                                              period_s=1.0, deadline_s=0.8, time_limit_s=0.5,
                                              require_all_agvs=False)), env)
    yield env, fleet
    fleet.stop()


def _orders(prefix: str, n: int) -> list[dict]:
    return [{"task_id": f"{prefix}{k:05d}", "agv_id": "",
             "stations": [STATIONS[k % 4], STATIONS[(k + 1) % 4]], "loop": False}
            for k in range(n)]


def _client(env, fleet, tmp_path, tasks, *args, timeout_s=240.0) -> list[dict]:
    f = tmp_path / f"tasks_{time.monotonic_ns()}.json"
    f.write_text(json.dumps(tasks))
    cmd = [*ros_env.node_command("task_client_node")[:3], "--tasks", str(f), *args]
    try:
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        log = processes.log_tail(fleet.procs[0].log)
        pytest.fail(f"task_client ran past {timeout_s} s\n{log}")
    lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
    assert lines and lines[-1]["event"] == "summary", (
        f"rc {r.returncode}\n{r.stderr[-2000:]}\n{processes.log_tail(fleet.procs[0].log)}")
    return lines


def test_ten_thousand_tasks_through_the_service_are_each_answered(planner, tmp_path):
    env, fleet = planner
    tasks = _orders("svc", N) + [
        {"task_id": "bad-station", "agv_id": "", "stations": ["dock1", "mars"]},
        {"task_id": "bad-agv", "agv_id": "agv99", "stations": ["dock1"]},
        {"task_id": "svc00000", "agv_id": "", "stations": ["dock3", "dock4"]},  # id reused
    ]
    lines = _client(env, fleet, tmp_path, tasks, "--follow", "1", "--quiet")
    s = lines[-1]
    # the summary counts distinct ids: the reused one is answered (rejected) besides its first
    assert s["answered"] == N + 2 and s["unanswered_count"] == 0, s
    assert s["answers"]["accepted"] == N - 1 and s["answers"]["rejected"] == 3, s
    # each answer says why, naming the bad value
    lines = _client(env, fleet, tmp_path, tasks[-3:], "--follow", "1")
    ans = {x["task_id"]: x for x in lines if x["event"] == "answer"}
    assert "mars" in ans["bad-station"]["reason"]
    assert "agv99" in ans["bad-agv"]["reason"]
    assert "duplicate id" in ans["svc00000"]["reason"] or "already" in ans["svc00000"]["reason"]


def test_ten_thousand_tasks_on_the_topic_are_each_answered_on_the_status_topic(planner,
                                                                              tmp_path):
    env, fleet = planner
    lines = _client(env, fleet, tmp_path, _orders("top", N), "--via", "topic", "--quiet",
                    "--follow", "1", "--timeout", "200")
    s = lines[-1]
    assert s["unanswered_count"] == 0 and s["answers"] == {"accepted": N}, s


def test_cancel_answers_for_a_queued_order_and_an_unknown_id(planner, tmp_path):
    env, fleet = planner
    lines = _client(env, fleet, tmp_path, _orders("can", 2), "--cancel", "can00001",
                    "no-such-task", "--follow", "2")
    cancels = {x["task_id"]: x for x in lines if x["event"] == "cancel"}
    assert cancels["can00001"]["ok"] and cancels["can00001"]["state"] == "cancelled"
    assert not cancels["no-such-task"]["ok"]
    assert "no-such-task" in cancels["no-such-task"]["reason"]
    heard = [(x["task_id"], x["state"]) for x in lines if x["event"] == "status"]
    assert ("can00001", "cancelled") in heard


def test_the_dispatcher_submits_one_shot_tasks_through_the_service(planner, tmp_path):
    """``task_dispatcher`` mode goals with ``via: service``: its tasks go in answered
    batches to ``/planner/submit_tasks`` (a planner busy with a thousand reporting AGVs takes
    one ``/tasks`` sample per round of its callbacks: node_load's 1000-AGV intake), and it
    says how many were answered, by state."""
    env, fleet = planner
    goals = [f"agv{k:02d}=dock{1 + k % 4}" for k in range(1, 11)]
    proc = fleet.start("dispatcher_svc", ros_env.node_command(
        "task_dispatcher_node", *processes.ros_params(
            plant_file=str(PAPER), mode="goals", goals=goals, via="service", batch=3,
            match_timeout_s=60.0)), env)
    end, said = time.monotonic() + 90.0, ""
    while time.monotonic() < end and not said:  # bounded: 90 s
        said = next((x for x in proc.log.read_text(errors="replace").splitlines()
                     if "one-shot tasks in" in x), "")
        time.sleep(0.5)
    assert said, processes.log_tail(proc.log)
    assert "submitted 10 one-shot tasks" in said and "{'accepted': 10}" in said, said
