"""The node's cycle without ROS (control/report_cycle.py; issue 15 items 1 and 2): AGVs that
report on their own clock, each at its own rate from 0.2 to 50 Hz, are commanded every cycle;
the plan is for an instant ahead of the cycle's on the commands' time-step grid, so a vehicle
takes each command without a jump; a lockstep clock (standing still while the planner plans)
plans for the instant itself. The vehicles are the mock AGV's motion model; safety is checked
on their true positions, independently of the planner."""

from __future__ import annotations

import itertools
import math
import random
from dataclasses import replace

import numpy as np
import pytest

from agv_fleet_manager.control.factory import make_fleet_manager, planner_controller
from agv_fleet_manager.control.messages import StateReport, TaskSpec
from agv_fleet_manager.control.params import planner_config_from_params
from agv_fleet_manager.control.regions import keep_clear
from agv_fleet_manager.control.report_cycle import ReportCycle
from agv_fleet_manager.core.routes import RouteDatabase
from agv_fleet_manager.core.types import AgvSnapshot, FleetSnapshot
from agv_fleet_manager.ros.mock_vehicle import MockAgv

from .conftest import GRID_MAP, GRID_PAIRS, PAPER


def _setup(paper_plant, paper_cells, **params):
    ids = [f.agv_id for f in paper_plant.fleet]
    cfg = planner_config_from_params({"plant_file": str(PAPER), "solver": "greedy", **params},
                                     paper_plant.params, ids)
    routes = RouteDatabase(paper_cells)
    fm = make_fleet_manager(cfg, paper_plant, paper_cells, routes,
                            planner_controller("greedy", cfg, paper_plant, paper_cells))
    for f in paper_plant.fleet:
        assert fm.set_task(TaskSpec(f"t-{f.agv_id}", f.agv_id, route=f.route)) is None
    agvs = {f.agv_id: MockAgv(f.agv_id, paper_cells, paper_cells.node_cell[f.start],
                              paper_plant.params.speed_mps) for f in paper_plant.fleet}
    return cfg, fm, ReportCycle(fm), agvs


def _drive(paper_plant, paper_cells, rates, cycles=12, solve_s=0.3, seed=0):
    """Simulated time: each AGV reports at 0, then at its rate (10 % jitter, random phase);
    a cycle every
    period, whose plan is ready ``solve_s`` after its instant and delivered then."""
    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    rng = random.Random(seed)
    ids = list(agvs)
    period = {a: 1.0 / rates[k % len(rates)] for k, a in enumerate(ids)}
    due_at = dict.fromkeys(ids, 0.0)  # each reports at 0, then from a random phase
    phase = {a: rng.uniform(0.0, period[a]) for a in ids}
    step, T = 0.02, cfg.planning.period_s
    out = {"results": [], "refused": [], "jumps": 0, "min_d": math.inf, "commanded": []}
    safety = cfg.planning.safety_distance_m
    pending = []
    t = 0.0
    for k in range(int(cycles * T / step)):
        t = round(k * step, 6)
        for a in ids:
            if t >= due_at[a]:
                st = agvs[a].update(t)
                fm.report_state(StateReport(a, t, st.x, st.y, st.speed_mps, st.status),
                                now_s=t)
                due_at[a] = (phase.pop(a) if a in phase
                             else due_at[a] + period[a] * rng.uniform(0.9, 1.1))
        if t > 0 and abs(t / T - round(t / T)) < 1e-9:
            res = rc.run(t, cfg, clock=lambda t=t: t + solve_s, wait=False)
            out["results"].append(res)
            pending.append((t + solve_s, res.commands))
        for when, cmds in [p for p in pending if p[0] <= t + 1e-9]:
            pending.remove((when, cmds))
            out["commanded"].append(len(cmds))
            for c in cmds:
                v = agvs[c.agv_id]
                before = v.update(t)
                ok, why = v.on_command(c, t)
                if not ok:
                    out["refused"].append((t, c.agv_id, why))
                if math.hypot(v.xy[0] - before.x, v.xy[1] - before.y) > 1e-6:
                    out["jumps"] += 1
        xy = np.array([agvs[a].update(t).x for a in ids]), np.array(
            [agvs[a].update(t).y for a in ids])
        for i, j in itertools.combinations(range(len(ids)), 2):
            out["min_d"] = min(out["min_d"], math.hypot(xy[0][i] - xy[0][j],
                                                        xy[1][i] - xy[1][j]))
    out["moves"] = sum(len(v.moves) for v in agvs.values())
    out["safety"] = safety
    out["cfg"] = cfg
    return out


@pytest.mark.parametrize("rates", [(1.0,), (0.2, 1.0, 10.0, 50.0), (0.2,)],
                         ids=["1Hz", "mixed", "0.2Hz"])
def test_agvs_reporting_on_their_own_clock_are_commanded_every_cycle(paper_plant, paper_cells,
                                                                      rates):
    run = _drive(paper_plant, paper_cells, rates)
    n = len(paper_plant.fleet)
    assert all(not r.not_published for r in run["results"]), \
        [r.not_published for r in run["results"] if r.not_published][:2]
    assert run["commanded"] and all(c == n for c in run["commanded"]), run["commanded"]
    assert not run["refused"], run["refused"][:3]
    assert run["jumps"] == 0  # each command goes on from where the vehicle is
    assert run["min_d"] >= run["safety"] - 1e-6, run["min_d"]
    assert run["moves"] > 5 * n  # and the fleet drives (not a hold forever)
    dt = run["cfg"].planning.dt_s
    for r in run["results"]:
        assert r.instant_s > r.due_s and abs(r.instant_s / dt - round(r.instant_s / dt)) < 1e-6


def test_old_states_give_regions_the_others_keep_clear_of(paper_plant, paper_cells):
    """At 0.2 Hz the states are up to 6 s old at the plan's instant: the AGVs have trails
    (where they would be had they stopped after their state) and fewer moves than at 10 Hz,
    with the same safety."""
    slow = _drive(paper_plant, paper_cells, (0.2,))
    fast = _drive(paper_plant, paper_cells, (10.0,))
    trails = [r for r in slow["results"] if r.decision.snapshot.regions]
    assert trails
    assert not any(r.decision.snapshot.regions for r in fast["results"][2:])
    assert slow["moves"] <= fast["moves"]


def test_a_frozen_clock_plans_for_the_instant_itself(paper_plant, paper_cells):
    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    for t in (0.0, 3.0):
        for a, v in agvs.items():
            st = v.update(t)
            fm.report_state(StateReport(a, t, st.x, st.y, st.speed_mps, st.status), now_s=t)
        res = rc.run(t, cfg, clock=lambda t=t: t, wait=False)
        assert res.instant_s == t and res.commands
        K = cfg.planning.horizon_steps
        assert all(len(c.waypoints) == K + 1 and c.stamp_s == t for c in res.commands)
        for c in res.commands:
            assert agvs[c.agv_id].on_command(c, t)[0]


def test_a_plan_ready_too_late_is_not_handed_out(paper_plant, paper_cells):
    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    for a, v in agvs.items():
        st = v.update(0.0)
        fm.report_state(StateReport(a, 0.0, st.x, st.y, st.speed_mps, st.status), now_s=0.0)
    late = cfg.plan_ahead_s + cfg.late_tolerance_s + 0.5
    res = rc.run(0.0, cfg, clock=lambda: late, wait=False)
    assert not res.commands and "late" in res.not_published


@pytest.mark.parametrize("margin_s", [0.0, 0.3])
def test_a_plan_ahead_must_be_out_a_delivery_margin_before_its_instant(paper_plant, paper_cells,
                                                                      margin_s):
    """Ready 0.02 s before its instant: with no delivery margin it is handed out; with 0.3 s
    its commands could reach some AGVs after the instant while their neighbours already
    drive the new plan, so it is not (the AGVs keep the commands planned together)."""
    import dataclasses

    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    cfg = dataclasses.replace(cfg, delivery_margin_s=margin_s)
    for a, v in agvs.items():
        st = v.update(0.0)
        fm.report_state(StateReport(a, 0.0, st.x, st.y, st.speed_mps, st.status), now_s=0.0)
    t = rc.instant(0.0, 0.5, cfg)
    rc._last_instant = -math.inf
    res = rc.run(0.0, cfg, clock=lambda: t - 0.02, wait=False)
    assert res.instant_s == pytest.approx(t)
    if margin_s:
        assert not res.commands and "delivery_margin_s = 0.3" in res.not_published
    else:
        assert res.commands and not res.not_published


@pytest.mark.parametrize("build_s, send_s, slow_build, out", [
    (0.0, 0.1, 0.0, True),  # ready 0.2 s before, out 0.1 s before: in time
    (0.1, 0.3, 0.0, "ready"),  # out 0.2 s after its instant by the last cycles' build+send
    (0.0, 0.1, 0.15, "built"),  # this build took 0.15 s: built 0.05 s before, out after
])
def test_a_plan_is_judged_by_when_its_commands_would_be_out(paper_plant, paper_cells,
                                                            build_s, send_s, slow_build, out):
    """A plan ahead must be out (its commands handed to the middleware) a delivery margin
    before its instant. A thousand commands take a good part of a second to build and send,
    so the rule counts the slowest recent build and send: when the plan is ready, and again
    when its commands are built; the solver's deadline leaves that time too."""
    import dataclasses

    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    cfg = dataclasses.replace(cfg, delivery_margin_s=0.3, late_tolerance_s=0.25)
    for a, v in agvs.items():
        st = v.update(0.0)
        fm.report_state(StateReport(a, 0.0, st.x, st.y, st.speed_mps, st.status), now_s=0.0)
    t = rc.instant(0.0, 0.5, cfg)
    rc._last_instant = -math.inf
    rc._build.append(build_s)
    rc._send.append(send_s)
    assert rc.hand_out_s() == (build_s, send_s)
    now = [t - 0.2]
    deadlines = []
    plan_cycle, newer = fm.plan_cycle, rc._newer_than_sent

    def spy(*a, **k):
        deadlines.append(k["deadline_s"])
        return plan_cycle(*a, **k)

    def slow(cmds):  # the commands take this long to build
        now[0] += slow_build
        return newer(cmds)

    fm.plan_cycle, rc._newer_than_sent = spy, slow
    res = rc.run(0.0, cfg, clock=lambda: now[0], wait=False)
    # the solve was given until the instant - margin + tolerance - publish margin - build
    # - send
    expect = max(0.05, (t - 0.3 + 0.25 - 0.05 - build_s - send_s) - (t - 0.2))
    assert deadlines == [pytest.approx(min(cfg.deadline_s, expect))]
    if out is True:
        assert res.commands and not res.not_published
        assert res.ready_s == pytest.approx(t - 0.2) and res.built_s == pytest.approx(t - 0.2)
        rc.handed_out(res, t - 0.1)
        assert rc.hand_out_s() == (pytest.approx(build_s), pytest.approx(0.1))
    else:
        assert not res.commands and f"s {out} " in res.not_published
        assert "the slowest of the last" in res.not_published
        # nothing was handed out: no AGV has a command
        assert all(tr.command is None for tr in fm.tracker.tracks.values())


def test_a_plan_dropped_as_late_makes_the_next_cycles_plan_farther_ahead(paper_plant,
                                                                        paper_cells):
    """Cycles that became slower than the lead (no plan handed out yet, or more AGVs, a
    slower backend) would all be dropped if the lead learned only from plans handed out:
    the fleet would never get a plan again. A dropped plan counts with the time its
    commands would have been out; the next cycle plans that far ahead plus the margin, and
    its plan, as slow, is handed out."""
    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    T = cfg.planning.period_s
    slow = cfg.plan_ahead_s + 0.4  # every cycle's plan is ready this long after its due
    for a, v in agvs.items():
        st = v.update(0.0)
        fm.report_state(StateReport(a, 0.0, st.x, st.y, st.speed_mps, st.status), now_s=0.0)
    first = rc.run(0.0, cfg, clock=lambda: slow, wait=False)
    assert not first.commands and "late" in first.not_published
    assert rc._recent_took() == pytest.approx(slow)
    for a, v in agvs.items():
        st = v.update(T)
        fm.report_state(StateReport(a, T, st.x, st.y, st.speed_mps, st.status), now_s=T)
    second = rc.run(T, cfg, clock=lambda: T + slow, wait=False)
    assert second.instant_s >= T + slow + cfg.delivery_margin_s - 1e-9
    assert second.commands and not second.not_published


def test_a_slow_cycle_counts_in_the_lead_for_the_next_lead_window_cycles_only(paper_plant,
                                                                             paper_cells):
    """The lead covers the slowest of the last LEAD_WINDOW *cycles*: a host that does not
    report its hand-outs (or a run of cycles without a plan) must not keep one slow cycle's
    lead for good (a soak run kept a 3 s lead for 1600 s and ended with its fleet stood)."""
    from agv_fleet_manager.control.report_cycle import LEAD_WINDOW

    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    slow = 2.0
    rc.cycle = 5
    rc._took.append((5, slow))
    for cycle in range(5, 5 + LEAD_WINDOW):
        rc.cycle = cycle
        assert rc.lead_s(cfg) == pytest.approx(min(slow + cfg.delivery_margin_s,
                                                   rc.max_lead_s(cfg)))
    rc.cycle = 5 + LEAD_WINDOW
    assert rc.lead_s(cfg) == pytest.approx(cfg.plan_ahead_s)


def test_the_instants_stay_on_the_commands_time_step_grid_for_good(paper_plant, paper_cells):
    """The grid's origin is moved up now and then (float precision); it moves by whole
    steps, so an instant after that is still on the grid of the commands the AGVs drive,
    whatever fraction of a step the lead is."""
    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    dt, T = cfg.planning.dt_s, cfg.planning.period_s
    rc.cycle = 1
    rc._took.append((1, 0.37 * dt))  # a lead of a fraction of a step
    first = rc.instant(T, T + 0.01, cfg)
    for k in range(2, 1000):
        rc.cycle = k
        rc._took.append((k, (0.37 + 0.29 * (k % 3)) * dt))
        t = rc.instant(k * T, k * T + 0.01, cfg)
        steps = (t - first) / dt
        assert abs(steps - round(steps)) < 1e-6, (k, t)
    assert k * T > 10 * cfg.planning.horizon_s + 1e3  # (the origin was moved)


def test_a_lead_grown_past_the_previous_commands_starts_where_they_end(paper_plant,
                                                                      paper_cells):
    """The lead grows by more than the commands' validity less a period (cycles became much
    slower): the previous commands expire before the new instant. An AGV follows its
    command to its end and stands there, where the tracker predicts it; the new command
    leads up to the instant the same way (not a hold at the plan's start from now, which
    put AGVs still on their way a cell or more from where they were: refused, or a jump).
    Every AGV takes it without a jump."""
    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    T = cfg.planning.period_s
    for a, v in agvs.items():
        st = v.update(0.0)
        fm.report_state(StateReport(a, 0.0, st.x, st.y, st.speed_mps, st.status), now_s=0.0)
    first = rc.run(0.0, cfg, clock=lambda: 0.1, wait=False)
    assert first.commands
    rc.handed_out(first, 0.1)
    for c in first.commands:
        assert agvs[c.agv_id].on_command(c, 0.1)[0]
    for a, v in agvs.items():
        st = v.update(T)
        fm.report_state(StateReport(a, T, st.x, st.y, st.speed_mps, st.status), now_s=T)
    rc._took.append((rc.cycle, rc.max_lead_s(cfg)))  # the last cycle took as long as a lead can be
    now = T + 0.1
    second = rc.run(T, cfg, clock=lambda: now, wait=False)
    assert second.commands and not second.not_published
    expiry = max(c.expires_s for c in first.commands)
    assert second.instant_s > expiry + 0.5  # every previous command ends before it
    moving = 0
    for c in second.commands:
        v = agvs[c.agv_id]
        before = v.update(now)
        moving += before.speed_mps > 0
        ok, why = v.on_command(c, now)
        assert ok, why
        assert math.hypot(v.xy[0] - before.x, v.xy[1] - before.y) < 1e-6, c.agv_id
    assert moving  # (some were on their way when it came)


def test_keep_clear_cuts_paths_towards_a_region_not_away_from_it(paper_cells, config):
    loop = RouteDatabase(paper_cells).loop("circumference")
    behind = AgvSnapshot("b", tuple(loop[0:12]))  # drives towards the region
    ahead = AgvSnapshot("a", tuple(loop[9:21]))  # in the region's reach, drives away
    owner = AgvSnapshot("o", tuple(loop[30:40]))
    snap = FleetSnapshot((behind, ahead, owner))
    region = frozenset({int(loop[8])})
    out, cut = keep_clear(snap, {"o": region}, paper_cells, config.safety_distance_m)
    b, a, o = out.agvs
    xy = paper_cells.xy
    d = [math.hypot(*(xy[c] - xy[loop[8]])) for c in b.path_ahead]
    assert cut == ("b",) and all(x >= config.safety_distance_m - 1e-6 for x in d[1:])
    assert len(b.path_ahead) < 12 and a == ahead and o == owner




def _grid_lockstep(tmp_path, late: tuple[str, float] | None, steps: int = 40):
    """A lockstep one-shot on a small grid with the coordination rules on (station tasks):
    at each instant every AGV reports, the cycle plans for the instant itself, each command
    is taken and the AGV reports again. ``late`` = (AGV, instant): that state comes only after
    the cycle (as one that took longer than the cycle's state wait)."""
    from agv_fleet_manager.core.cells import CellGraph
    from agv_fleet_manager.core.plant import load_plant
    from agv_fleet_manager.ros.one_shot import write_grid_plant

    (tmp_path / "g.map").write_text(GRID_MAP)
    pf = write_grid_plant(tmp_path / "g.map", tmp_path / "g.yaml", [g for _, g in GRID_PAIRS])
    plant = load_plant(pf)
    ids = [f"a{k}" for k in range(len(GRID_PAIRS))]
    cfg = planner_config_from_params(
        {"plant_file": str(pf), "solver": "greedy", "agv_ids": ids, "period_s": 1.0,
         "dt_s": 1.0, "horizon_s": 3.0, "merge_zones": False, "deadline_s": 1.0,
         "time_limit_s": 1.0}, plant.params, [])
    assert cfg.detours is not None  # the rules re-route AGVs on task routes
    cells = CellGraph(plant, cfg.planning.cell_length_m)
    fm = make_fleet_manager(cfg, plant, cells, RouteDatabase(cells),
                            planner_controller("greedy", cfg, plant, cells))
    rc = ReportCycle(fm)
    agvs = {a: MockAgv(a, cells, cells.node_cell[s], plant.params.speed_mps)
            for a, (s, _) in zip(ids, GRID_PAIRS)}
    goal = {a: cells.node_cell[g] for a, (_, g) in zip(ids, GRID_PAIRS)}

    def report(a, t):
        st = agvs[a].update(t)
        fm.report_state(StateReport(a, t, st.x, st.y, st.speed_mps, st.status), now_s=t)

    for a in ids:
        report(a, 0.0)
        assert fm.set_task(TaskSpec(f"goal-{a}", a, (str(GRID_PAIRS[ids.index(a)][1]),),
                                    loop=False)) is None
    out = {"refused": [], "first_cell": {}, "arrived": {}}
    for k in range(1, steps + 1):
        t = float(k)
        for a in ids:
            if (a, t) != late:
                report(a, t)
        res = rc.run(t, cfg, clock=lambda t=t: t, wait=False)
        if late is not None and t == late[1]:
            report(late[0], t)  # it comes after all
        for c in res.commands:
            out["first_cell"][(c.agv_id, t)] = (c.waypoints[0].cell, agvs[c.agv_id].cell)
            ok, why = agvs[c.agv_id].on_command(c, t)
            if not ok and "not newer" not in why:
                out["refused"].append((t, c.agv_id, why))
            report(c.agv_id, t)
        for a in ids:
            if agvs[a].cell == goal[a] and agvs[a].target is None:
                out["arrived"].setdefault(a, t)
            else:
                out["arrived"].pop(a, None)
    return out


@pytest.mark.parametrize("late", [("a0", 5.0), ("a1", 5.0), ("a2", 3.0)])
def test_a_late_state_with_coordination_rules_plans_the_agv_where_its_command_put_it(
        tmp_path, late):
    """With the coordination rules on (AGVs on task routes), an AGV whose state of the
    instant has not come is planned where its last command has taken it, not at the cell it
    last reported: such a plan was refused by the vehicle, which then stopped for good (the
    ROS one-shot on a grid map under CPU load)."""
    base = _grid_lockstep(tmp_path, None)
    assert not base["refused"] and len(base["arrived"]) == len(GRID_PAIRS)
    run = _grid_lockstep(tmp_path, late)
    planned, actual = run["first_cell"][late]
    assert planned == actual
    assert not run["refused"], run["refused"][:3]
    assert len(run["arrived"]) == len(GRID_PAIRS), run["arrived"]


def test_a_lockstep_cycle_waits_for_a_late_state_while_the_clock_stands(paper_plant,
                                                                         paper_cells):
    """The short state wait (a tenth of the period) is for a clock that runs on; while the
    clock stands still (lockstep: it waits for this cycle), the cycle waits up to
    state_sync_timeout_s, so that the plan does not depend on wall-clock timing."""
    import threading
    import time

    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells, state_sync_timeout_s=5.0)
    ids = list(agvs)

    def report(a, t):
        st = agvs[a].update(t)
        fm.report_state(StateReport(a, t, st.x, st.y, st.speed_mps, st.status), now_s=t)

    for a in ids:
        report(a, 0.0)
    for a in ids[1:]:
        report(a, 1.0)
    late = threading.Timer(1.0, report, (ids[0], 1.0))  # after the short wait (0.3 s)
    late.start()
    t0 = time.monotonic()
    res = rc.run(1.0, cfg, clock=lambda: 1.0)
    late.join()
    assert res.synced and time.monotonic() - t0 >= 0.9
    assert not any("did not arrive" in n for n in res.notes)
    # a clock that runs on: the short wait only
    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells, state_sync_timeout_s=5.0)
    for a in ids:
        report(a, 0.0)
    t0 = time.monotonic()
    res = rc.run(1.0, cfg, clock=lambda: 1.0 + (time.monotonic() - t0))
    assert not res.synced and time.monotonic() - t0 < 4.0


def test_a_hold_of_an_agv_standing_past_its_cells_centre_is_where_it_reports(paper_plant,
                                                                              paper_cells):
    """Issue 15 item 2: a hold is never behind the AGV's reported position. An AGV that
    stopped 3 cm past its cell's centre (it ignores its commands, or broke down) and says
    it stands is held where it reports; so is one that reports moving on, past the centre
    along its heading (ahead of its schedule); one that reports moving towards the centre
    is held at the centre (ahead of its report)."""
    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells, require_all_agvs=False)
    ids = list(agvs)
    standing, moving, towards = ids[:3]
    t = 0.0
    reported = {}
    east = (0.0, 0.0, 0.0, 1.0)  # heading +x
    west = (0.0, 0.0, 1.0, 0.0)  # heading -x
    for a in ids:
        x, y = paper_cells.xy[agvs[a].cell]
        x += 0.03 if a in (standing, moving, towards) else 0.0
        speed = 0.5 if a in (moving, towards) else 0.0
        reported[a] = (float(x), float(y))
        assert fm.report_state(StateReport(a, t, float(x), float(y), speed,
                                           quaternion=west if a == towards else east),
                               now_s=t) is None
    for a in (standing, moving, towards):  # all held: without a task an AGV stands
        fm.tracker.tracks[a].path = None
        fm.tracker.tracks[a].task = None
    res = rc.run(t, cfg, clock=lambda: t, wait=False)
    by = {c.agv_id: c for c in res.commands}
    assert all(by[a].hold for a in (standing, moving, towards))
    for a in (standing, moving):
        assert {(w.x, w.y) for w in by[a].waypoints} == {reported[a]}, a
    centre = tuple(float(v) for v in paper_cells.xy[by[towards].waypoints[0].cell])
    assert {(w.x, w.y) for w in by[towards].waypoints} == {centre} != {reported[towards]}


def test_a_hold_behind_the_newest_report_moves_there_only_within_a_cell(paper_plant,
                                                                        paper_cells):
    """The guard itself: a hold behind the newest report along its heading moves to it (and
    into the cell nearest to it); one ahead of it, or behind a report more than a cell away
    (another vehicle's under a shared id, a jump), stays; moving commands are left alone."""
    from agv_fleet_manager.control.messages import CommandSpec, WaypointSpec

    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells, require_all_agvs=False)
    a = next(iter(agvs))
    c0 = agvs[a].cell
    c1 = next(b for u, b in sorted(paper_cells.directed_moves) if u == c0)
    (x0, y0), (x1, y1) = paper_cells.xy[c0], paper_cells.xy[c1]
    L = math.hypot(x1 - x0, y1 - y0)
    yaw = math.atan2(y1 - y0, x1 - x0)  # heading from c0 to c1
    hold = CommandSpec(a, 1, 0.0, (WaypointSpec(0.0, float(x0), float(y0), c0),
                                   WaypointSpec(1.0, float(x0), float(y0), c0)), 3.0, True)
    go = replace(hold, hold=False)
    tr = fm.tracker.tracks[a]
    for f, moved in ((0.7, True), (0.2, True), (-0.2, False), (0.005, False)):
        px, py = x0 + f * (x1 - x0), y0 + f * (y1 - y0)
        tr.pose_xy, tr.pose_yaw = (float(px), float(py), 0.0), yaw
        out_hold, out_go = rc._holds_not_behind([hold, go])
        assert out_go == go
        if moved:
            assert {(w.x, w.y) for w in out_hold.waypoints} == {(float(px), float(py))}, f
            assert {w.cell for w in out_hold.waypoints} == {c1 if f > 0.5 else c0}, f
        else:
            assert out_hold == hold, f
    far = 1.05 * cfg.planning.cell_length_m / L
    tr.pose_xy = (float(x0 + far * (x1 - x0)), float(y0 + far * (y1 - y0)), 0.0)
    assert rc._holds_not_behind([hold]) == [hold]
    # ahead, but off the lane sideways by more than a waypoint may be from its cell's
    # centre (an AGV would refuse the command): stays. (A cell with no other cell's centre
    # within half a cell of such a place beside it.)
    side = 0.7 * cfg.planning.cell_length_m
    for u, b in sorted(paper_cells.directed_moves):
        (ux, uy), (bx, by) = paper_cells.xy[u], paper_cells.xy[b]
        h = math.atan2(by - uy, bx - ux)
        px = ux + 0.05 * math.cos(h) - side * math.sin(h)
        py = uy + 0.05 * math.sin(h) + side * math.cos(h)
        if paper_cells.nearest_cell(px, py)[1] > 0.5 * paper_cells.cell_length_m:
            break
    else:
        pytest.fail("no cell with room beside it on the paper plant")
    there = replace(hold, waypoints=tuple(replace(w, x=float(ux), y=float(uy), cell=u)
                                          for w in hold.waypoints))
    tr.pose_xy, tr.pose_yaw = (float(px), float(py), 0.0), h
    assert rc._holds_not_behind([there]) == [there]
    tr.pose_xy = (float(ux + 0.05 * math.cos(h)), float(uy + 0.05 * math.sin(h)), 0.0)
    assert rc._holds_not_behind([there]) != [there]  # on the lane: moved


def test_the_instant_is_never_nearer_than_recent_cycles_took_plus_the_delivery_margin(
        paper_plant, paper_cells):
    """The instant is rounded onto the time-step grid, up to a quarter step less ahead than
    plan_ahead_s, but never nearer than the slowest recent cycle plus delivery_margin_s: a
    plan that took as long would be dropped as late."""
    cfg, fm, rc, agvs = _setup(paper_plant, paper_cells)
    dt = cfg.planning.dt_s
    for took in (0.1, 0.71 * dt, 1.3 * dt, 2.05 * dt, cfg.planning.period_s + 0.2 * dt):
        rc._took.clear()
        rc._took.append((rc.cycle, took))
        rc._last_instant = -math.inf
        t = rc.instant(10.0, 10.01, cfg)
        need = min(took + cfg.delivery_margin_s, rc.max_lead_s(cfg))
        assert t >= 10.0 + need - 1e-9 and t >= 10.0 + cfg.plan_ahead_s - 0.25 * dt - 1e-9
        assert t - 10.0 < max(need, cfg.plan_ahead_s) + dt + 1e-9


def _keep_clear_by_hand(snap, regions, cells, safety_m):
    """The rule of :func:`keep_clear`, cell by cell with plain distances: each path is cut
    before its first cell (after the first) within ``safety_m`` of a cell of another's
    region and no farther from it than the cell before."""
    def d(c, me):
        xs = [math.hypot(*(cells.xy[c] - cells.xy[r])) for a, reg in regions.items()
              if a != me for r in reg]
        xs = [x for x in xs if x <= safety_m - 1e-6]
        return min(xs) if xs else math.inf

    def cut(path, me):
        ds = [d(c, me) for c in path]
        for k in range(1, len(path)):
            if ds[k] < math.inf and ds[k] <= ds[k - 1] + 1e-9:
                return tuple(path[:k])
        return tuple(path)

    return {a.agv_id: (cut(a.path_ahead, a.agv_id), tuple(cut(p, a.agv_id) for p in a.detours))
            if a.active and len(a.path_ahead) >= 2 else (a.path_ahead, a.detours)
            for a in snap.agvs}


@pytest.mark.parametrize("seed", range(6))
def test_keep_clear_agrees_with_the_rule_worked_by_hand(paper_cells, config, seed):
    """Random fleets of paths, detours and regions (several owners, overlapping, an owner's
    own region, inactive entries): every cut is the hand-worked rule's."""
    rng = random.Random(seed)
    succ = {c: [int(v) for v in paper_cells.neighbours(c)] for c in range(paper_cells.num_cells)}

    def walk(n, start=None):
        p = [rng.randrange(paper_cells.num_cells) if start is None else start]
        while len(p) < n and succ[p[-1]]:
            p.append(rng.choice(succ[p[-1]]))
        return tuple(p)

    agvs = []
    for k in range(30):
        path = walk(rng.randint(1, 14))
        dets = tuple(walk(rng.randint(1, 10), path[0]) for _ in range(rng.randint(0, 3)))
        gains = tuple(tuple(float(x) for x in range(len(p))) for p in (path, *dets))
        agvs.append(AgvSnapshot(f"v{k}", path, active=rng.random() > 0.15, detours=dets,
                                path_gains=gains))
    snap = FleetSnapshot(tuple(agvs))
    regions = {f"v{k}": frozenset(rng.randrange(paper_cells.num_cells)
                                  for _ in range(rng.randint(0, 6))) for k in range(0, 30, 2)}
    regions["v1"] = frozenset(walk(6))  # a lane of cells: paths along it keep their distance
    regions["gone"] = frozenset(walk(4))  # an owner not in the snapshot
    out, cut = keep_clear(snap, regions, paper_cells, config.safety_distance_m)
    want = _keep_clear_by_hand(snap, regions, paper_cells, config.safety_distance_m)
    got = {a.agv_id: (tuple(a.path_ahead), tuple(tuple(p) for p in a.detours)) for a in out.agvs}
    assert got == want
    assert set(cut) == {a.agv_id for a in snap.agvs if want[a.agv_id] != (
        tuple(a.path_ahead), tuple(a.detours))}
    for a, b in zip(snap.agvs, out.agvs):
        assert all(len(g) == len(p) for g, p in zip(b.path_gains, (b.path_ahead, *b.detours)))
        assert all(g == h[:len(g)] for g, h in zip(b.path_gains, a.path_gains))

