"""An AGV that stops where its plan did not stop it (control/hazard.py; issue 15 item 2):
the AGVs whose commands would take them near it are held at once, where they are, and so
are those whose commands take them near one of those; the others keep their commands. The
cycle that was planning meanwhile is not published; the next cycle's commands are newer
than the holds. A stopped AGV between two cells' centres is kept clear of on both sides."""

from __future__ import annotations

import math

import pytest

from agv_fleet_manager.control.factory import make_fleet_manager, planner_controller
from agv_fleet_manager.control.hazard import hold_command, stop_holds
from agv_fleet_manager.control.messages import (
    STATUS_ERROR,
    STATUS_MOVING,
    CommandSpec,
    StateReport,
    TaskSpec,
    WaypointSpec,
)
from agv_fleet_manager.control.params import planner_config_from_params
from agv_fleet_manager.control.report_cycle import ReportCycle
from agv_fleet_manager.core.clearance import plane_conflicts
from agv_fleet_manager.core.routes import RouteDatabase
from agv_fleet_manager.ros.mock_vehicle import MockAgv

from .conftest import PAPER


@pytest.fixture(scope="module")
def lane(paper_cells):
    """The circumference route's first straight cells (0.5 m apart along y = 0) and the
    plane rule's near table (safety distance 1.5 m: two cells either side are near)."""
    path = RouteDatabase(paper_cells).loop("circumference")
    P = list(path[:21])
    assert all(paper_cells.xy[c][1] == 0.0 for c in P)
    pc = plane_conflicts(paper_cells, 1.5)
    return P, (pc.near_ptr, pc.near_idx)


def _cmd(cells, agv, route, t0=0.0, dt=1.0, valid=6.0, plan_id=1):
    wps = tuple(WaypointSpec(t0 + k * dt, float(cells.xy[c][0]), float(cells.xy[c][1]), c)
                for k, c in enumerate(route))
    return CommandSpec(agv, plan_id, t0, wps, valid, all(c == route[0] for c in route))


def test_a_stop_holds_those_coming_near_it_and_those_behind_them_where_they_are(
        paper_cells, lane):
    P, near = lane
    x = P[14]  # stopped at x = 7.0 m; its body may lean half a cell either way
    cmds = {
        "Y": _cmd(paper_cells, "Y", P[8:14]),  # follows X: would drive into it
        "W": _cmd(paper_cells, "W", P[2:8]),  # follows Y: would drive into Y held
        "V": _cmd(paper_cells, "V", [P[1]] * 6),  # stands: every plan has it there already
        "Z": _cmd(paper_cells, "Z", P[17:21]),  # ahead of X, driving away from it
    }
    holds = stop_holds({"X": {P[13], x, P[15]}}, cmds, 0.5, near)
    assert [(h.agv_id, h.cause) for h in holds] == [("Y", "X"), ("W", "X")]
    y, w = holds
    # where its command has it at 0.5 s: half way from its first cell to its second
    assert y.cell == P[8] and y.xy == pytest.approx((4.25, 0.0))
    assert w.cell == P[2] and w.xy == pytest.approx((1.25, 0.0))


def test_a_hold_is_never_behind_where_the_agv_last_reported_itself(paper_cells, lane):
    P, near = lane
    cmds = {"Y": _cmd(paper_cells, "Y", P[8:14])}
    ahead = {"Y": (4.4, 0.0)}  # it reported itself ahead of its schedule (4.25 m at 0.5 s)
    (h,) = stop_holds({"X": {P[13], P[14], P[15]}}, cmds, 0.5, near, ahead)
    assert h.xy == pytest.approx((4.4, 0.0)) and h.cell == P[9]  # nearer the second centre


def test_nobody_is_held_when_no_command_comes_near_the_stop(paper_cells, lane):
    P, near = lane
    cmds = {"Z": _cmd(paper_cells, "Z", P[17:21]), "Y": _cmd(paper_cells, "Y", P[1:5])}
    assert stop_holds({"X": {P[13], P[14], P[15]}}, cmds, 0.5, near) == []


def _fleet(paper_plant, paper_cells):
    ids = [f.agv_id for f in paper_plant.fleet]
    cfg = planner_config_from_params({"plant_file": str(PAPER), "solver": "greedy"},
                                     paper_plant.params, ids)
    fm = make_fleet_manager(cfg, paper_plant, paper_cells, RouteDatabase(paper_cells),
                            planner_controller("greedy", cfg, paper_plant, paper_cells))
    for f in paper_plant.fleet:
        assert fm.set_task(TaskSpec(f"t-{f.agv_id}", f.agv_id, route=f.route)) is None
    return cfg, fm


def _report(fm, cells, agv, cell, t, status=STATUS_MOVING, speed=0.5, xy=None):
    x, y = xy if xy is not None else map(float, cells.xy[cell])
    return fm.report_state(StateReport(agv, t, x, y, speed, status), now_s=t)


def test_an_agv_reporting_error_gets_those_behind_it_held_at_once_and_once(
        paper_plant, paper_cells, lane):
    """agv01 stands broken down at x = 7 m on the circumference route; agv02 was told to
    follow it and is held by the error report itself, not by a cycle; a second error
    report holds nobody again; the hold is the command the tracker knows agv02 by."""
    P, _ = lane
    cfg, fm = _fleet(paper_plant, paper_cells)
    ids = [f.agv_id for f in paper_plant.fleet]
    for a in ids:  # everyone where the plant starts it, then agv01 and agv02 on the lane
        f = next(f for f in paper_plant.fleet if f.agv_id == a)
        assert _report(fm, paper_cells, a, paper_cells.node_cell[f.start], 0.0) is None
    assert _report(fm, paper_cells, "agv01", P[14], 0.2) is None
    assert _report(fm, paper_cells, "agv02", P[8], 0.2) is None
    fm.tracker.note_commands([_cmd(paper_cells, "agv02", P[8:14]),
                              _cmd(paper_cells, "agv01", P[14:20])])
    assert fm.take_holds() == []
    p = _report(fm, paper_cells, "agv01", P[14], 0.6, STATUS_ERROR, 0.0)
    assert p is not None and p.kind == "agv_error"
    (hold,) = fm.take_holds()
    assert hold.agv_id == "agv02" and hold.hold and len(hold.waypoints) == 1
    assert hold.stamp_s == pytest.approx(0.6) and hold.waypoints[0].x == pytest.approx(4.3)
    assert fm.tracker.tracks["agv02"].command is hold
    assert fm.take_holds() == []  # taken once
    _report(fm, paper_cells, "agv01", P[14], 1.6, STATUS_ERROR, 0.0)
    assert fm.take_holds() == [] and fm.hazards == 1  # still the same stop
    notes = fm.take_hazard_notes()
    assert len(notes) == 1 and "agv01 stopped (STATUS_ERROR)" in notes[0] \
        and "agv02 at cell" in notes[0]
    # a mock AGV on agv02's command takes the hold where it is and stops there
    v = MockAgv("agv02", paper_cells, P[8], paper_plant.params.speed_mps)
    assert v.on_command(_cmd(paper_cells, "agv02", P[8:14]), 0.0)[0]
    before = v.update(0.6)
    assert v.on_command(hold, 0.6)[0]
    after = v.update(3.0)
    assert math.hypot(after.x - before.x, after.y - before.y) < 1e-9 and after.speed_mps == 0
    fm.shutdown()


def test_a_cycle_that_planned_while_an_agv_stopped_is_not_published(paper_plant, paper_cells):
    cfg, fm = _fleet(paper_plant, paper_cells)
    rc = ReportCycle(fm)
    for f in paper_plant.fleet:
        assert _report(fm, paper_cells, f.agv_id, paper_cells.node_cell[f.start], 0.0,
                       speed=0.0) is None
    assert rc.run(0.0, cfg, clock=lambda: 0.0, wait=False).commands
    plan = fm.plan_cycle
    stopper = paper_plant.fleet[0]

    def plan_and_stop(*a, **k):  # an error report arrives while the cycle plans
        out = plan(*a, **k)
        _report(fm, paper_cells, stopper.agv_id, paper_cells.node_cell[stopper.start], 3.0,
                STATUS_ERROR, 0.0)
        return out

    fm.plan_cycle = plan_and_stop
    res = rc.run(3.0, cfg, clock=lambda: 3.0, wait=False)
    assert not res.commands and "STATUS_ERROR while this cycle planned" in res.not_published
    assert any(f"{stopper.agv_id} stopped (STATUS_ERROR)" in n for n in res.stops)
    fm.plan_cycle = plan
    later = rc.run(6.0, cfg, clock=lambda: 6.0, wait=False)  # the next cycle plans as ever
    assert later.commands and not later.not_published
    fm.shutdown()


def test_a_command_stamped_before_a_hold_is_stamped_after_it_its_expiry_kept(
        paper_plant, paper_cells, lane):
    """A plan ahead is stamped at its first time step, which can come before a hold sent
    meanwhile; an AGV takes only a newer command."""
    P, _ = lane
    cfg, fm = _fleet(paper_plant, paper_cells)
    hold = _cmd(paper_cells, "agv02", [P[9]], t0=0.6, valid=5.4, plan_id=1)
    fm.tracker.note_commands([hold])
    plan = _cmd(paper_cells, "agv02", [P[9]] * 2 + P[10:14], t0=0.0, plan_id=2)
    (c,) = ReportCycle(fm)._newer_than_sent([plan])
    assert c.stamp_s > hold.stamp_s and c.expires_s == pytest.approx(plan.expires_s)
    assert c.waypoints == plan.waypoints
    v = MockAgv("agv02", paper_cells, P[9], paper_plant.params.speed_mps)
    assert v.on_command(hold, 0.6)[0]
    assert v.on_command(c, 0.7)[0]
    w = MockAgv("agv02", paper_cells, P[9], paper_plant.params.speed_mps)
    assert w.on_command(hold, 0.6)[0]
    ok, why = w.on_command(plan, 0.7)  # as it was stamped: not taken
    assert not ok and "not newer" in why
    fm.shutdown()


def test_an_agv_stopped_between_two_cells_is_kept_clear_of_on_the_side_it_leans_to(
        paper_plant, paper_cells, lane):
    """Broken down 0.15 m past its cell's centre towards the next: the others keep the
    safety distance from that next cell too (planned at its cell alone, one drove to 1.35 m
    of its body: the first breakdown measurement)."""
    P, _ = lane
    cfg, fm = _fleet(paper_plant, paper_cells)
    for f in paper_plant.fleet:
        assert _report(fm, paper_cells, f.agv_id, paper_cells.node_cell[f.start], 0.0) is None
    _report(fm, paper_cells, "agv01", P[14], 0.5, STATUS_ERROR, 0.0, xy=(7.15, 0.0))
    res = fm.tracker.snapshot(0.5, 1, 5.0)
    assert res.regions.get("agv01") == frozenset({P[15]})
    _report(fm, paper_cells, "agv01", P[14], 1.5, STATUS_ERROR, 0.0, xy=(7.0, 0.0))
    assert "agv01" not in fm.tracker.snapshot(1.5, 2, 5.0).regions  # on the centre
    fm.shutdown()


def test_a_hold_on_a_clock_standing_at_the_last_commands_instant_is_still_newer(paper_cells,
                                                                             lane):
    """Lockstep: the clock stands at the cycle instant, and an AGV's error report at that
    instant calls for holds stamped at it too: a hold the vehicle refused as not newer would
    leave it driving."""
    P, _ = lane
    prev = _cmd(paper_cells, "Y", P[8:14], t0=3.0, plan_id=7)
    hold = hold_command(prev, P[8], (4.0, 0.0), 3.0)
    assert hold.stamp_s > prev.stamp_s and hold.expires_s == pytest.approx(prev.expires_s)
    v = MockAgv("Y", paper_cells, P[8], 0.5)
    assert v.on_command(prev, 3.0)[0]
    assert v.on_command(hold, 3.0)[0]


def test_an_agv_reported_past_its_schedule_is_held_where_it_reported(paper_cells, lane):
    P, near = lane
    cmds = {"Y": _cmd(paper_cells, "Y", P[8:14])}
    (h,) = stop_holds({"X": {P[13], P[14], P[15]}}, cmds, 0.5, near, {"Y": (4.6, 0.0)})
    assert h.xy == pytest.approx((4.6, 0.0)) and h.cell == P[9]  # a move later than 0.5 s's


def test_the_next_command_of_an_agv_held_between_cells_starts_where_it_stands(
        paper_plant, paper_cells, lane):
    """Held a little past its cell's centre, it is next told to drive on from there, not
    from the centre behind it; held short of its next cell's centre, it drives on from that
    centre (from where it stands, the first move would be longer than a step's drive)."""
    P, _ = lane
    cfg, fm = _fleet(paper_plant, paper_cells)
    rc = ReportCycle(fm)
    go = _cmd(paper_cells, "agv02", [P[8], P[8], P[9], P[10]], t0=3.0, plan_id=2)
    _report(fm, paper_cells, "agv02", P[8], 2.5, speed=0.0, xy=(4.15, 0.0))
    (c,) = rc._starts_where_reported([go])
    assert [w.x for w in c.waypoints] == pytest.approx([4.15, 4.15, 4.5, 5.0])
    _report(fm, paper_cells, "agv02", P[9], 2.6, speed=0.0, xy=(4.4, 0.0))
    go9 = _cmd(paper_cells, "agv02", [P[9], P[10]], t0=3.0, plan_id=3)
    (c,) = rc._starts_where_reported([go9])
    assert [w.x for w in c.waypoints] == pytest.approx([4.5, 5.0])
    fm.shutdown()


def test_localisation_noise_is_not_a_body_between_two_cells(paper_plant, paper_cells, lane):
    P, _ = lane
    cfg, fm = _fleet(paper_plant, paper_cells)
    for f in paper_plant.fleet:
        x, y = map(float, paper_cells.xy[paper_cells.node_cell[f.start]])
        _report(fm, paper_cells, f.agv_id, None, 0.0, STATUS_ERROR, 0.0, xy=(x + 0.005,
                                                                            y + 0.003))
    assert not fm.tracker.snapshot(0.5, 1, 5.0).regions
    fm.shutdown()
