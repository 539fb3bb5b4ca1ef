"""State reports that cannot be true (issue 15 items 1 and 3), in the fleet manager without
ROS: stamps in the future or far in the past are refused as such; reports under one id
that jump farther than the AGV can drive, again and again, are a duplicate id: refused,
reported, and the places they come from are obstacles in the snapshot."""

from __future__ import annotations

from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.control.fleet import FleetManager
from agv_fleet_manager.control.messages import STATUS_MOVING, StateReport, TaskSpec
from agv_fleet_manager.control.report_checks import COMPLIANCE_HOLD_S


def _manager(paper_plant, paper_cells, config):
    ids = [f.agv_id for f in paper_plant.fleet]
    fm = FleetManager(paper_cells, config, make_controller("greedy", paper_plant, paper_cells,
                                                           config), ids)
    return fm, ids


def _at(cells, node, agv, t):
    x, y = cells.xy[cells.node_cell[node]]
    return StateReport(agv, t, float(x), float(y), 0.0, STATUS_MOVING)


def _start(fm, paper_plant, cells, t=0.0):
    for f in paper_plant.fleet:
        assert fm.set_task(TaskSpec(f"t-{f.agv_id}", f.agv_id, route=f.route)) is None
        assert fm.report_state(_at(cells, f.start, f.agv_id, t), now_s=t) is None


def test_future_and_past_stamps_are_refused_and_named(paper_plant, paper_cells, config):
    fm, ids = _manager(paper_plant, paper_cells, config)
    _start(fm, paper_plant, paper_cells, t=100.0)
    a = paper_plant.fleet[0]
    ahead = 100.0 + config.period_s + 5.0
    p = fm.report_state(_at(paper_cells, a.start, a.agv_id, ahead), now_s=100.0)
    assert p is not None and p.kind == "future_stamp"
    assert "in the future" in p.detail and f"{ahead:.3f}" in p.detail
    # a stamp one period ahead (a simulated clock that advances after the states) is fine
    assert fm.report_state(_at(paper_cells, a.start, a.agv_id, 100.0 + config.period_s),
                           now_s=100.0) is None
    p = fm.report_state(_at(paper_cells, a.start, a.agv_id, 50.0), now_s=100.0)
    assert p is not None and p.kind == "past_stamp" and "50.000" in p.detail
    # without a clock (bag replay feeds recorded stamps) nothing is refused for its stamp
    assert fm.report_state(_at(paper_cells, a.start, a.agv_id, 200.0)) is None


def test_one_teleport_is_followed_but_a_shared_id_is_a_duplicate(paper_plant, paper_cells,
                                                                 config):
    fm, ids = _manager(paper_plant, paper_cells, config)
    _start(fm, paper_plant, paper_cells)
    a = paper_plant.fleet[0]
    far = max(paper_plant.graph.nodes, key=lambda n: (
        (paper_cells.xy[paper_cells.node_cell[n]] - paper_cells.xy[
            paper_cells.node_cell[a.start]]) ** 2).sum())
    # one jump (a relocalisation): taken
    assert fm.report_state(_at(paper_cells, far, a.agv_id, 1.0), now_s=1.0) is None
    assert fm.vehicles[0].cell == paper_cells.node_cell[far]
    assert fm.report_state(_at(paper_cells, far, a.agv_id, 2.0), now_s=2.0) is None
    # then reports alternate between two places: a duplicate id
    problems = [fm.report_state(_at(paper_cells, n, a.agv_id, t), now_s=t)
                for t, n in ((3.0, a.start), (4.0, far), (5.0, a.start), (6.0, far))]
    dup = [p for p in problems if p is not None]
    assert dup and all(p.kind == "duplicate_id" for p in dup)
    assert "two publishers or two vehicles" in dup[-1].detail
    res = fm.cycle_snapshot(6.0, 1, stale_after_s=5.0)
    assert a.agv_id in res.stale
    ghosts = [e for e in res.snapshot.agvs if fm.is_ghost(e.agv_id)]
    mine = next(e for e in res.snapshot.agvs if e.agv_id == a.agv_id)
    cells_held = {mine.path_ahead[0]} | {g.path_ahead[0] for g in ghosts}
    assert {paper_cells.node_cell[a.start], paper_cells.node_cell[far]} <= cells_held
    assert all(not g.active for g in ghosts) and not mine.active
    # the plan keeps everyone clear of both places, and no command goes to a ghost
    dec = fm.plan_cycle(6.0, 1, stale_after_s=5.0, deadline_s=5.0, require_all=False)
    assert dec.outcome.validation_ok
    # resolved once no report has jumped for the window: a good report is taken again
    t = 6.0
    for _ in range(12):
        t += 1.0
        last = fm.report_state(_at(paper_cells, far, a.agv_id, t), now_s=t)
    assert last is None and fm.vehicles[0].bad is None
    assert not [e for e in fm.cycle_snapshot(t, 2, 5.0).snapshot.agvs
                if fm.is_ghost(e.agv_id)]
    fm.shutdown()


def test_an_agv_that_stands_while_told_to_move_is_non_compliant_the_others_not(
        paper_plant, paper_cells, config):
    """Commands handed out every period; every AGV reports once a second where its command
    puts it, except one that stands: it is flagged after two commands, planned as an
    obstacle where it stands (hold commands), and the followers are never flagged."""
    from agv_fleet_manager.control.messages import build_commands, command_cell_at

    fm, ids = _manager(paper_plant, paper_cells, config)
    _start(fm, paper_plant, paper_cells)
    lazy = paper_plant.fleet[0]
    flagged, others = [], []
    t = 0.0
    for cycle in range(1, 7):
        dec = fm.plan_cycle(t, cycle, stale_after_s=2.0, deadline_s=5.0, require_all=False)
        cmds = build_commands(dec.outcome.plan, t, paper_cells, config.dt_s,
                              config.horizon_s, cycle)
        fm.hand_out(dec.outcome.plan, cmds)
        for k in range(1, int(config.period_s) + 1):
            tt = t + k * config.dt_s
            for c in cmds:
                if c.agv_id == lazy.agv_id:
                    p = fm.report_state(_at(paper_cells, lazy.start, c.agv_id, tt), now_s=tt)
                    flagged.append((tt, p.kind if p else None))
                else:
                    x, y = paper_cells.xy[command_cell_at(c, tt)]
                    p = fm.report_state(StateReport(c.agv_id, tt, float(x), float(y), 0.5,
                                                    STATUS_MOVING), now_s=tt)
                    others.append(p)
        t += config.period_s
    assert all(p is None for p in others), [p for p in others if p][:3]
    kinds = [k for _, k in flagged]
    first = kinds.index("non_compliant")
    # flagged within two commands; then it stays flagged until it has followed its (hold)
    # commands for COMPLIANCE_HOLD_S, and is flagged again when it stands once more
    assert first <= 2 * int(config.period_s)
    assert all(k == "non_compliant" for k in kinds[first:first + int(COMPLIANCE_HOLD_S)])
    assert kinds[-1] == "non_compliant"
    p = fm.tracker.tracks[lazy.agv_id].bad
    assert p.kind == "non_compliant" and "non-compliant" in p.detail
    snap = fm.cycle_snapshot(t, 99, 2.0).snapshot
    me = next(a for a in snap.agvs if a.agv_id == lazy.agv_id)
    assert me.path_ahead == (paper_cells.node_cell[lazy.start],) and not me.active
    fm.shutdown()
