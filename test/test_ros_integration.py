"""Real nodes in separate processes over loopback DDS, on a private ROS_DOMAIN_ID.

One fleet for the module: fleet_monitor (our eyes: JSON lines on its stdout, commands on its
stdin), mock AGVs in three processes (4 + 4 + 2 AGVs), task_dispatcher, planner (sa,
command validity 3.5 s) and the lockstep sim_clock. Every wait is on a condition with a
timeout. The environment of the children is computed like scripts/ros_env.sh does, so this
runs from a shell that did not source it; without rclpy or agv_fleet_msgs it skips.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
from collections import defaultdict

import pytest

from agv_fleet_manager.ros import env as ros_env
from agv_fleet_manager.ros import one_shot, processes

from .conftest import GRID_MAP, GRID_PAIRS, PAPER, ROOT
from .event_lines import EventLines

DOMAIN = int(os.environ.get("AGV_TEST_ROS_DOMAIN_ID", 150 + os.getpid() % 80))
IDS = [f"agv{i:02d}" for i in range(1, 11)]
VALIDITY_S = 3.5
SAFETY_M = 1.5
STARTUP_S = 120.0


@pytest.fixture(scope="module")
def child_env():
    env = ros_env.ros_environment(DOMAIN)
    why = ros_env.ros_import_problem(env)
    if why:
        pytest.skip(why)
    return env


class Monitor(EventLines):
    """The monitor's events, collected as they come; waits on conditions with timeouts."""

    def __init__(self, proc, fleet):
        super().__init__(proc, fleet)
        self.states = defaultdict(list)
        self.commands = defaultdict(list)
        self.statuses: list[dict] = []
        self.diags: list[dict] = []
        self.params: list[dict] = []
        self.reports: list[dict] = []
        self.watching = False

    def _take(self, ev: dict) -> None:
        kind = ev.get("event")
        if kind == "state":
            self.states[ev["agv"]].append(ev)
        elif kind == "command":
            self.commands[ev["agv"]].append(ev)
        elif kind == "status":
            self.statuses.append(ev)
        elif kind == "diagnostics":
            self.diags.append(ev)
        elif kind == "param_result":
            self.params.append(ev)
        elif kind == "report":
            self.reports.append(ev)
        elif kind == "watching":
            self.watching = True
        elif kind == "error":
            pytest.fail(f"the monitor could not do {ev['line']}: {ev['error']}")

    def send(self, **cmd) -> None:
        self.proc.popen.stdin.write(json.dumps(cmd) + "\n")
        self.proc.popen.stdin.flush()

    def last_cycle(self) -> int:
        return max((s["cycle"] for s in self.statuses), default=0)

    def set_param(self, name, value, timeout_s=30.0) -> dict:
        n = len(self.params)
        self.send(cmd="set_param", node="/planner", name=name, value=value)
        self.wait(lambda: len(self.params) > n, timeout_s, f"the result of setting {name}")
        return self.params[n]


@pytest.fixture(scope="module")
def fleet(child_env, tmp_path_factory):
    f = processes.Fleet(log_dir=tmp_path_factory.mktemp("ros_nodes"))
    try:
        mon = processes.start_nodes(f, child_env, plant=str(PAPER), agv_ids=IDS, solver="sa",
                               duration_s=0.0, agvs_per_process=4, seed=0,
                               planner_params={"command_validity_s": VALIDITY_S},
                               emit_states=False)
        m = Monitor(mon, f)
        m.wait(lambda: m.watching, STARTUP_S, "the monitor to see every AGV")
        n_sim = len(processes.agv_groups(IDS, 4)) + 3
        # At most 20x real time: unthrottled, the lockstep clock runs this small fleet at about
        # 80x, the mock AGVs then publish their 10 Hz states about every millisecond of wall
        # time, and a state injected by a test can be overwritten in the planner's
        # best-effort keep-last-5 queue before the planner takes it.
        processes.start_clock(f, child_env, plant=str(PAPER), n_sim_nodes=n_sim, step_s=0.5,
                              clock_params={"wait_timeout_s": 1.0, "plan_wait_timeout_s": 3.0,
                                            "max_real_time_factor": 20.0})
        yield m
    finally:
        f.stop()


def test_every_agv_receives_commands_and_moves(fleet):
    m = fleet
    m.wait(lambda: all(len(m.commands[a]) >= 2 for a in IDS), STARTUP_S,
           "commands for every AGV")
    m.send(cmd="emit_states", on=True)
    m.wait(lambda: all(any(s["speed"] > 0 for s in m.states[a]) for a in IDS), 60.0,
           "every AGV to move")
    m.send(cmd="emit_states", on=False)
    for a in IDS:
        c = m.commands[a][-1]
        assert c["n"] == 6 and c["valid_for"] == pytest.approx(VALIDITY_S)
    # A cycle that comes before an AGV's first state has got through holds everyone (its
    # position is unknown): right, and a matter of DDS discovery's timing. Every other cycle
    # is planned by the backend asked for.
    planned = [s for s in m.statuses if s["cycle"] > 0
               and not (s["backend"] == "hold" and "no usable state yet" in s["message"])]
    other = [(s["cycle"], s["backend"], s["message"]) for s in planned if s["backend"] != "sa"]
    assert planned and not other, f"cycles not planned by sa: {other[:5]}"


def test_bad_input_is_reported_and_planning_continues(fleet):
    m = fleet
    c0 = m.last_cycle()
    m.send(cmd="publish_state", topic="/agv/agv03/state", agv_id="agv03", x=math.nan, y=0.0)
    m.send(cmd="publish_state", topic="/agv/agv04/state", agv_id="agv04", x=1000.0, y=1000.0)
    m.send(cmd="publish_state", topic="/agv/ghost/state", agv_id="ghost", x=10.0, y=0.0,
           min_subscribers=0)  # nobody subscribes to an unknown AGV: the graph shows it
    wanted = {"malformed agv03": "pose.position.x", "off_plant agv04": "(1000.000, 1000.000)",
              "unknown_agv ghost": "agv_ids"}

    def seen():
        text = " | ".join(s["message"] for s in m.statuses if s["cycle"] > c0)
        return all(k in text and v in text for k, v in wanted.items())

    m.wait(seen, 60.0, "the planner to report the malformed, off-plant and unknown inputs")
    text = " | ".join(s["message"] for s in m.statuses if s["cycle"] > c0)
    assert "off_plant_tolerance_m" in text  # the fix comes with the bad value
    c1 = m.last_cycle()
    m.wait(lambda: m.last_cycle() >= c1 + 3 and all(
        any(c["plan_id"] > c1 + 2 for c in m.commands[a]) for a in IDS),
        60.0, "three more planning cycles with commands for every AGV")
    later = [s for s in m.statuses if s["cycle"] > c1]
    assert all(s["feasible"] and s["backend"] for s in later)
    assert any(d["level"] == 1 and int(d["values"].get("input_problems_total", 0)) >= 3
               for d in m.diags), "no WARN diagnostics counting the bad inputs"


def _an_unavailable_backend():
    """(name, reason) of a registered backend that cannot run here (e.g. qpu without a
    token), or None."""
    from agv_fleet_manager.solvers.registry import availability, backend_names

    for name in backend_names():
        try:
            av = availability(name)
        except Exception:
            continue
        if not av and av.reason:
            return name, av.reason.split(";")[0][:40]
    return None


def test_solver_switch_takes_effect(fleet):
    m = fleet
    r = m.set_param("solver", "highs")
    assert r["successful"], r
    c = m.last_cycle()
    m.wait(lambda: any(s["cycle"] > c and s["backend"] == "highs" for s in m.statuses), 60.0,
           "status.backend == 'highs'")
    refusals = [("solver", "warp", ["'warp'", "unknown", "highs"]),
                ("time_limit_s", 2.5, ["deadline_s"]),
                ("dt_s", 0.5, ["read-only"]),
                ("deadline_s", 1000.0, ["range"])]
    unavailable = _an_unavailable_backend()
    if unavailable:
        refusals.append(("solver", unavailable[0], ["unavailable", unavailable[1]]))
    for name, value, words in refusals:
        r = m.set_param(name, value)
        assert not r["successful"], r
        for w in words:
            assert w in r["reason"], (w, r["reason"])
    c = m.last_cycle()
    m.wait(lambda: m.last_cycle() > c, 30.0, "a cycle after the refusals")
    assert m.statuses[-1]["backend"] == "highs"  # the refusals changed nothing
    r = m.set_param("solver", "conventional")
    assert r["successful"], r
    c = m.last_cycle()
    m.wait(lambda: any(s["cycle"] > c and s["backend"] == "conventional"
                       for s in m.statuses), 60.0, "status.backend == 'conventional'")
    assert m.set_param("solver", "sa")["successful"]
    c = m.last_cycle()
    m.wait(lambda: any(s["cycle"] > c and s["backend"] == "sa" for s in m.statuses), 60.0,
           "status.backend back to 'sa'")


def test_no_two_agvs_ever_closer_than_the_safety_distance(fleet):
    m = fleet
    n = len(m.reports)
    m.send(cmd="report")
    m.wait(lambda: len(m.reports) > n, 30.0, "a report")
    r = m.reports[n]
    assert r["collisions"] == 0 and r["safety_violations"] == 0, json.dumps(r["violations"])
    assert r["instants_checked"] > 50
    assert r["min_lane_m"] is not None and r["min_lane_m"] >= SAFETY_M - 1e-6, r["worst_pair"]
    assert min(r["per_agv_working_rate"].values()) > 0.5


def test_a_plain_cyclonedds_participant_reads_the_route_commands(fleet, child_env):
    if importlib.util.find_spec("cyclonedds") is None:
        pytest.skip("cyclonedds is not installed")
    out = subprocess.run(
        [sys.executable, str(ROOT / "scripts/cyclone_probe_example.py"), "--domain",
         str(DOMAIN), "--topic", "agv/agv01/route_command", "--timeout", "40"],
        env=child_env, capture_output=True, text=True, timeout=90)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "agv_id='agv01'" in out.stdout and "waypoints=" in out.stdout


def test_killing_the_planner_stops_every_agv_within_its_command_validity(fleet):
    m = fleet
    m.wait(lambda: all(m.commands[a] for a in IDS), 30.0, "commands for everyone")
    n0 = {a: len(m.states[a]) for a in IDS}
    m.send(cmd="emit_states", on=True)
    m.wait(lambda: all(len(m.states[a]) > n0[a] + 1 for a in IDS), 30.0,
           "fresh states of every AGV")
    fleet.fleet.get("planner").popen.kill()

    def expiry(a):
        return max(c["t"] + c["valid_for"] for c in m.commands[a])

    m.wait(lambda: all(m.states[a] and m.states[a][-1]["t"] >= expiry(a) + 1.5 for a in IDS),
           90.0, "every AGV's state past its last command's expiry")
    was_moving = 0
    for a in IDS:
        exp = expiry(a)
        after = [s for s in m.states[a] if s["t"] >= exp - 1e-6]
        assert after, a
        assert all(s["speed"] == 0.0 and s["status"] == 2 for s in after), (a, after[:3])
        assert len({(s["x"], s["y"]) for s in after}) == 1, (a, after[:3])
        was_moving += any(s["speed"] > 0 for s in m.states[a] if exp - 1.0 <= s["t"] < exp)
    assert was_moving, ("no AGV was moving just before its command expired", {
        a: (m.commands[a][-1], [s for s in m.states[a] if s["t"] >= expiry(a) - 2.0][:6])
        for a in IDS[:2]})


def test_planner_refuses_bad_parameters_at_start(child_env):
    cmd = ros_env.node_command("planner_node", "-r", "__node:=bad_planner", "-p",
                               f"plant_file:={PAPER}", "-p", "deadline_s:=5.0")
    r = subprocess.run(cmd, env=child_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "deadline_s" in r.stderr and "period_s" in r.stderr




def test_one_shot_on_a_grid_map_brings_every_agv_to_its_goal(child_env, tmp_path):
    """A MovingAI-style one-shot run through real nodes (planner, mock AGVs in two processes,
    dispatcher with one task per AGV, monitor, lockstep clock) on a tiny grid map: every AGV
    reaches its goal, the monitor sees no collision (also between reports) and no AGV closer
    than one cell, and the sum of costs and makespan are the in-process benchmark's."""
    from benchmarks.movingai import run as run_in_process

    grid = tmp_path / "grid.map"
    grid.write_text(GRID_MAP)
    scen = tmp_path / "grid.scen"
    scen.write_text("version 1\n" + "".join(
        "\t".join(["0", "grid.map", "8", "5", *s.split(","), *g.split(","), "0"]) + "\n"
        for s, g in GRID_PAIRS))
    ids = [f"a{k:04d}" for k in range(len(GRID_PAIRS))]
    starts = {a: s for a, (s, _) in zip(ids, GRID_PAIRS)}
    goals = {a: g for a, (_, g) in zip(ids, GRID_PAIRS)}
    plant = one_shot.write_grid_plant(grid, tmp_path / "grid_plant.yaml", list(goals.values()))
    r = one_shot.run_one_shot(
        plant=str(plant), starts=starts, goals=goals, solver="greedy", agvs_per_process=3,
        max_time_s=100.0, timeout_s=150.0, log_dir=str(tmp_path / "logs"),
        domain_id=None,  # a free one: not the module fleet's, nor another run's
        planner_params={"dt_s": 1.0, "horizon_s": 3.0, "merge_zones": False,
                        "deadline_s": 1.0, "time_limit_s": 1.0, "state_sync_timeout_s": 10.0},
        monitor_params={"substeps": 4})
    assert not r["timed_out"], r
    assert r["at_goal"] == len(ids) and r["all_at_goal_s"] is not None, r["goal_since_s"]
    assert r["collisions"] == 0 and r["safety_violations"] == 0, r["violations"]
    assert r["min_lane_m"] >= 1.0 - 1e-6, r["worst_pair"]  # they did come one cell close
    assert r["cpu_s"] and r["processes"] == 6
    ref = run_in_process(str(grid), str(scen), len(ids), "greedy", True, 100.0, 3, 1, 60.0,
                         time_limit_s=1.0)
    assert ref["all_reached"]
    assert (r["sum_of_costs_s"], r["makespan_s"]) == (ref["sum_of_costs"], ref["makespan"]), (
        r["costs_s"], r["cost_origin_s"], r["fallbacks"], r["backends"], r["lockstep_profile"])
