"""Node logic without DDS: parameters, pose → cell and route progress, staleness and bad
input, snapshots, commands, the planning cycle's deadline and fallbacks, the mock AGV, the
dispatcher, the lockstep clock, the independent monitor, packaging. Nothing here imports
rclpy (checked)."""

from __future__ import annotations

import ast
import math
import random
import re
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml

from agv_fleet_manager.control.cycle import PlanningCycle
from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.control.messages import (
    STATUS_HOLDING,
    STATUS_MOVING,
    CommandSpec,
    StateReport,
    TaskSpec,
    WaypointSpec,
    build_commands,
    executed_working_rate,
)
from agv_fleet_manager.control.tracking import FleetTracker
from agv_fleet_manager.core import (
    AgvSnapshot,
    CellGraph,
    FleetSnapshot,
    Plan,
    PlanningConfig,
    PlanValidator,
    RouteDatabase,
    plant_from_dict,
)
from agv_fleet_manager.ros import config as rcfg
from agv_fleet_manager.ros import env as ros_env
from agv_fleet_manager.ros.fleet_observer import FleetObserver, LaneGeometry
from agv_fleet_manager.ros.lockstep import LockstepClock
from agv_fleet_manager.ros.mock_vehicle import MockAgv
from agv_fleet_manager.ros.task_feeds import RandomStationTasks, loop_tasks
from agv_fleet_manager.sim.simulator import Simulator

from .conftest import GRID_MAP, GRID_PAIRS, ROOT

LOGIC_MODULES = ["config", "mock_vehicle", "task_feeds", "fleet_observer",
                 "lockstep", "env", "demo"]


@pytest.fixture()
def tracker(paper_plant, paper_cells, config):
    ids = [f.agv_id for f in paper_plant.fleet]
    tr = FleetTracker(paper_cells, RouteDatabase(paper_cells), ids, config, 0.5)
    for t in loop_tasks(paper_plant):
        assert tr.set_task(t) is None
    return tr


def report(agv, t, xy, **kw):
    return StateReport(agv, t, float(xy[0]), float(xy[1]), **kw)


def start_xy(plant, cells, agv):
    node = {f.agv_id: f.start for f in plant.fleet}[agv]
    return cells.xy[cells.node_cell[node]]


# ---------------------------------------------------------------------------------------------
# Parameters


def _yaml_params(name):
    doc = yaml.safe_load((ROOT / "config/params" / f"{name}.yaml").read_text())
    (section,) = doc.values()
    return section["ros__parameters"]


@pytest.mark.parametrize("name, specs", [
    ("planner", rcfg.PLANNER_PARAMS), ("mock_agv", rcfg.MOCK_AGV_PARAMS),
    ("task_dispatcher", rcfg.DISPATCHER_PARAMS), ("sim_clock", rcfg.CLOCK_PARAMS),
    ("fleet_monitor", rcfg.MONITOR_PARAMS)])
def test_params_files_only_set_declared_parameters_within_range(name, specs):
    vals = _yaml_params(name)
    declared = {s.name: s for s in specs}
    assert set(vals) <= set(declared), set(vals) - set(declared)
    rcfg.read_params(specs, vals)  # types and ranges
    for s in specs:
        if s.range is not None:
            assert s.range[0] <= s.default <= s.range[1], s.name
        if s.kind in ("float", "int"):
            assert s.range is not None, f"{s.name} has no range for its descriptor"


def test_planner_yaml_freezes_into_the_paper_config(paper_plant):
    cfg = rcfg.planner_config_from_params(_yaml_params("planner"), paper_plant.params,
                                          [f.agv_id for f in paper_plant.fleet])
    assert cfg.solver == "sa" and cfg.backup_solver == "greedy"
    assert cfg.planning.horizon_steps == 5 and cfg.planning.execute_steps == 3
    assert cfg.planning.safety_distance_m == paper_plant.params.safety_distance_m
    assert cfg.command_validity_s == cfg.planning.horizon_s  # 0 means the horizon
    assert cfg.agv_ids == tuple(f.agv_id for f in paper_plant.fleet)
    assert cfg.require_all_agvs
    with pytest.raises(AttributeError):
        cfg.solver = "highs"  # frozen


@pytest.mark.parametrize("change, exc, words", [
    ({"deadline_s": 2.5, "time_limit_s": 2.6}, ValueError, ["time_limit_s", "2.6"]),
    ({"deadline_s": 5.0}, ValueError, ["deadline_s", "5.0", "period_s"]),
    ({"period_s": 6.0}, ValueError, ["period_s", "horizon_s"]),
    ({"solver": "warp"}, ValueError, ["'warp'", "highs", "conventional"]),
    ({"backup_solver": "conventional"}, ValueError, ["backup_solver", "greedy"]),
    ({"dt_s": "1"}, TypeError, ["dt_s", "'1'"]),
    ({"dt_s": 0.0}, ValueError, ["dt_s", "out of range"]),
    ({"command_validity_s": 2.0}, ValueError, ["command_validity_s", "period_s"]),
    ({"agv_ids": ["agv 1"]}, ValueError, ["'agv 1'", "letters"]),
    ({"agv_ids": ["a", "a"]}, ValueError, ["duplicate"]),
    ({"agv_topic_prefix": "agv"}, ValueError, ["'/'"]),
    ({"frobnicate": 1}, ValueError, ["frobnicate", "known"]),
])
def test_planner_config_refuses_with_value_and_fix(paper_plant, change, exc, words):
    with pytest.raises(exc) as ei:
        rcfg.planner_config_from_params(change, paper_plant.params, ["agv01"])
    for w in words:
        assert w in str(ei.value), (w, str(ei.value))


def test_solver_refusal_names_unknown_and_unavailable(monkeypatch):
    assert rcfg.solver_refusal("sa") == "" and rcfg.solver_refusal("conventional") == ""
    why = rcfg.solver_refusal("warp")
    assert "unknown solver 'warp'" in why and "highs" in why
    from agv_fleet_manager.solvers import base, registry

    monkeypatch.setattr(registry, "availability",
                        lambda n: base.Availability(False, "no licence for gurobipy"))
    why = rcfg.solver_refusal("gurobi")
    assert "unavailable" in why and "no licence for gurobipy" in why


def test_other_node_configs():
    c = rcfg.mock_agv_config_from_params({"agv_ids": ["agv01", "agv02"]})
    assert c.agv_ids == ("agv01", "agv02")
    assert rcfg.mock_agv_config_from_params({"agv_id": "agv03"}).agv_ids == ("agv03",)
    with pytest.raises(ValueError, match="agv_id"):
        rcfg.mock_agv_config_from_params({})
    with pytest.raises(ValueError, match="start_nodes"):
        rcfg.mock_agv_config_from_params({"agv_ids": ["a", "b"], "start_nodes": ["n0_0"]})
    with pytest.raises(ValueError, match="multiple of 'step_s'"):
        rcfg.clock_config_from_params({"step_s": 0.4, "sync_period_s": 3.0}, ["a"])
    with pytest.raises(ValueError, match="'loops' or 'random'"):
        rcfg.dispatcher_config_from_params({"mode": "fifo"}, ["a"])
    assert rcfg.resolve_plant_file("paper").name == "paper_plant.yaml"
    with pytest.raises(ValueError, match="not found"):
        rcfg.resolve_plant_file("atlantis")


# ---------------------------------------------------------------------------------------------
# Pose → cell, route progress, staleness, bad input


def test_pose_maps_to_cell_and_progress_follows_the_route(tracker, paper_plant, paper_cells):
    route = RouteDatabase(paper_cells).loop("circumference")
    start = paper_cells.node_cell["n0_0"]
    i0 = route.index(start)
    xy = paper_cells.xy
    for k in range(0, 30):
        c = route[(i0 + k) % len(route)]
        assert tracker.update_state(report("agv01", float(k), xy[c])) is None
        snap = tracker.snapshot(float(k), k, 1.0).snapshot
        a = next(s for s in snap.agvs if s.agv_id == "agv01")
        assert a.active and a.cell == c
        assert a.path_ahead[:6] == tuple(route[(i0 + k + j) % len(route)] for j in range(6))
    # between two cells: the nearer end; exactly halfway: the one reached
    c1, c2 = route[(i0 + 30) % len(route)], route[(i0 + 31) % len(route)]
    for f, want in ((0.5, c1), (0.6, c2)):
        p = xy[c1] + f * (xy[c2] - xy[c1])
        tracker.update_state(report("agv01", 30.0 + f, p))
        assert tracker.tracks["agv01"].cell == want


def figure_eight():
    """A loop route through node c twice (two 2 m squares sharing corner c)."""
    nodes = [("c", 0, 0), ("a", 2, 0), ("b", 2, 2), ("d", 0, 2), ("e", -2, 0), ("f", -2, -2),
             ("g", 0, -2)]
    lanes = [("c", "a"), ("a", "b"), ("b", "d"), ("d", "c"), ("c", "e"), ("e", "f"),
             ("f", "g"), ("g", "c")]
    return plant_from_dict({
        "name": "eight", "nodes": [{"id": n, "x": x, "y": y} for n, x, y in nodes],
        "lanes": [{"from": u, "to": v} for u, v in lanes],
        "routes": [{"id": "eight", "nodes": ["c", "a", "b", "d", "c", "e", "f", "g"]}],
        "fleet": [{"id": "r1", "route": "eight", "start": "c"}]}, "eight")


def test_route_through_a_cell_twice_takes_the_occurrence_ahead():
    plant = figure_eight()
    cfg = PlanningConfig()
    cells = CellGraph(plant, cfg.cell_length_m)
    routes = RouteDatabase(cells)
    tr = FleetTracker(cells, routes, ["r1"], cfg)
    tr.set_task(TaskSpec("t", "r1", (), True, "eight"))
    loop = routes.loop("eight")
    c = cells.node_cell["c"]
    assert [i for i, x in enumerate(loop) if x == c] == [0, 16]
    for k in range(0, 40):  # two laps and a half, one cell per report
        tr.update_state(report("r1", float(k), cells.xy[loop[k % 32]]))
        assert tr.tracks["r1"].index == k  # never jumps back to the other visit of c
        ahead = tr.snapshot(float(k), k, 1.0).snapshot.agvs[0].path_ahead
        assert ahead[1] == loop[(k + 1) % 32]
    # at c the second time the path continues to e, not to a
    tr2 = FleetTracker(cells, routes, ["r1"], cfg)
    tr2.set_task(TaskSpec("t", "r1", (), True, "eight"))
    for k in range(0, 17):
        tr2.update_state(report("r1", float(k), cells.xy[loop[k]]))
    ahead = tr2.snapshot(16.0, 1, 1.0).snapshot.agvs[0].path_ahead
    e_side = cells.lane_cells[("c", "e")][1]
    assert ahead[0] == c and ahead[1] == e_side


def test_stale_and_missing_agvs_are_obstacles_or_left_out(tracker, paper_plant, paper_cells):
    tracker.update_state(report("agv01", 0.0, start_xy(paper_plant, paper_cells, "agv01")))
    tracker.update_state(report("agv02", 4.5, start_xy(paper_plant, paper_cells, "agv02")))
    res = tracker.snapshot(5.0, 1, stale_after_s=1.0)
    by = {a.agv_id: a for a in res.snapshot.agvs}
    assert not by["agv01"].active and by["agv01"].path_ahead == (
        paper_cells.node_cell["n0_0"],)
    assert by["agv02"].active and len(by["agv02"].path_ahead) > 1
    assert "agv01" in res.stale and "agv02" not in res.stale
    assert set(res.missing) == {f"agv{i:02d}" for i in range(3, 11)}
    assert set(res.missing) <= set(res.stale) and "agv03" not in by
    assert any("agv01" in n and "5.00 s old" in n for n in res.notes)


def test_off_plant_pose_is_reported_and_the_agv_held_as_an_obstacle(tracker, paper_plant,
                                                                    paper_cells):
    xy = start_xy(paper_plant, paper_cells, "agv03")
    tracker.update_state(report("agv03", 1.0, xy))
    p = tracker.update_state(report("agv03", 2.0, (1000.0, 1000.0)))
    assert p.kind == "off_plant" and p.agv_id == "agv03"
    assert "(1000.000, 1000.000)" in p.detail and "off_plant_tolerance_m" in p.detail
    a = next(s for s in tracker.snapshot(2.0, 1, 1.0).snapshot.agvs if s.agv_id == "agv03")
    assert not a.active and a.cell == paper_cells.node_cell["n3_2"]
    # an older bad sample is reported too, but does not override newer good news
    tracker.update_state(report("agv03", 2.5, xy))
    p = tracker.update_state(report("agv03", 2.2, (-50.0, 3.0)))
    assert p.kind == "off_plant" and tracker.tracks["agv03"].bad is None
    # a pose 0.3 m beside the lane is on the plant (tolerance 0.5 m)
    assert tracker.update_state(report("agv03", 3.0, xy + np.array([0.0, 0.3]))) is None
    assert next(s for s in tracker.snapshot(3.0, 2, 1.0).snapshot.agvs
                if s.agv_id == "agv03").active


@pytest.mark.parametrize("kw, topic, words", [
    ({"x": math.nan}, "agv04", ["pose.position.x", "nan"]),
    ({"speed_mps": -1.0}, "agv04", ["speed_mps", "-1.0", "magnitude"]),
    ({"status": 9}, "agv04", ["status", "9"]),
    ({"stamp_s": math.inf}, "agv04", ["header.stamp"]),
    ({"agv_id": "agv07"}, "agv04", ["'agv07'", "own topic"]),
    ({"agv_id": ""}, "agv04", ["empty agv_id"]),
    ({"quaternion": (0.0, 0.0, math.nan, 1.0)}, "agv04", ["orientation"]),
])
def test_malformed_states_are_reported_with_the_bad_value(tracker, kw, topic, words):
    base = dict(agv_id="agv04", stamp_s=1.0, x=10.0, y=0.0)
    base.update(kw)
    p = tracker.update_state(StateReport(**base), topic)
    assert p is not None and p.kind == "malformed" and p.agv_id == topic
    for w in words:
        assert w in p.detail, (w, p.detail)


def test_unknown_agv_and_bad_tasks(tracker):
    p = tracker.update_state(StateReport("ghost", 1.0, 0.0, 0.0))
    assert p.kind == "unknown_agv" and "'ghost'" in p.detail and "agv_ids" in p.detail
    assert [q.agv_id for q in tracker.unknown_ids(["agv01", "ghost", "zz"])] == ["ghost", "zz"]
    assert tracker.set_task(TaskSpec("t1", "agv01", (), True, "moebius")).kind == "bad_task"
    assert "unknown station" in tracker.set_task(TaskSpec("t2", "agv01", ("mars",), False)).detail
    assert tracker.set_task(TaskSpec("t3", "ghost", (), True, "west")).kind == "unknown_agv"


def test_station_task_from_inside_a_lane(paper_plant, paper_cells, config):
    tr = FleetTracker(paper_cells, RouteDatabase(paper_cells), ["agv01"], config)
    lane = paper_cells.lane_cells[("n0_0", "n1_0")]
    tr.update_state(report("agv01", 0.0, paper_cells.xy[lane[5]]))
    assert tr.set_task(TaskSpec("go", "agv01", ("dock3",), False)) is None
    a = tr.snapshot(0.0, 1, 1.0).snapshot.agvs[0]
    assert a.active and a.path_ahead[0] == lane[5] and a.path_ahead[1] == lane[6]
    path = tr.tracks["agv01"].path
    assert path[-1] == paper_cells.node_cell["n3_2"] and tr.tracks["agv01"].loop_start is None
    moves = set(zip(path, path[1:]))
    assert moves <= paper_cells.directed_moves
    for k, c in enumerate(path):
        tr.update_state(report("agv01", 1.0 + k, paper_cells.xy[c]))
    assert tr.task_done("agv01")
    assert not tr.snapshot(1.0 + len(path), 2, 1.0).snapshot.agvs[0].active


def test_wait_fresh_blocks_until_the_states_arrive(tracker, paper_plant, paper_cells):
    for f in paper_plant.fleet:
        tracker.update_state(report(f.agv_id, 2.5, start_xy(paper_plant, paper_cells,
                                                            f.agv_id)))
    assert not tracker.wait_fresh(3.0, 1.0, timeout_s=0.05)

    def late():
        for f in paper_plant.fleet:
            tracker.update_state(report(f.agv_id, 3.0, start_xy(paper_plant, paper_cells,
                                                                f.agv_id)))

    th = threading.Timer(0.05, late)
    th.start()
    t0 = time.monotonic()
    assert tracker.wait_fresh(3.0, 1.0, timeout_s=5.0)
    assert time.monotonic() - t0 < 4.0
    th.join()


def test_a_lagging_agv_is_predicted_along_its_last_command(tracker, paper_plant, paper_cells,
                                                             config):
    """A state from before the cycle instant (late, not stale): the AGV has followed its last
    command since, so the snapshot starts it where that command has taken it."""
    route = RouteDatabase(paper_cells).loop("circumference")
    i0 = route.index(paper_cells.node_cell["n0_0"])
    cells_ahead = [route[(i0 + k) % len(route)] for k in range(6)]
    tracker.update_state(report("agv01", 3.0, paper_cells.xy[cells_ahead[0]]))
    tracker.note_commands([cmd_along(paper_cells, cells_ahead, 3.0)])
    tracker.update_state(report("agv01", 5.0, paper_cells.xy[cells_ahead[2]]))
    res = tracker.snapshot(6.0, 2, stale_after_s=1.5)  # its 6.0 s state is late
    a = next(x for x in res.snapshot.agvs if x.agv_id == "agv01")
    assert a.active and a.cell == cells_ahead[3]
    assert any("at cell" in n and "plan 1" in n for n in res.notes)
    # not following it (seen elsewhere than the command said): it stands where it was seen
    tracker.note_commands([cmd_along(paper_cells, [cells_ahead[4]] * 6, 5.0, plan_id=2)])
    a = next(x for x in tracker.snapshot(6.0, 3, 1.5).snapshot.agvs if x.agv_id == "agv01")
    assert a.cell == cells_ahead[2]
    # stale (older than stale_after_s, or 2.5 of its report intervals of 2 s): a fixed
    # obstacle where its commands have taken it, which is where it stopped when the last
    # expired (plan 3 goes on from where plan 1 put it at 5.0, valid 3 s: to 8.0)
    tracker.note_commands([cmd_along(paper_cells, cells_ahead[2:], 5.0, plan_id=3,
                                     valid=3.0)])
    res = tracker.snapshot(7.0, 4, stale_after_s=1.0)  # 2 s old: it reports every 2 s
    assert "agv01" not in res.stale
    for now, k in ((10.5, 5), (20.0, 5)):
        res = tracker.snapshot(now, 5, stale_after_s=1.0)
        a = next(x for x in res.snapshot.agvs if x.agv_id == "agv01")
        assert not a.active and a.path_ahead == (cells_ahead[k],) and "agv01" in res.stale
    # a fresh state always wins
    tracker.update_state(report("agv01", 6.0, paper_cells.xy[cells_ahead[2]]))
    assert next(x for x in tracker.snapshot(6.0, 4, 1.5).snapshot.agvs
                if x.agv_id == "agv01").cell == cells_ahead[2]


# ---------------------------------------------------------------------------------------------
# Commands and the planning cycle


def paper_snapshot(plant, cells, tracker, t=0.0, cycle=1):
    for f in plant.fleet:
        tracker.update_state(report(f.agv_id, t, start_xy(plant, cells, f.agv_id)))
    return tracker.snapshot(t, cycle, 1.0).snapshot


def test_build_commands_time_stamps_every_waypoint(paper_plant, paper_cells, config, tracker):
    snap = paper_snapshot(paper_plant, paper_cells, tracker, 12.0)
    plan = make_controller("highs", paper_plant, paper_cells, config).plan(snap)
    cmds = build_commands(plan, 12.0, paper_cells, 1.0, 5.0, 7)
    assert [c.agv_id for c in cmds] == list(plan.agv_ids)
    for i, c in enumerate(cmds):
        assert c.plan_id == 7 and c.stamp_s == 12.0 and c.expires_s == 17.0
        assert [w.stamp_s for w in c.waypoints] == [12.0 + k for k in range(6)]
        assert [w.cell for w in c.waypoints] == list(plan.trajectories[i])
        for w in c.waypoints:
            assert (w.x, w.y) == tuple(paper_cells.xy[w.cell])
        assert c.hold == (len(set(plan.trajectories[i])) == 1)
    rate = executed_working_rate(plan, snap, 3)
    moved = sum(int((plan.trajectories[i, 1:4] != plan.trajectories[i, :3]).any())
                for i in range(len(cmds)))
    assert rate == pytest.approx(moved / 10)


class Scripted:
    """A controller that delegates, sleeps, raises or returns junk on request."""

    name = "scripted"

    def __init__(self, inner):
        self.inner = inner
        self.mode = "ok"
        self.release = threading.Event()

    def plan(self, snap):
        if self.mode == "slow":
            self.release.wait(10.0)
        if self.mode == "raise":
            raise RuntimeError("solver exploded")
        plan = self.inner.plan(snap)
        if self.mode == "reckless":  # the first AGV jumps onto the second one's cell
            traj = plan.trajectories.copy()
            traj[0, 1:] = traj[1, 0]
            plan = Plan(snap.cycle, plan.agv_ids, traj, np.ones(len(traj), int), 0.0,
                        "reckless")
        return plan


def execute(snap, plan, steps):
    """The snapshot ``steps`` later if everyone followed ``plan``."""
    agvs = []
    for i, a in enumerate(snap.agvs):
        k = int((plan.trajectories[i, 1:steps + 1] != plan.trajectories[i, :steps]).sum())
        agvs.append(AgvSnapshot(a.agv_id, a.path_ahead[k:], a.active))
    return FleetSnapshot(tuple(agvs), snap.time_s + steps, snap.cycle + 1)


def test_cycle_deadline_miss_falls_back_to_remainder_then_hold(paper_plant, paper_cells,
                                                               config, tracker):
    ctl = Scripted(make_controller("highs", paper_plant, paper_cells, config))
    cyc = PlanningCycle(ctl, paper_cells, config)
    validator = PlanValidator(paper_cells, 1.5, 0.5, 1.0)
    s0 = paper_snapshot(paper_plant, paper_cells, tracker, 0.0)
    o0 = cyc.run(s0, deadline_s=5.0)
    assert o0.fallback == "" and o0.validation_ok and o0.plan.backend == "highs"
    ctl.mode = "slow"
    s1 = execute(s0, o0.plan, 3)
    t0 = time.monotonic()
    o1 = cyc.run(s1, deadline_s=0.05)
    assert time.monotonic() - t0 < 2.0  # the deadline, not the solve, ended the wait
    assert o1.fallback.startswith("previous plan's remainder") and "deadline" in o1.fallback
    np.testing.assert_array_equal(o1.plan.trajectories[:, :3], o0.plan.trajectories[:, 3:])
    assert validator.validate(s1, o1.plan.trajectories).ok
    s2 = execute(s1, o1.plan, 3)
    o2 = cyc.run(s2, deadline_s=0.05)  # still busy: falls back at once
    assert "still running" in o2.fallback and o2.validation_ok
    ctl.release.set()
    ctl.mode = "ok"
    deadline = time.monotonic() + 10
    while cyc._busy is not None and not cyc._busy.done() and time.monotonic() < deadline:
        cyc._busy.result(timeout=10)
    o3 = cyc.run(execute(s2, o2.plan, 3), deadline_s=5.0)
    assert o3.fallback == "" and o3.plan.backend == "highs"
    cyc.shutdown()


def test_cycle_never_returns_a_plan_the_validator_rejects(paper_plant, paper_cells, config,
                                                          tracker):
    ctl = Scripted(make_controller("highs", paper_plant, paper_cells, config))
    cyc = PlanningCycle(ctl, paper_cells, config)
    snap = paper_snapshot(paper_plant, paper_cells, tracker, 0.0)
    validator = PlanValidator(paper_cells, 1.5, 0.5, 1.0)
    ctl.mode = "reckless"
    assert not validator.validate(snap, ctl.plan(snap).trajectories).ok  # it is unsafe
    out = cyc.run(snap, 5.0)
    assert "validator rejected" in out.fallback and out.fallback.startswith("hold")
    assert validator.validate(snap, out.plan.trajectories).ok
    ctl.mode = "raise"
    out = cyc.run(snap, 5.0)
    assert "solver exploded" in out.fallback and out.validation_ok
    assert (out.plan.trajectories == out.plan.trajectories[:, :1]).all()
    cyc.set_controller(make_controller("conventional", paper_plant, paper_cells, config))
    out = cyc.run(snap, 5.0)
    assert out.fallback == "" and out.plan.backend == "conventional"
    cyc.shutdown()


# ---------------------------------------------------------------------------------------------
# Mock AGV


def cmd_along(cells, cells_seq, t0, agv="agv01", plan_id=1, valid=5.0):
    wps = tuple(WaypointSpec(t0 + k, float(cells.xy[c, 0]), float(cells.xy[c, 1]), int(c))
                for k, c in enumerate(cells_seq))
    return CommandSpec(agv, plan_id, t0, wps, valid, len(set(cells_seq)) == 1)


def test_mock_agv_is_at_waypoint_k_at_stamp_k(paper_cells):
    lane = paper_cells.lane_cells[("n0_0", "n1_0")]
    agv = MockAgv("agv01", paper_cells, lane[0], 0.5)
    ok, why = agv.on_command(cmd_along(paper_cells, lane[:6], 10.0), 10.0)
    assert ok, why
    for k in range(6):
        st = agv.update(10.0 + k)
        assert st.cell == lane[k] and (st.x, st.y) == tuple(paper_cells.xy[lane[k]])
    st = agv.update(10.0)  # time does not run backwards for it
    assert st.cell == lane[5]
    agv2 = MockAgv("agv01", paper_cells, lane[0], 0.5)
    agv2.on_command(cmd_along(paper_cells, lane[:6], 10.0), 10.0)
    st = agv2.update(12.5)
    assert st.status == STATUS_MOVING and st.speed_mps == pytest.approx(0.5)
    mid = (paper_cells.xy[lane[2]] + paper_cells.xy[lane[3]]) / 2
    assert (st.x, st.y) == pytest.approx(tuple(mid))
    assert (st.edge_from, st.edge_to) == ("n0_0", "n1_0")
    assert st.edge_offset_m == pytest.approx(1.25)


def test_mock_agv_stops_when_its_command_expires(paper_cells):
    lane = paper_cells.lane_cells[("n0_0", "n1_0")]
    agv = MockAgv("agv01", paper_cells, lane[0], 0.5)
    agv.on_command(cmd_along(paper_cells, lane[:6], 0.0, valid=3.5), 0.0)
    poses = [(t, agv.update(t)) for t in np.arange(0.0, 8.01, 0.5)]
    stop = [s for t, s in poses if t >= 3.5]
    assert all(s.speed_mps == 0.0 and s.status == STATUS_HOLDING for s in stop)
    assert len({(s.x, s.y) for s in stop}) == 1  # stays where it stopped
    assert stop[0].x < paper_cells.xy[lane[5], 0]  # short of the last waypoint
    assert "expired" in agv.event


@pytest.mark.parametrize("make, words", [
    (lambda c, L: cmd_along(c, [L[0], L[2], L[3]], 0.0), ["not one cell along a lane"]),
    (lambda c, L: cmd_along(c, [L[3], L[4]], 0.0), ["cell", "but the AGV is at cell"]),
    (lambda c, L: cmd_along(c, list(reversed(L[:3])), -2.0), ["not one cell along"]),
    (lambda c, L: cmd_along(c, L[:4], -10.0, valid=5.0), ["expired"]),
    (lambda c, L: CommandSpec("agv01", 1, 0.0, (
        WaypointSpec(0.0, *c.xy[L[0]], L[0]), WaypointSpec(0.5, *c.xy[L[1]], L[1])), 5.0,
        False), ["speed limit"]),
])
def test_mock_agv_refuses_commands_it_cannot_follow(paper_cells, make, words):
    lane = paper_cells.lane_cells[("n0_0", "n1_0")]
    agv = MockAgv("agv01", paper_cells, lane[0], 0.5)
    ok, why = agv.on_command(make(paper_cells, lane), 0.0)
    assert not ok
    for w in words:
        assert w in why, (w, why)
    assert agv.update(3.0).cell == lane[0] and agv.moves == []


def test_mock_agv_ignores_old_and_foreign_commands(paper_cells):
    lane = paper_cells.lane_cells[("n0_0", "n1_0")]
    agv = MockAgv("agv01", paper_cells, lane[0], 0.5)
    assert agv.on_command(cmd_along(paper_cells, lane[:6], 0.0, plan_id=5), 0.0)[0]
    ok, why = agv.on_command(cmd_along(paper_cells, [lane[0]] * 6, 0.0, plan_id=4), 0.5)
    assert not ok and "not newer" in why
    assert not agv.on_command(cmd_along(paper_cells, lane[:6], 0.0, "agv02", 9), 0.5)[0]
    assert agv.update(2.0).cell == lane[2]
    hold = CommandSpec("agv01", 6, 2.0, (), 5.0, True)
    assert agv.on_command(hold, 2.0)[0]
    assert agv.update(4.0).cell == lane[2] and agv.update(4.0).speed_mps == 0.0


def test_mock_agv_never_drives_through_a_cell_no_command_gave_it(paper_cells):
    rng = random.Random(3)
    route = RouteDatabase(paper_cells).loop("circumference")
    agv = MockAgv("agv01", paper_cells, route[0], 0.5)
    pos, plan_id, given = 0, 0, set()
    t = 0.0
    for _ in range(300):
        plan_id += 1
        kind = rng.random()
        cur = route.index(agv.cell) if agv.cell in route else pos
        seq = []
        i = cur
        for _k in range(6):
            seq.append(route[i % len(route)])
            if rng.random() < 0.7:
                i += 1
        if kind < 0.1:  # junk: start somewhere else
            seq = [route[(cur + rng.choice([2, 5, 9])) % len(route)]] + seq[1:]
        elif kind < 0.2:  # junk: jump ahead in the middle
            seq = seq[:2] + [route[(cur + 7) % len(route)]] + seq[3:]
        c = cmd_along(paper_cells, seq, t, plan_id=plan_id, valid=rng.choice([2.0, 3.5, 5.0]))
        ok, _ = agv.on_command(c, t)
        if ok:
            given |= set(zip(seq, seq[1:]))
        for _s in range(rng.choice([1, 2, 3, 6, 8])):
            t += 0.5
            agv.update(t)
    assert agv.moves, "it never moved"
    assert set(agv.moves) <= given
    assert set(agv.moves) <= paper_cells.directed_moves


# ---------------------------------------------------------------------------------------------
# Dispatcher, clock, monitor


def test_dispatcher_tasks(paper_plant):
    tasks = loop_tasks(paper_plant)
    assert [(t.agv_id, t.route, t.loop) for t in tasks] == [
        (f.agv_id, f.route, True) for f in paper_plant.fleet]
    with pytest.raises(ValueError, match="ghost"):
        loop_tasks(paper_plant, ["ghost"])
    a = RandomStationTasks(paper_plant, ["agv01"], seed=4)
    b = RandomStationTasks(paper_plant, ["agv01"], seed=4)
    seq = [a.next_task("agv01", "dock1") for _ in range(20)]
    assert seq == [b.next_task("agv01", "dock1") for _ in range(20)]
    assert all(t.stations[0] != "dock1" and not t.loop for t in seq)
    assert len({t.stations[0] for t in seq}) == 3


def test_lockstep_clock_conditions():
    cfg = rcfg.clock_config_from_params({"step_s": 0.5, "sync_period_s": 3.0}, ["a", "b"])
    clk = LockstepClock(cfg)
    times = []
    for t in clk.times():
        times.append(t)
        if len(times) == 12:
            break
    assert times == [0.5 * k for k in range(1, 13)]
    assert [t for t in times if clk.plan_due(t)] == [3.0, 6.0]
    assert not clk.plan_due(0.0)
    assert clk.missing(3.0, {"a": 3.0, "b": 2.5}, None, True) == ["b", "planner status"]
    assert clk.missing(3.0, {"a": 3.0, "b": 3.0}, 3.0, True) == []
    assert clk.missing(3.0, {"a": 3.0, "b": 3.0}, None, False) == []  # planner gone
    assert clk.missing(10.0, {"a": 10.0, "b": 2.5}, None, False) == []  # b went silent
    assert clk.startup_missing({"a": 0.0}, False, 1) == ["state of b", "the planner's status"]
    end = rcfg.clock_config_from_params({"end_time_s": 2.0}, ["a"])
    assert list(LockstepClock(end).times()) == [0.5, 1.0, 1.5, 2.0]


def test_lane_geometry_agrees_with_the_cell_graph_at_cell_centres(paper_plant, paper_cells):
    """Distance along lanes (the monitor's information) equals the shortest path through
    the cell graph, each step its straight length (the validator measures in the plane)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    geo = LaneGeometry(paper_plant)
    c = paper_cells
    rows = np.repeat(np.arange(c.num_cells), np.diff(c.adj_indptr))
    w = np.hypot(*(c.xy[c.adj_indices] - c.xy[rows]).T)
    graph = csr_matrix((w, c.adj_indices, c.adj_indptr), shape=(c.num_cells,) * 2)
    rng = random.Random(0)
    n = c.num_cells
    for _ in range(300):
        c1 = rng.randrange(n)
        c2 = rng.choice([rng.randrange(n), c1 + rng.randint(-6, 6)]) % n
        p1, p2 = (geo.locate(*c.xy[k]) for k in (c1, c2))
        assert p1[2] < 1e-9 and p2[2] < 1e-9
        d_ref = float(dijkstra(graph, directed=False, indices=c1)[c2])
        if d_ref <= 3.0:
            assert geo.distance(p1[:2], p2[:2]) == pytest.approx(d_ref, abs=1e-9)


def test_observer_counts_violations_contacts_and_waiting(paper_plant, paper_cells):
    obs = FleetObserver(paper_plant, paper_cells, ["a", "b"], 1.0, 1.5, 1.0)
    obs.set_window(0.0, 10.0)
    lane = paper_cells.lane_cells[("n0_0", "n1_0")]
    xy = paper_cells.xy
    # a waits at lane[0]; b comes from lane[6] down to lane[2] (1.0 m): one safety episode
    b_cells = [lane[6], lane[5], lane[4], lane[3], lane[2], lane[2], lane[4]]
    for t, cb in enumerate(b_cells):
        obs.add_state("a", float(t), *xy[lane[0]])
        obs.add_state("b", float(t), *xy[cb])
    obs.finish()
    r = obs.report()
    assert r["safety_violations"] == 1 and r["collisions"] == 0
    assert r["min_lane_m"] == pytest.approx(1.0) and r["worst_pair"]["agvs"] == ["a", "b"]
    assert r["agv_steps"] == 12 and r["per_agv_working_rate"]["a"] == 0.0
    assert r["per_agv_working_rate"]["b"] == pytest.approx(5 / 6)
    assert sum(r["waiting_s_per_cell"]) == 7.0
    obs.add_state("a", 20.0, *xy[lane[1]])
    obs.add_state("b", 20.0, *(xy[lane[1]] + np.array([0.4, 0.0])))
    obs.finish()
    assert obs.report()["collisions"] == 1


def test_logic_closed_loop_matches_the_simulator(paper_plant, paper_cells, config):
    """The node logic wired by hand (no DDS): lockstep steps of 0.5 s, tracker → cycle →
    commands → mock AGVs → states. The independent monitor sees no violation, and the
    working rate over 60 s from the first plan equals the simulator's over 60 s."""
    for name in ("conventional", "highs"):
        ids = [f.agv_id for f in paper_plant.fleet]
        tr = FleetTracker(paper_cells, RouteDatabase(paper_cells), ids, config)
        for t in loop_tasks(paper_plant):
            tr.set_task(t)
        cyc = PlanningCycle(make_controller(name, paper_plant, paper_cells, config),
                            paper_cells, config)
        agvs = {f.agv_id: MockAgv(f.agv_id, paper_cells, paper_cells.node_cell[f.start], 0.5)
                for f in paper_plant.fleet}
        obs = FleetObserver(paper_plant, paper_cells, ids, 1.0, 1.5, 1.0)
        obs.set_window(3.0, 60.0)
        cycle = 0
        for k in range(0, 2 * 63 + 1):
            t = 0.5 * k
            for a in agvs.values():
                st = a.update(t)
                assert tr.update_state(StateReport(a.agv_id, t, st.x, st.y,
                                                   st.speed_mps, st.status)) is None
                obs.add_state(a.agv_id, t, st.x, st.y)
            if k and t % 3.0 == 0.0:
                cycle += 1
                snap = tr.snapshot(t, cycle, 1.0)
                out = cyc.run(snap.snapshot, 5.0)
                assert out.fallback == "" and out.validation_ok, out.fallback
                for c in build_commands(out.plan, t, paper_cells, 1.0, 5.0, cycle):
                    ok, why = agvs[c.agv_id].on_command(c, t)
                    assert ok, why
        obs.finish()
        r = obs.report()
        cyc.shutdown()
        assert r["safety_violations"] == 0 and r["collisions"] == 0
        assert r["instants_checked"] == 127, r["instants_checked"]
        if name == "highs":  # AGVs do come near each other: the check was exercised
            assert r["min_lane_m"] == pytest.approx(1.5), r["worst_pair"]
        assert r["min_lane_m"] is None or r["min_lane_m"] >= 1.5 - 1e-9
        ref = Simulator(paper_plant, paper_cells, config,
                        make_controller(name, paper_plant, paper_cells, config)).run(60)
        assert r["agv_steps"] == 600
        assert r["working_rate"] == pytest.approx(ref.working_rate), name


# ---------------------------------------------------------------------------------------------
# One-shot runs on grids: goals, the dispatcher's one task per AGV, the monitor's arrivals,
# the clock's command sync, the plant file written from a MovingAI map

TINY_MAP, TINY_PAIRS = GRID_MAP, GRID_PAIRS  # (conftest)


def tiny_grid(tmp_path):
    """(map path, scen path, plant YAML path) of TINY_MAP with a station at every goal."""
    from agv_fleet_manager.ros.one_shot import write_grid_plant

    m = tmp_path / "tiny.map"
    m.write_text(TINY_MAP)
    scen = tmp_path / "tiny.scen"
    rows = ["version 1"] + ["\t".join(["0", "tiny.map", "8", "5", *s.split(","), *g.split(","),
                                       "0"]) for s, g in TINY_PAIRS]
    scen.write_text("\n".join(rows) + "\n")
    plant = write_grid_plant(m, tmp_path / "tiny_plant.yaml", [g for _, g in TINY_PAIRS])
    return m, scen, plant


def test_goal_parameters_are_checked_with_the_value_and_the_fix():
    assert rcfg.parse_goals(["a=1,2", " b = dock "]) == (("a", "1,2"), ("b", "dock"))
    for bad, words in ((["a1,2"], ["'a1,2'", "AGV=GOAL"]), (["=x"], ["AGV=GOAL"]),
                       (["a=x", "a=y"], ["duplicate", "'a'"]), (["1a=x"], ["'1a'"])):
        with pytest.raises(ValueError) as ei:
            rcfg.parse_goals(bad)
        for w in words:
            assert w in str(ei.value), (w, str(ei.value))
    c = rcfg.dispatcher_config_from_params({"mode": "goals", "goals": ["a=1,2", "b=3,4"]})
    assert c.agv_ids == ("a", "b") and c.goals == (("a", "1,2"), ("b", "3,4"))
    with pytest.raises(ValueError, match="needs parameter 'goals'"):
        rcfg.dispatcher_config_from_params({"mode": "goals"})
    with pytest.raises(ValueError, match="only for mode 'goals'"):
        rcfg.dispatcher_config_from_params({"goals": ["a=x"]}, ["a"])
    with pytest.raises(ValueError, match=r"\['c'\].*no entry"):
        rcfg.dispatcher_config_from_params({"mode": "goals", "goals": ["a=x"],
                                            "agv_ids": ["a", "c"]})
    m = rcfg.monitor_config_from_params({"goals": ["a=1,2"], "stop_at_goals": True})
    assert m.agv_ids == ("a",) and m.stop_at_goals and m.substeps == 1
    with pytest.raises(ValueError, match="no entry for AGV"):
        rcfg.monitor_config_from_params({"goals": ["a=1,2"], "agv_ids": ["a", "b"]})
    with pytest.raises(ValueError, match="'goals' is empty"):
        rcfg.monitor_config_from_params({"stop_at_goals": True}, ["a"])
    with pytest.raises(ValueError, match="out of range"):
        rcfg.monitor_config_from_params({"substeps": 0}, ["a"])


def test_one_shot_tasks_name_stations_and_are_sent_again_when_missing(tmp_path, paper_plant):
    from agv_fleet_manager.core import load_plant
    from agv_fleet_manager.ros.task_feeds import OneShotTasks, goal_node

    _, _, plant_file = tiny_grid(tmp_path)
    plant = load_plant(plant_file)
    assert plant.params.speed_mps == 1.0 and plant.params.agv_length_m == 0.5
    one = OneShotTasks(plant, {"a": "7,4", "b": "0,0"})
    assert [(t.agv_id, t.stations, t.loop) for t in one.all()] == [
        ("a", ("7,4",), False), ("b", ("0,0",), False)]
    # the planner planned a with its task, b without one, c is not ours
    assert one.missing(["a", "b", "c"], [one.tasks["a"].task_id, "", "x"]) == [one.tasks["b"]]
    node = paper_plant.stations["dock1"]  # a goal may name a station's node too
    assert OneShotTasks(paper_plant, {"x": node}).all()[0].stations == ("dock1",)
    assert goal_node(paper_plant, "dock1") == node
    with pytest.raises(ValueError, match="without a station.*add a station"):
        OneShotTasks(plant, {"a": "1,0"})
    with pytest.raises(ValueError, match="neither a station nor a node"):
        OneShotTasks(plant, {"a": "99,99"})


def test_grid_plant_file_is_the_map_with_movingai_parameters_and_goal_stations(tmp_path):
    from agv_fleet_manager.core import load_plant
    from agv_fleet_manager.core.plant import load_movingai_map

    m, _, plant_file = tiny_grid(tmp_path)
    a, b = load_movingai_map(m), load_plant(plant_file)
    assert sorted(a.graph.nodes) == sorted(b.graph.nodes)
    assert sorted(a.graph.edges) == sorted(b.graph.edges)
    assert all(a.xy(n) == b.xy(n) for n in a.graph.nodes)
    from agv_fleet_manager.core.movingai import MOVINGAI_PARAMS

    assert b.params == MOVINGAI_PARAMS  # the vehicles of benchmarks/movingai.py
    assert b.stations == {g: g for _, g in TINY_PAIRS}
    from agv_fleet_manager.ros.one_shot import write_grid_plant

    with pytest.raises(ValueError, match="not free cells"):
        write_grid_plant(m, tmp_path / "x.yaml", ["1,1"])  # an obstacle


def test_ros_params_keep_ids_with_commas_one_string():
    from agv_fleet_manager.ros.processes import ros_params

    assert ros_params(goals=["a=1,2", "it's"], n=3, on=True) == [
        "-p", "goals:=['a=1,2','it''s']", "-p", "n:=3", "-p", "on:=true"]
    assert yaml.safe_load(ros_params(goals=["a=1,2", "it's"])[1].split(":=", 1)[1]) == [
        "a=1,2", "it's"]


def test_observer_one_shot_arrivals_count_the_last_rest_at_the_goal(tmp_path):
    from agv_fleet_manager.core import load_plant

    _, _, plant_file = tiny_grid(tmp_path)
    plant = load_plant(plant_file)
    cells = CellGraph(plant, 1.0)
    xy = {n: plant.xy(n) for n in plant.graph.nodes}
    obs = FleetObserver(plant, cells, ["a", "b"], 1.0, 1.0, 0.5,
                        goals={"a": xy["2,0"], "b": xy["7,4"]})
    # a: 0,0 -> 1,0 -> 2,0 (goal at 2) -> 3,0 (aside) -> 2,0 (back at 4); b parked on its goal
    path_a = ["0,0", "1,0", "2,0", "3,0", "2,0", "2,0"]
    obs.note_cycle(0.0, complete=False)  # not every AGV planned yet: not the origin
    for t, n in enumerate(path_a):
        obs.note_cycle(float(t) + 1.0, complete=True)  # origin: 1.0
        obs.add_state("a", float(t) + 1.0, *xy[n])
        obs.add_state("b", float(t) + 1.0, *xy["7,4"])
        if t == 2:
            assert obs.n_at_goal() == 2 and obs.all_at_goal_s == 3.0
    obs.finish()
    r = obs.report()
    assert r["goal_since_s"] == {"a": 5.0, "b": 1.0} and r["cost_origin_s"] == 1.0
    assert r["costs_s"] == {"a": 4.0, "b": 0.0}  # b started there: 0
    assert r["sum_of_costs_s"] == 4.0 and r["makespan_s"] == 4.0
    obs.add_state("b", 7.0, *xy["6,4"])  # b leaves: no complete sum any more
    assert obs.report()["sum_of_costs_s"] is None and obs.report()["at_goal"] == 1
    assert FleetObserver(plant, cells, ["a"], 1.0, 1.0, 0.5).report().get("costs_s") is None


@pytest.mark.parametrize("substeps, collisions", [(1, 0), (4, 1)])
def test_observer_sees_a_swap_between_reports_only_with_substeps(tmp_path, substeps,
                                                                 collisions):
    from agv_fleet_manager.core import load_plant

    _, _, plant_file = tiny_grid(tmp_path)
    plant = load_plant(plant_file)
    cells = CellGraph(plant, 1.0)
    xy = {n: plant.xy(n) for n in plant.graph.nodes}
    obs = FleetObserver(plant, cells, ["a", "b"], 1.0, 1.0, 0.5, substeps=substeps)
    for t, (na, nb) in enumerate([("0,0", "2,0"), ("1,0", "2,0"), ("2,0", "1,0")]):
        obs.add_state("a", float(t), *xy[na])
        obs.add_state("b", float(t), *xy[nb])
    obs.finish()
    r = obs.report()
    assert r["collisions"] == collisions and r["interpolated_collisions"] == collisions
    # at the reported instants they are 1 cell (the safety distance) apart; between them
    # (substeps) their centres pass through each other: a near miss as well
    assert r["safety_violations"] == collisions
    if collisions:
        assert r["violations"][0]["interpolated"] and r["min_euclid_m"] == 0.0


def test_observer_checks_an_instant_again_only_when_a_position_changed(tmp_path):
    from agv_fleet_manager.core import load_plant

    _, _, plant_file = tiny_grid(tmp_path)
    plant = load_plant(plant_file)
    cells = CellGraph(plant, 1.0)
    xy = {n: plant.xy(n) for n in plant.graph.nodes}
    obs = FleetObserver(plant, cells, ["a", "b"], 1.0, 1.0, 0.5)
    obs.add_state("a", 1.0, *xy["0,0"])
    obs.add_state("b", 1.0, *xy["2,0"])
    assert obs.groups_checked == 1
    obs.add_state("a", 1.0, *xy["0,0"])  # reported again after its command: same place
    assert obs.groups_checked == 1 and obs.states == 3
    obs.add_state("a", 1.0, *xy["2,0"])  # somewhere else at the same instant: checked
    assert obs.groups_checked == 2 and obs.collisions == 1


def test_lockstep_clock_waits_for_the_state_after_each_command():
    from agv_fleet_manager.ros.lockstep import PendingAgvs, commanded_agvs

    cfg = rcfg.clock_config_from_params({"step_s": 1.0, "sync_period_s": 1.0,
                                         "sync_commands": True}, ["a", "b"])
    clk = LockstepClock(cfg)
    stamps = {"a": 2.0, "b": 2.0}
    assert clk.missing(2.0, stamps, 2.0, True, commanded={"a", "b"},
                       states_at_t={"a": 1, "b": 1}) == [
        "state of a after its command", "state of b after its command"]
    assert clk.missing(2.0, stamps, 2.0, True, commanded={"a", "b"},
                       states_at_t={"a": 2, "b": 1}) == ["state of b after its command"]
    assert clk.missing(2.0, stamps, 2.0, True, commanded={"a"},
                       states_at_t={"a": 3, "b": 1}) == []
    assert clk.missing(2.0, stamps, 2.0, True, commanded=None, states_at_t={}) == []
    assert clk.missing(2.0, stamps, 1.0, True, commanded=set()) == ["planner status"]
    off = LockstepClock(rcfg.clock_config_from_params({"step_s": 1.0, "sync_period_s": 1.0},
                                                      ["a", "b"]))
    assert off.missing(2.0, stamps, 2.0, True, commanded={"a"}, states_at_t={}) == []
    # which AGVs a status says were commanded: those it has heard from, agv_count of them
    assert commanded_agvs(2, "greedy", ["a", "b", "c"], [1.0, 0.0, -1.0]) == {"a", "b"}
    assert commanded_agvs(3, "greedy", ["a", "b", "c"], [1.0, 0.0, -1.0]) is None
    assert commanded_agvs(2, "previous", ["a", "b"], [1.0, 1.0]) == set()  # not published
    # the wake-up filter: empty exactly when the full check can pass
    p = PendingAgvs()
    p.start(2.0, ["a", "b"], {"a": 1.0, "b": 1.0}, {"a": 1, "b": 1})
    assert p.pending == {"a", "b"} and not p.update("a", 2.0, 1)
    assert p.update("b", 2.0, 1)  # both reported: check
    assert not p.commanded({"a", "b"}, {"a": 2.0, "b": 2.0}, {"a": 2, "b": 1})
    assert p.pending == {"b"}  # a already reported after its command
    assert p.update("b", 2.0, 2) and not p.pending


def test_one_shot_logic_closed_loop_equals_the_in_process_benchmark(tmp_path):
    """The nodes' logic wired by hand (no DDS), the ROS way: the fleet manager from state
    reports and one-shot tasks, commands to mock AGVs, their states to the monitor. The
    monitor's sum of costs and makespan are the in-process MovingAI benchmark's."""
    from agv_fleet_manager.control.detours import DetourPolicy
    from agv_fleet_manager.control.fleet import FleetManager
    from agv_fleet_manager.core import load_plant
    from agv_fleet_manager.ros.task_feeds import OneShotTasks
    from benchmarks.movingai import movingai_config
    from benchmarks.movingai import run as run_in_process

    m, scen, plant_file = tiny_grid(tmp_path)
    plant = load_plant(plant_file)
    cfg = movingai_config(3, 1)
    cells = CellGraph(plant, cfg.cell_length_m)
    ids = [f"a{k:04d}" for k in range(len(TINY_PAIRS))]
    goals = {a: g for a, (_, g) in zip(ids, TINY_PAIRS)}
    fm = FleetManager(cells, cfg, make_controller("greedy", plant, cells, cfg), ids,
                      detours=DetourPolicy())
    for task in OneShotTasks(plant, goals).all():
        assert fm.set_task(task) is None
    agvs = {a: MockAgv(a, cells, cells.node_cell[s], 1.0) for a, (s, _) in zip(ids, TINY_PAIRS)}
    obs = FleetObserver(plant, cells, ids, 1.0, plant.params.safety_distance_m,
                        plant.params.agv_length_m, substeps=4,
                        goals={a: plant.xy(g) for a, g in goals.items()})

    def report_states(t):
        for a in agvs.values():
            st = a.update(t)
            assert fm.report_state(StateReport(a.agv_id, t, st.x, st.y, st.speed_mps,
                                               st.status)) is None
            obs.add_state(a.agv_id, t, st.x, st.y)

    try:
        for cycle in range(1, 100):
            t = float(cycle)
            report_states(t)
            d = fm.plan_cycle(t, cycle, stale_after_s=2.0, deadline_s=5.0)
            obs.note_cycle(t, complete=not d.snapshot.stale)
            cmds = build_commands(d.outcome.plan, t, cells, 1.0, 3.0, cycle)
            fm.hand_out(d.outcome.plan, cmds)
            for c in cmds:
                ok, why = agvs[c.agv_id].on_command(c, t)
                assert ok, why
            report_states(t)  # as the mock AGV node does after each command
            if obs.all_at_goal_s is not None:
                break
    finally:
        fm.shutdown()
    obs.finish()
    r = obs.report()
    ref = run_in_process(str(m), str(scen), len(ids), "greedy", True, 200.0, 3, 1, 60.0)
    assert ref["all_reached"] and r["at_goal"] == len(ids)
    assert (r["sum_of_costs_s"], r["makespan_s"]) == (ref["sum_of_costs"], ref["makespan"])
    assert r["collisions"] == 0 and r["safety_violations"] == 0


# ---------------------------------------------------------------------------------------------
# Environment, packaging, isolation


def test_ros_environment_for_children(tmp_path):
    base = {"PATH": "/usr/bin", "LD_LIBRARY_PATH": "/opt/x"}
    env = ros_env.ros_environment(77, base)
    assert env["ROS_DOMAIN_ID"] == "77"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    if (ros_env.msgs_install_dir(base) / "share/agv_fleet_msgs/package.xml").exists():
        libs = env["LD_LIBRARY_PATH"].split(":")
        assert str(ros_env.msgs_install_dir(base) / "lib") == libs[0] and "/opt/x" in libs
        assert env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] == "1"
        assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
        assert env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("fastdds_loopback.xml")
        site = env["PYTHONPATH"].split(":")[0]
        assert site.startswith(str(ros_env.msgs_install_dir(base) / "lib"))
        assert (ros_env.msgs_install_dir(base).parent / site / "agv_fleet_msgs").is_dir()
        assert env["AMENT_PREFIX_PATH"].split(":")[0] == str(ros_env.msgs_install_dir(base))
    with pytest.raises(ValueError, match="0..232"):
        ros_env.ros_environment(500, base)


def test_logic_modules_do_not_import_rclpy():
    mods = ", ".join(f"agv_fleet_manager.ros.{m}" for m in LOGIC_MODULES)
    code = (f"import sys, {mods}; bad = [m for m in sys.modules if m.startswith(('rclpy', "
            "'agv_fleet_msgs'))]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def _entry_points():
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values):
                if isinstance(k, ast.Constant) and k.value == "console_scripts":
                    return [e.value for e in v.elts]
    raise AssertionError("no console_scripts in setup.py")


def test_package_files_declare_executables_and_dependencies():
    pkg = ET.parse(ROOT / "package.xml").getroot()
    assert pkg.get("format") == "3"
    setup_version = re.search(r'version="([^"]+)"', (ROOT / "setup.py").read_text()).group(1)
    assert pkg.findtext("version") == setup_version == "0.1.0"
    run = {e.text for e in pkg.findall("exec_depend")}
    assert {"rclpy", "std_msgs", "geometry_msgs", "diagnostic_msgs", "builtin_interfaces",
            "rosgraph_msgs", "rcl_interfaces", "agv_fleet_msgs", "launch_ros",
            "ament_index_python"} <= run
    assert "python3-pytest" in {e.text for e in pkg.findall("test_depend")}
    eps = dict(e.replace(" ", "").split("=") for e in _entry_points())
    assert {"agv-fleet", "agv-fleet-demo", "planner", "mock_agv", "task_dispatcher",
            "sim_clock", "fleet_monitor"} <= set(eps)
    for target in eps.values():
        mod, func = target.split(":")
        src = (ROOT / (mod.replace(".", "/") + ".py")).read_text()
        assert f"def {func}(" in src, target
    assert "lib/agv_fleet_manager" in (ROOT / "setup.cfg").read_text()


def test_launch_file_is_valid_python():
    src = (ROOT / "launch/fleet.launch.py").read_text()
    tree = ast.parse(src)
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"
               for n in tree.body)
    for exe in ("planner", "mock_agv", "task_dispatcher", "sim_clock"):
        assert f'executable="{exe}"' in src


def test_launch_description_builds_where_launch_is_installed():
    pytest.importorskip("launch", reason="ROS 2 'launch' is not installed (PyPI wheels)")
    pytest.importorskip("launch_ros", reason="ROS 2 'launch_ros' is not installed")
    import importlib.util

    spec = importlib.util.spec_from_file_location("fleet_launch",
                                                  ROOT / "launch/fleet.launch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.generate_launch_description().entities


def test_ros_layer_is_lint_clean():
    ruff = ROOT / ".venv/bin/ruff"
    if not ruff.exists():
        pytest.skip("ruff not installed in .venv")
    files = [ROOT / "agv_fleet_manager/ros", ROOT / "launch",
             *sorted((ROOT / "test").glob("test_ros_*.py"))]
    r = subprocess.run([str(ruff), "check", *map(str, files)], capture_output=True, text=True,
                       cwd=ROOT)
    assert r.returncode == 0, r.stdout


def test_snapshot_lists_the_inputs_it_was_built_from(tracker, paper_plant, paper_cells):
    """Per expected AGV: the newest state stamp heard (also a bad one) and its task — what
    the status publishes so that a bag replays exactly."""
    ids = [f.agv_id for f in paper_plant.fleet]
    a, b = ids[0], ids[1]
    assert tracker.update_state(report(a, 2.0, start_xy(paper_plant, paper_cells, a))) is None
    assert tracker.update_state(report(b, 2.5, (1e4, 1e4))) is not None  # off the plant
    res = tracker.snapshot(3.0, 1, 5.0)
    inputs = {x[0]: x[1:] for x in res.inputs}
    assert list(inputs) == ids
    assert inputs[a][0] == 2.0 and inputs[b][0] == 2.5
    assert all(inputs[c][0] is None for c in ids[2:])
    assert all(inputs[c][1] for c in ids)  # every AGV has its loop task


# --- VDA 5050 bridge parameters (issue 16) ---------------------------------------------------


def test_bridge_config_defaults_and_yaml_agree():
    fleet = [f"agv{i:02d}" for i in range(1, 11)]
    c = rcfg.bridge_config_from_params({}, fleet)
    assert (c.agv_ids, c.version, c.serials, c.username, c.interface) == (
        tuple(fleet), "2.1", None, None, None)
    assert (c.broker_url, c.password_env, c.publish_period_s) == (
        "mqtt://127.0.0.1:1883", "VDA5050_MQTT_PASSWORD", 0.1)
    shipped = yaml.safe_load((ROOT / "config/params/vda5050_bridge.yaml").read_text())
    vals = shipped["vda5050_bridge"]["ros__parameters"]
    assert rcfg.bridge_config_from_params(vals, fleet) == c
    defaults = {s.name: s.default for s in rcfg.BRIDGE_PARAMS}
    assert {k: v for k, v in vals.items()} == {k: defaults[k] for k in vals}
    assert not any("password" == s.name for s in rcfg.BRIDGE_PARAMS)  # never a parameter


def test_bridge_config_takes_version_serials_user_and_tls():
    c = rcfg.bridge_config_from_params(
        {"major_version": 3, "manufacturer": "ACME", "serial_numbers": ["SN-1", "SN-2"],
         "agv_ids": ["agv01", "agv02"], "broker_url": "mqtts://fleet@10.0.0.5",
         "ca_file": "/ca.crt", "cert_file": "/me.crt", "key_file": "/me.key",
         "interface_name": "plant7"}, ["agv09"])
    assert (c.version, c.serials, c.username, c.interface) == (
        "3.0", {"agv01": "SN-1", "agv02": "SN-2"}, "fleet", "plant7")
    assert (c.ca_file, c.cert_file, c.key_file) == ("/ca.crt", "/me.crt", "/me.key")
    assert rcfg.bridge_config_from_params({"username": "ops"}, ["a1"]).username == "ops"


@pytest.mark.parametrize("values, words", [
    ({"broker_url": "http://127.0.0.1"}, ["broker_url", "mqtt://"]),
    ({"broker_url": "mqtt://fleet:secret@127.0.0.1"}, ["password", "password_file"]),
    ({"serial_numbers": ["SN-1"]}, ["serial_numbers", "1 entries for 2"]),
    ({"serial_numbers": ["SN-1", "SN-2"]}, ["manufacturer"]),
    ({"manufacturer": "AC/ME"}, ["manufacturer", "'/'"]),
    ({"manufacturer": "ACME", "serial_numbers": ["SN 1", "SN-2"]}, ["agv01", "serialNumber"]),
    ({"publish_period_s": 0.3}, ["publish_period_s", "divide 1 s"]),
    ({"major_version": 4}, ["major_version"]),
    ({"ca_file": "/ca.crt"}, ["ca_file", "mqtts://"]),
    ({"broker_url": "mqtts://h", "cert_file": "/me.crt"}, ["key_file"]),
    ({"agv_ids": ["1bad"]}, ["agv_ids", "'1bad'"]),
])
def test_bridge_config_refuses_bad_values_naming_them(values, words):
    with pytest.raises((ValueError, TypeError)) as e:
        rcfg.bridge_config_from_params(values, ["agv01", "agv02"])
    for w in words:
        assert w in str(e.value), str(e.value)


def test_bridge_password_from_file_or_environment(tmp_path):
    f = tmp_path / "pw"
    f.write_text("s3cret\nignored\n")
    c = rcfg.bridge_config_from_params({"password_file": str(f)}, ["a1"])
    assert rcfg.bridge_password(c, {"VDA5050_MQTT_PASSWORD": "env"}) == "s3cret"
    c = rcfg.bridge_config_from_params({"password_env": "MY_PW"}, ["a1"])
    assert rcfg.bridge_password(c, {"MY_PW": "from-env"}) == "from-env"
    assert rcfg.bridge_password(c, {}) is None
    f.write_text("\n")
    with pytest.raises(ValueError, match="empty"):
        rcfg.bridge_password(rcfg.bridge_config_from_params({"password_file": str(f)}, ["a1"]),
                             {})
    with pytest.raises(ValueError, match="cannot read"):
        rcfg.bridge_password(rcfg.bridge_config_from_params(
            {"password_file": str(tmp_path / "none")}, ["a1"]), {})
