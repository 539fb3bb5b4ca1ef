"""Soak seeds 424185324 (rings5x5, 17 AGVs, sa) and 2119900799 (grid5x4, 5 AGVs, greedy):
unresolved deadlocks that are not a coordination rule's doing.

In both runs a ``share_id`` fault (a second vehicle publishing under the AGV's id) made the
planner command the real AGV from the twin's cell; the AGV refused that command in the first
half of a move between two cells and stopped there (the mock AGV stops with STATUS_ERROR on a
refused command), 0.23 m past its cell's centre. From then on every command it got was a hold
at its reported position (``ReportCycle._starts_where_reported``, issue 15 item 2: never hold
an AGV behind where it says it stands; its nearest cell is still the held cell), and the
mock AGV refuses every waypoint farther than 0.05 m from its cell's centre
(``MockAgv._check``). So it stayed in ERROR, a fixed obstacle, for the rest of the run (it
is "flagged": bad input agv_error), and the AGVs queued behind it on its one-way lanes were
the unresolved deadlocks (10 and 4). With either side changed (no hold at the reported
position, or the mock accepting a waypoint whose position lies in its cell, as
``TimedWaypoint.msg`` says: "position (in cell)") both seeds end with 0 deadlocks.

Fixed in the mock AGV (``ros/mock_vehicle.py``): a waypoint may lie anywhere in its cell,
and the vehicle holds where the hold says (it does not jump back to the centre). Diagnosed
by a helper, which checked both fixes on the two replays (0 deadlocks each).
"""

from __future__ import annotations

import math

import pytest

from agv_fleet_manager.control.messages import (
    STATUS_ERROR,
    CommandSpec,
    StateReport,
    WaypointSpec,
)

from .test_report_cycle import _setup

pytestmark = pytest.mark.sim


def test_an_agv_that_stopped_mid_move_on_a_refused_command_takes_its_next_hold(
        paper_plant, paper_cells):
    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    ids = list(agvs)
    T = cfg.planning.period_s

    def report(t):
        for a in ids:
            st = agvs[a].update(t)
            assert fm.report_state(StateReport(a, t, st.x, st.y, st.speed_mps, st.status),
                                   now_s=t) is None or a == victim

    def deliver(res, t):
        out = {}
        for c in res.commands:
            agvs[c.agv_id].update(t)
            out[c.agv_id] = agvs[c.agv_id].on_command(c, t)
        return out

    victim = None
    report(0.0)
    res = rc.run(0.0, cfg, clock=lambda: 0.0, wait=False)
    got = deliver(res, 0.0)
    assert all(ok for ok, _ in got.values()), got
    # an AGV whose command moves it at once
    victim = next(c.agv_id for c in res.commands
                  if c.waypoints[1].cell != c.waypoints[0].cell)
    v = agvs[victim]
    # 0.46 s into its first move (0.23 m of a 0.5 m cell), it gets a command that puts it on
    # another cell (what the twin of a share_id fault made the planner send): refused, stopped
    t = 0.46
    v.update(t)
    assert v.target is not None
    other = next(c for c in range(paper_cells.num_cells) if c not in (v.cell, v.target))
    x, y = map(float, paper_cells.xy[other])
    bad = CommandSpec(victim, 10_000, t, (WaypointSpec(t, x, y, other),), 5.0, True)
    ok, _ = v.on_command(bad, t)
    assert not ok and v.status == STATUS_ERROR
    stopped_at = v.xy
    assert 0.1 < math.dist(stopped_at, paper_cells.xy[v.cell]) < 0.25
    # the planner holds it where it reports; it must take that hold (and so leave ERROR)
    for k in (1, 2):
        report(k * T - 0.5)
        res = rc.run(k * T, cfg, clock=lambda k=k: k * T, wait=False)
        got = deliver(res, k * T)
        assert got[victim][0], got[victim]
        if k == 1:  # held where it stands: no jump back to its cell's centre
            v.update(k * T + 0.5)
            assert math.dist(v.xy, stopped_at) < 1e-9, (v.xy, stopped_at)
    assert v.status != STATUS_ERROR
