"""Fault injection (issue 15 item 6): the AGV emulator against the real planner node, separate
processes over loopback DDS on a private ROS domain, wall time.

One fleet for the module: ``agv_emulator`` (the paper plant's 10 AGVs reporting at 10 Hz with
20 % jitter from random phases; our eyes: the planner's status and diagnostics relayed as
JSON lines, the truth of every body, the commands each AGV received), ``task_dispatcher``
(the paper's loops) and ``planner`` (``sa``; the period shortened to 2 s so that the file
fits its time; ``state_sync_timeout_s``, ``late_tolerance_s`` and ``stale_after_s`` at their
defaults, which these tests are about). Each fault runs once (a module fixture named after
it: fault on, a few cycles, fault off, the fleet settled again) and its tests read what was
recorded. Safety is the emulator's independent check of the *true* bodies (10 Hz, the
simulator's plane measure; it shares nothing with the planner or its validator): no two
centres closer than the safety distance, no bodies overlapping.

What the node does wrong today (issue 15 "Why") is tested as it should be once fixed, marked
``xfail(strict=True)``: such a test fails the suite as soon as it passes, so that the mark is
taken off. The words those tests look for in the status and diagnostics ("future",
"duplicate", "non-compliant", ...) are this file's guess at the fix's wording: adjust them
with the fix, not the measured behaviour.
"""

from __future__ import annotations

import math
import re

import pytest

from agv_fleet_manager.ros import env as ros_env
from agv_fleet_manager.ros import processes

from .conftest import PAPER
from .fault_harness import (
    IDS,
    PLANNER,
    Emulator,
    Observation,
    back_on_route,
    named_with,
    no_near_miss,
    paper,
)

RATE_HZ = 10.0
STARTUP_S = 60.0
NONCOMPLIANT = r"non.?complian|not follow|disobey|uncontrolled"
DUPLICATE = r"duplicate|two publishers|same id|shared id"


@pytest.fixture(scope="module")
def emu(tmp_path_factory):
    why = ros_env.ros_import_problem(ros_env.ros_environment(None))
    if why:
        pytest.skip(why)
    env = ros_env.ros_environment(processes.free_domain_id())
    f = processes.Fleet(log_dir=tmp_path_factory.mktemp("fault_nodes"))
    wall = processes.ros_params(plant_file=str(PAPER))
    try:
        proc = f.start("agv_emulator", ros_env.node_command(
            "agv_emulator_node", *wall, *processes.ros_params(
                rate_hz=RATE_HZ, jitter=0.2, check_hz=10.0, seed=1)), env, pipe=True)
        f.start("task_dispatcher", ros_env.node_command(
            "task_dispatcher_node", *processes.params_file_args("task_dispatcher"), *wall), env)
        f.start("planner", ros_env.node_command(
            "planner_node", *processes.params_file_args("planner"), *wall,
            *processes.ros_params(**PLANNER)), env)
        e = Emulator(proc, f)
        e.wait(lambda: e.last_cycle() >= 1, STARTUP_S, "the planner's first cycle")
        yield e
    finally:
        f.stop()


# -- the faults, each observed once ---------------------------------------------------------


@pytest.fixture(scope="module")
def no_fault(emu):
    return emu.observe({})


@pytest.fixture(scope="module")
def drop(emu):
    return emu.observe({"agv03": {"drop": 0.5}})


@pytest.fixture(scope="module")
def delay_short(emu):
    return emu.observe({"agv04": {"delay_s": 1.0}})


@pytest.fixture(scope="module")
def delay_long(emu):
    return emu.observe({"agv04": {"delay_s": 3.0}})


@pytest.fixture(scope="module")
def future(emu):
    """Stamps 5 s ahead, then true stamps again: watched until the last future stamp has
    passed (4 cycles of 2 s)."""
    return emu.observe({"agv05": {"future_s": 5.0}}, after_cycles=4)


@pytest.fixture(scope="module")
def freeze(emu):
    return emu.observe({"agv06": {"freeze": True}})


@pytest.fixture(scope="module")
def stand(emu):
    return emu.observe({"agv07": {"ignore_commands": "stand"}})


def observe_then_return(emu: Emulator, agv: str, faults) -> Observation:
    """Observe ``faults``, then put ``agv`` back on its route (it drove or jumped off)."""
    try:
        return emu.observe(faults)
    finally:
        emu.ask("clear")
        back_on_route(emu, agv)


@pytest.fixture(scope="module")
def keep_moving(emu):
    return observe_then_return(emu, "agv07", {"agv07": {"ignore_commands": "move"}})


@pytest.fixture(scope="module")
def too_fast(emu):
    return observe_then_return(emu, "agv10", {"agv10": {"too_fast": 2.0}})


@pytest.fixture(scope="module")
def off_route(emu):
    return observe_then_return(emu, "agv01", {"agv01": {"off_route": True}})


@pytest.fixture(scope="module")
def slow(emu):
    emu.settle()
    emu.ask("rate", rate_hz=1.0)
    try:
        return emu.observe({}, clear=False, settle=False)
    finally:
        emu.ask("rate", rate_hz=RATE_HZ)


@pytest.fixture(scope="module")
def share_id(emu):
    return emu.observe({"agv09": {"share_id": "random"}})


@pytest.fixture(scope="module")
def jump(emu):
    return observe_then_return(emu, "agv08", {"agv08": {"jump": "random"}})


@pytest.fixture(scope="module")
def bad_input(emu):
    return observe_then_return(emu, "agv08", {"agv02": {"bad_pose": [math.nan, 0.0]},
                                              "agv08": {"jump": [1000.0, 1000.0]}})


@pytest.fixture(scope="module")
def close_pair(emu):
    """agv01 stops where it is (ignore_commands=stand) and agv05 is put on the lane cell
    nearest to 1 m behind it: a closeness below the safety distance that lasts, so that
    every snapshot sees it."""
    cells = paper()[1]

    def behind_agv01():
        x, y, yaw = emu.ask("truth")["poses"]["agv01"]
        c, _ = cells.nearest_cell(x - math.cos(yaw), y - math.sin(yaw))
        return {"agv01": {"ignore_commands": "stand"},
                "agv05": {"jump": [float(cells.xy[c, 0]), float(cells.xy[c, 1])]}}

    return observe_then_return(emu, "agv05", behind_agv01)


# -- what the node does right today ---------------------------------------------------------


def test_no_fault_every_published_cycle_commands_every_agv(no_fault):
    obs = no_fault
    pub = obs.published()
    assert len(pub) >= len(obs.statuses) // 2, obs.summary()
    got = obs.commanded()
    assert all(got.get(s["cycle"]) == len(IDS) for s in pub), (got, obs.summary())
    assert obs.report["commands"]["refused"] == 0, obs.report["commands"]["refusals"]
    no_near_miss(obs)


def test_drop_the_agv_stays_planned_and_apart(drop):
    obs = drop
    assert obs.report["states"]["dropped"] > 0
    assert not any("agv03" in s["stale"] for s in obs.statuses), obs.summary()
    got = obs.commanded()
    assert all(got.get(s["cycle"]) == len(IDS) for s in obs.published()), obs.summary()
    no_near_miss(obs)


def test_delay_s_within_stale_after_keeps_agvs_apart(delay_short):
    obs = delay_short
    assert not any("agv04" in s["stale"] for s in obs.statuses), obs.summary()
    no_near_miss(obs)


def test_delay_s_beyond_stale_after_is_a_named_fixed_obstacle(delay_long):
    obs = delay_long
    assert any("agv04" in s["stale"] for s in obs.statuses), obs.summary()
    assert re.search(r"agv04: fixed obstacle at cell \d+.*state \d+\.\d+ s old", obs.text())
    got = obs.commanded()
    assert all(got.get(s["cycle"], 0) >= len(IDS) - 1 for s in obs.published()), obs.summary()
    no_near_miss(obs)


def test_future_s_keeps_agvs_apart_while_on(future):
    no_near_miss(future)


def test_freeze_becomes_a_named_stale_fixed_obstacle(freeze):
    obs = freeze
    stale = [s for s in obs.statuses if "agv06" in s["stale"]]
    assert stale, obs.summary()
    assert re.search(r"agv06: fixed obstacle at cell \d+", obs.text()), obs.text()[:500]
    got = obs.commanded()
    later = [s for s in obs.published() if s["cycle"] >= stale[0]["cycle"]]
    assert later and all(got.get(s["cycle"], 0) >= len(IDS) - 1 for s in later), obs.summary()
    no_near_miss(obs)


def test_ignore_commands_stand_is_planned_where_it_stands(stand):
    obs = stand
    assert obs.report["commands"]["ignored"] > 0
    assert obs.report["commands"]["per_agv"]["agv07"] >= 2, obs.summary()
    no_near_miss(obs)


def test_slow_reporters_are_kept_apart(slow):
    no_near_miss(slow)


def test_jump_to_a_lane_cell_is_followed_safely(jump):
    """The planner plans the AGV from where it now is: its commands fit (none refused)."""
    obs = jump
    got = obs.commanded()
    assert all(got.get(s["cycle"]) == len(IDS) for s in obs.published()), obs.summary()
    assert not [r for r in obs.report["commands"]["refusals"] if r[1] == "agv08"], \
        obs.report["commands"]["refusals"]
    no_near_miss(obs)


def test_bad_pose_is_reported_as_malformed_bad_input(bad_input):
    obs = bad_input
    assert named_with(obs, "agv02", r"malformed.*pose\.position\.x"), obs.text()[:800]
    assert any("agv02" in s["stale"] for s in obs.statuses), obs.summary()
    no_near_miss(obs)


def test_jump_off_the_plant_is_reported_as_off_plant(bad_input):
    obs = bad_input
    assert named_with(obs, "agv08", r"off_plant.*1000\.000, 1000\.000"), obs.text()[:800]
    assert any("agv08" in s["stale"] for s in obs.statuses), obs.summary()


def test_future_s_is_reported_as_such(future):
    assert named_with(future, "agv05", r"future"), future.text()[:800]


def test_share_id_is_detected_and_reported(share_id):
    assert named_with(share_id, "agv09", DUPLICATE), share_id.text()[:800]


@pytest.mark.xfail(strict=False, reason="issue 15 item 2: once an id is a duplicate, the AGV is "
                   "held where its command predicts it; the hold can put it up to 2 m behind "
                   "where it is and a neighbour then comes a few cm inside the safety distance "
                   "(seen in about half the runs)")
def test_share_id_keeps_agvs_apart(share_id):
    no_near_miss(share_id)


def test_ignore_commands_stand_is_flagged_non_compliant(stand):
    assert named_with(stand, "agv07", NONCOMPLIANT), stand.text()[:800]


def test_too_fast_is_flagged_non_compliant(too_fast):
    assert named_with(too_fast, "agv10", NONCOMPLIANT), too_fast.text()[:800]


@pytest.mark.xfail(strict=False, reason="issue 15 item 4: a non-compliant AGV is an obstacle "
                   "at the cell it reports, with no safety region growing with its speed and "
                   "the time it has been non-compliant: one twice too fast comes inside the "
                   "safety distance of a neighbour in some runs")
def test_too_fast_is_kept_clear_of(too_fast):
    no_near_miss(too_fast)


# -- what the node does wrong today (issue 15), as it should be -----------------------------


@pytest.mark.xfail(strict=True, reason="issue 15 item 1: with one AGV's states 1 s late the "
                   "cycle waits state_sync_timeout_s for it and the plan is dropped as late")
def test_delay_s_within_stale_after_does_not_hold_back_the_cycle(delay_short):
    obs = delay_short
    got = obs.commanded()
    assert obs.statuses and all(got.get(s["cycle"]) == len(IDS) for s in obs.statuses), \
        obs.summary()


@pytest.mark.xfail(strict=True, reason="issue 15 item 1: AGVs reporting at 1 Hz get no "
                   "command: every plan is dropped as late")
def test_slow_reporters_at_1_hz_are_commanded_every_cycle(slow):
    obs = slow
    got = obs.commanded()
    assert obs.statuses and all(got.get(s["cycle"]) == len(IDS) for s in obs.statuses), \
        obs.summary()


@pytest.mark.xfail(strict=True, reason="issue 15 item 4: an AGV that drives on along its route "
                   "against its commands is not flagged while its plans move it the same way, "
                   "and no safety region grows round it")
def test_ignore_commands_move_is_flagged_and_kept_clear_of(keep_moving):
    assert named_with(keep_moving, "agv07", NONCOMPLIANT), keep_moving.text()[:800]
    no_near_miss(keep_moving)


@pytest.mark.xfail(strict=True, reason="issue 15 item 4: an AGV off its commanded route is "
                   "not flagged within the window (each plan restarts from where it reports "
                   "itself, so the offset per command stays small)")
def test_off_route_is_flagged_non_compliant(off_route):
    assert named_with(off_route, "agv01", NONCOMPLIANT), off_route.text()[:800]
    no_near_miss(off_route)


@pytest.mark.xfail(strict=True, reason="issue 15 item 2: an unexpected closeness holds the "
                   "whole fleet")
def test_jump_close_to_another_holds_only_those_involved(close_pair):
    obs = close_pair
    pub = {s["cycle"] for s in obs.published()}
    moving = [n - h for c, n, h in obs.report["cycles"] if c in pub]
    assert moving and min(moving) >= 3, obs.summary()  # of 10: not everyone held


@pytest.mark.xfail(strict=True, reason="issue 15 item 2: hold commands put moving AGVs at the "
                   "cell nearest to their last reported pose, up to half a cell behind it")
def test_hold_commands_are_never_behind_the_last_reported_position(close_pair, too_fast):
    """Both windows hold the whole fleet today (an unexpected closeness), moving AGVs too."""
    for obs in (close_pair, too_fast):
        assert obs.report["behind_reported"]["count"] == 0, obs.report["behind_reported"]
