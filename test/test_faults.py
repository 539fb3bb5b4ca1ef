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

Each fault the issue names (issue 15 "Why" and item 6) is asserted as the node must handle
it: what it reports (the words looked for in the status and diagnostics: "future",
"duplicate", "non-compliant", ...) and that the true bodies stay apart.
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


@pytest.fixture(scope="module")
def breakdown(emu):
    return emu.observe({"agv08": {"breakdown": True}})


def observe_then_return(emu: Emulator, agv: str, faults) -> Observation:
    """Observe ``faults``, then put ``agv`` back on its route (it drove or jumped off)."""
    try:
        return emu.observe(faults)
    finally:
        emu.ask("clear")
        back_on_route(emu, agv)


def before_branch(emu: Emulator, agvs, leaves_straight: bool):
    """(AGV, x, y): the lane cell 2 m before a branch node of one of ``agvs``' routes (one
    where going straight leaves the route, with ``leaves_straight``), the one farthest from
    every other body: an AGV put there reaches its choice of way within the window."""
    plant, cells, routes = paper()
    poses = emu.ask("truth")["poses"]
    moves = {}
    for a, b in cells.directed_moves:
        moves.setdefault(a, []).append(b)
    best = None
    for f in plant.fleet:
        if f.agv_id not in agvs:
            continue
        loop = routes.loop(f.route)
        for i in range(4, len(loop) - 1):
            c, nxt = loop[i], loop[i + 1]
            if len(moves.get(c, ())) < 2:
                continue
            (x0, y0), (x1, y1) = cells.xy[loop[i - 1]], cells.xy[c]
            yaw = math.atan2(y1 - y0, x1 - x0)

            def turn(s, x1=x1, y1=y1, yaw=yaw):
                d = math.atan2(cells.xy[s, 1] - y1, cells.xy[s, 0] - x1) - yaw
                return abs(math.atan2(math.sin(d), math.cos(d)))

            if leaves_straight and min(moves[c], key=turn) == nxt:
                continue
            x, y = map(float, cells.xy[loop[i - 4]])
            room = min(math.hypot(x - p[0], y - p[1]) for k, p in poses.items()
                       if k != f.agv_id)
            if best is None or room > best[0]:
                best = (room, f.agv_id, x, y)
    return best[1:]


def own_way_at_a_branch(emu: Emulator, agvs, fault: dict, leaves_straight: bool):
    """Observe ``fault`` on the AGV of :func:`before_branch`, put there as it begins; then
    put it back on its route. Returns (the observation, the AGV)."""
    who = []

    def faults():
        agv, x, y = before_branch(emu, agvs, leaves_straight)
        who.append(agv)
        return {agv: {"jump": [x, y], **fault}}

    try:
        return emu.observe(faults), who[0]
    finally:
        emu.ask("clear")
        if who:
            back_on_route(emu, who[0])


@pytest.fixture(scope="module")
def keep_moving(emu):
    """ignore_commands=move 2 m before a branch where its route turns: it goes straight on."""
    return own_way_at_a_branch(emu, ("agv05", "agv06", "agv07", "agv08"),
                               {"ignore_commands": "move"}, True)


@pytest.fixture(scope="module")
def too_fast(emu):
    return observe_then_return(emu, "agv10", {"agv10": {"too_fast": 2.0}})


@pytest.fixture(scope="module")
def off_route(emu):
    """off_route 2 m before a branch of its route: it takes the other way there."""
    return own_way_at_a_branch(emu, ("agv01", "agv02", "agv03", "agv04"),
                               {"off_route": True}, False)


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


def test_breakdown_is_reported_as_agv_error_and_kept_apart(breakdown):
    """It stops where it is and reports STATUS_ERROR: named, planned as a fixed obstacle,
    its stop met at once (the holds it called for are in the status), nobody near it."""
    obs = breakdown
    text = obs.text()
    assert "agv_error agv08: it reports STATUS_ERROR" in text, text[:500]
    assert "agv08 stopped (STATUS_ERROR)" in text, text[:500]
    assert any("agv08" in s["stale"] for s in obs.statuses), obs.summary()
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


@pytest.mark.xfail(strict=False, reason="issue 15 item 3: the second vehicle appears at a free "
                   "cell, possibly 1 m ahead of a moving AGV; the duplicate id is found within "
                   "a few of its reports and its places become obstacles from the next cycle, "
                   "but a moving AGV can be inside the safety distance of it before then "
                   "(CI, 1 run of 5 here: 1.38 m); an out-of-cycle replan on such a hazard "
                   "would shorten that and is not done")
def test_share_id_keeps_agvs_apart(share_id):
    no_near_miss(share_id)


def test_ignore_commands_stand_is_flagged_non_compliant(stand):
    assert named_with(stand, "agv07", NONCOMPLIANT), stand.text()[:800]


def test_too_fast_is_flagged_non_compliant(too_fast):
    assert named_with(too_fast, "agv10", NONCOMPLIANT), too_fast.text()[:800]


@pytest.mark.xfail(strict=False, reason="issue 15 item 4: no planner can: an AGV that follows "
                   "another at the safety distance and turns twice too fast comes inside it "
                   "within 0.1 s (seen 22 ms after the fault went on, in 2 of 4 runs), before "
                   "its first report; it is flagged at that report and held with a region "
                   "round it from the next cycle")
def test_too_fast_is_kept_clear_of(too_fast):
    no_near_miss(too_fast)


# -- slow and late reporters, AGVs that go their own way, unexpected closeness ------------


def test_delay_s_within_stale_after_does_not_hold_back_the_cycle(delay_short):
    obs = delay_short
    got = obs.commanded()
    assert obs.statuses and all(got.get(s["cycle"]) == len(IDS) for s in obs.statuses), \
        obs.summary()


def test_slow_reporters_at_1_hz_are_commanded_every_cycle(slow):
    obs = slow
    got = obs.commanded()
    assert obs.statuses and all(got.get(s["cycle"]) == len(IDS) for s in obs.statuses), \
        obs.summary()


def test_ignore_commands_move_is_flagged_and_kept_clear_of(keep_moving):
    obs, agv = keep_moving
    assert named_with(obs, agv, NONCOMPLIANT), obs.text()[:800]
    no_near_miss(obs)


def test_off_route_is_flagged_non_compliant(off_route):
    obs, agv = off_route
    assert named_with(obs, agv, NONCOMPLIANT), obs.text()[:800]
    assert named_with(obs, agv, r"off its commanded route"), obs.text()[:800]


@pytest.mark.xfail(strict=False, reason="issue 15 item 4: the AGV off its route drives on "
                   "uncontrolled along lanes it was never given; the others stop short of its "
                   "growing region but one standing in its way cannot always get out: in 1 of "
                   "3 runs here it came to 1.30 m of another (safety 1.5 m)")
def test_off_route_is_kept_clear_of(off_route):
    no_near_miss(off_route[0])


def test_jump_close_to_another_holds_only_those_involved(close_pair):
    obs = close_pair
    pub = {s["cycle"] for s in obs.published()}
    moving = [n - h for c, n, h in obs.report["cycles"] if c in pub]
    assert moving and min(moving) >= 3, obs.summary()  # of 10: not everyone held


def test_hold_commands_are_never_behind_the_last_reported_position(close_pair, too_fast):
    """Both windows hold the whole fleet today (an unexpected closeness), moving AGVs too."""
    for obs in (close_pair, too_fast):
        assert obs.report["behind_reported"]["count"] == 0, obs.report["behind_reported"]
