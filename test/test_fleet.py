"""The fleet manager is one brain for every host: the simulator (exact cells, lockstep) and
the planner node / bag replay (state reports, the cycle on a worker with a deadline) give the
same plans from the same inputs, coordination rules included."""

from __future__ import annotations

import numpy as np
import pytest

from agv_fleet_manager.control.detours import DetourPolicy
from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.control.fleet import FleetManager
from agv_fleet_manager.control.messages import StateReport, TaskSpec, build_commands
from agv_fleet_manager.control.tasks import OneShot
from agv_fleet_manager.core import CellGraph, PlanValidator

from .test_detours import GRID, _two_way_warehouse, corridor


class Recorder:
    """Forwards to a controller and keeps every (snapshot, plan)."""

    def __init__(self, ctl):
        self.ctl, self.name, self.log = ctl, ctl.name, []

    def plan(self, snapshot):
        plan = self.ctl.plan(snapshot)
        self.log.append((snapshot, plan))
        return plan


def _stations(plant, nodes):
    """A plant whose every node in ``nodes`` is a station of the same name."""
    plant.stations.update({n: n for n in nodes})
    return plant


def _run_exact(plant, cells, starts, goals, policy, cycles):
    from agv_fleet_manager.sim.simulator import Simulator

    rec = Recorder(make_controller("highs", plant, cells, GRID))
    sim = Simulator(plant, cells, GRID, rec, deadlock_timeout_s=30.0, starts=starts,
                    tasks=OneShot(goals), detours=policy)
    sim.run(cycles * GRID.period_s)
    return rec.log, sim


def _run_reports(plant, cells, starts, goals, policy, cycles, first_cycle_steps=0,
                 again_after_command=True):
    """The node's way in: a task per AGV, and a state report per AGV per time step with
    the position the plan put it at (as mock AGVs report it), then one cycle per period.
    ``first_cycle_steps``: time steps of reports (the AGVs standing, tasks known) before the
    first cycle, as under ROS, where the planner's first timer tick comes a period after
    the clock starts."""
    rec = Recorder(make_controller("highs", plant, cells, GRID))
    mgr = FleetManager(cells, GRID, rec, list(starts), detours=policy, tasks=OneShot(goals))
    given = OneShot(goals)
    cur = {a: cells.node_cell[n] for a, n in starts.items()}
    dt = GRID.dt_s

    def report(t):
        for a, c in cur.items():
            x, y = cells.xy[c]
            assert mgr.report_state(StateReport(a, t, float(x), float(y))) is None

    report(0.0)
    for a in starts:  # the first goal arrives as a task message (OneShot hands out the rest)
        goal = given.next_goal(a, starts[a])
        mgr.tasks.given.add(a)
        assert mgr.set_task(TaskSpec(f"t-{a}", a, stations=(goal,), loop=False)) is None
    for step in range(1, first_cycle_steps + 1):
        report(step * dt)
    step = first_cycle_steps
    for cycle in range(cycles):
        t = step * dt
        out = mgr.plan_cycle(t, cycle, stale_after_s=10.0, deadline_s=30.0).outcome
        plan = out.plan
        cmds = build_commands(plan, t, cells, dt, GRID.horizon_s, cycle)
        mgr.hand_out(plan, cmds)
        if again_after_command:
            report(t)
        for s in range(1, GRID.execute_steps + 1):
            step += 1
            for i, a in enumerate(plan.agv_ids):
                cur[a] = int(plan.trajectories[i, s])
            report(step * dt)
    mgr.shutdown()
    return rec.log, mgr


CASES = {
    "head-on in a two-way corridor with a siding": (
        lambda: _stations(corridor(7, 3), [f"c{k}" for k in range(7)] + ["s"]),
        {"a": "c0", "b": "c6"}, {"a": "c6", "b": "c0"}, 40),
    "parked AGV in the way": (
        lambda: _stations(corridor(7, 3), [f"c{k}" for k in range(7)] + ["s"]),
        {"a": "c0", "p": "c3"}, {"a": "c6", "p": "c3"}, 30),
}


@pytest.mark.parametrize("first_cycle_steps", [0, 1, 48])
@pytest.mark.parametrize("case", sorted(CASES))
def test_simulator_and_state_reports_give_the_same_plans(case, first_cycle_steps):
    """Also when the first cycle comes some steps after the first reports (the planner
    node's timer): standing still before anyone was told to move is not waiting, and the
    rules count time from the manager's first cycle, not from the plant clock's zero."""
    make, starts, goals, cycles = CASES[case]
    plant = make()
    cells = CellGraph(plant, GRID.cell_length_m)
    policy = DetourPolicy(rerank_steps=5)  # the tie-break order changes within the run
    exact, sim = _run_exact(plant, cells, starts, goals, policy, cycles)
    reports, mgr = _run_reports(plant, cells, starts, goals, policy, cycles,
                                first_cycle_steps)
    assert len(exact) == len(reports) == cycles
    for k, ((s1, p1), (s2, p2)) in enumerate(zip(exact, reports)):
        assert s1.agvs == s2.agvs, f"cycle {k}: snapshots differ"
        np.testing.assert_array_equal(p1.trajectories, p2.trajectories, err_msg=f"cycle {k}")
    # the coordination rules did something, and both ended where the goals are
    assert any(a.detours for s, _ in exact for a in s.agvs)
    goal_cell = {a: cells.node_cell[g] for a, g in goals.items()}
    assert {v.agv_id: v.cell for v in sim.agvs} == goal_cell
    assert {v.agv_id: v.cell for v in mgr.vehicles} == goal_cell
    shift = first_cycle_steps * GRID.dt_s
    assert sim.last_arrival == {a: t - shift for a, t in mgr.last_arrival.items()}


def test_state_reports_resolve_a_standoff_that_holds_without_detours():
    """Driven by reports, as the node is: a head-on pair in a corridor with a siding gets
    through with the coordination rules, and stays stuck without them."""
    plant = _stations(corridor(7, 3), [f"c{k}" for k in range(7)] + ["s"])
    cells = CellGraph(plant, GRID.cell_length_m)
    starts, goals = {"a": "c0", "b": "c6"}, {"a": "c6", "b": "c0"}
    validator = PlanValidator(cells, GRID.safety_distance_m, GRID.speed_mps, GRID.dt_s)
    ends = {}
    for label, policy in (("on", DetourPolicy()), ("off", None)):
        log, mgr = _run_reports(plant, cells, starts, goals, policy, 40)
        assert all(validator.validate(s, p.trajectories).ok for s, p in log)
        ends[label] = {v.agv_id: v.cell for v in mgr.vehicles}
    goal_cell = {a: cells.node_cell[g] for a, g in goals.items()}
    assert ends["on"] == goal_cell
    assert ends["off"] != goal_cell


def test_report_mode_on_a_two_way_warehouse_matches_the_simulator():
    plant = _two_way_warehouse()
    cells = CellGraph(plant, GRID.cell_length_m)
    picks = sorted(n for n, d in plant.graph.nodes(data=True) if d["pick"])
    plant.stations.update({n: n for n in picks})
    from agv_fleet_manager.sim.scenarios import separated_starts

    starts = separated_starts(plant, 8, 1.0, seed=3)
    rng = np.random.default_rng(0)
    goals = {a: picks[int(rng.integers(len(picks)))] for a in starts}
    goals = {a: g for a, g in goals.items() if g != starts[a]}
    starts = {a: starts[a] for a in goals}
    exact, _ = _run_exact(plant, cells, starts, goals, DetourPolicy(), 40)
    reports, _ = _run_reports(plant, cells, starts, goals, DetourPolicy(), 40)
    for k, ((s1, p1), (s2, p2)) in enumerate(zip(exact, reports)):
        assert s1.agvs == s2.agvs, f"cycle {k}: snapshots differ"
        np.testing.assert_array_equal(p1.trajectories, p2.trajectories, err_msg=f"cycle {k}")
