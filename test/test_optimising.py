"""The receding-horizon planner through the cycle: backups, the one validator and the one
fallback ladder (control/cycle.py), the safety gate."""

from __future__ import annotations

import numpy as np

from agv_fleet_manager.control.cycle import PlanningCycle
from agv_fleet_manager.control.optimising import OptimisingController, SolveOptions
from agv_fleet_manager.core import (
    AgvSnapshot,
    CellGraph,
    FleetSnapshot,
    PlanningConfig,
    RouteDatabase,
    build_problem,
)
from agv_fleet_manager.core.plant import plant_from_dict
from agv_fleet_manager.solvers import Backend, BackendUnavailable, SolveResult, get_backend


class Unavailable(Backend):
    name = "nope"

    def solve(self, problem, *, time_limit_s, seed=None):
        raise BackendUnavailable("nope: no API token")


class Liar(Backend):
    """Claims a feasible answer: the front AGV holds, the others drive into it."""

    name = "liar"

    def solve(self, problem, *, time_limit_s, seed=None):
        choice = problem.agv_ptr[1:] - 1
        choice[-1] = problem.agv_ptr[-2]
        return SolveResult(self.name, choice, problem.objective(choice), 0.0, True)


def _queue(cells, n=4, gap=3, start=0):
    loop = RouteDatabase(cells).loop("circumference")
    return FleetSnapshot(tuple(AgvSnapshot(f"q{i}", tuple(loop[start + gap * i:start + gap * i
                                                               + 20])) for i in range(n)))


def big_problem(n_agvs=400):
    """A 40x40 grid of one-way rings with many AGVs (for size limits)."""
    cols = rows = 42
    nodes = [{"id": f"{x}_{y}", "x": 2.0 * x, "y": 2.0 * y} for x in range(cols)
             for y in range(rows)]
    lanes = []
    for y in range(rows):
        for x in range(cols - 1):
            a, b = f"{x}_{y}", f"{x + 1}_{y}"
            lanes.append({"from": a, "to": b} if y % 2 == 0 else {"from": b, "to": a})
    for x in range(cols):
        for y in range(rows - 1):
            a, b = f"{x}_{y}", f"{x}_{y + 1}"
            lanes.append({"from": a, "to": b} if x % 2 == 0 else {"from": b, "to": a})
    plant = plant_from_dict({"nodes": nodes, "lanes": lanes}, "grid")
    cfg = PlanningConfig()
    cells = CellGraph(plant, cfg.cell_length_m)
    agvs = []
    for i in range(n_agvs):
        y = 2 * (i // 20) % rows
        x0 = 2 * (i % 20)
        path = tuple(cells.path_cells([f"{x}_{y}" for x in range(x0, min(x0 + 3, cols))]))
        agvs.append(AgvSnapshot(f"a{i}", path))
    return build_problem(cells, FleetSnapshot(tuple(agvs)), cfg)


def _cycle(cells, config, planner):
    return PlanningCycle(planner, cells, config)


def test_backup_used_when_backend_unavailable(paper_cells, config):
    pl = OptimisingController(paper_cells, config, Unavailable(), get_backend("highs"))
    out = _cycle(paper_cells, config, pl).run_inline(_queue(paper_cells))
    assert out.plan.backend == "highs"
    assert "no API token" in out.fallback
    assert out.validation_ok and out.plan.validation.ok and not out.rejected


def test_everything_fails_means_hold(paper_cells, config):
    pl = OptimisingController(paper_cells, config, Unavailable(), None)
    out = _cycle(paper_cells, config, pl).run_inline(_queue(paper_cells))
    assert out.plan.backend == "hold" and out.fallback.startswith("hold in place")
    assert "no API token" in out.fallback
    assert (out.plan.trajectories == out.plan.trajectories[:, :1]).all()
    assert out.validation_ok


def test_validator_rejection_never_published(paper_cells, config):
    pl = OptimisingController(paper_cells, config, Liar(), None)
    snap = _queue(paper_cells, n=3, gap=3)
    out = _cycle(paper_cells, config, pl).run_inline(snap)
    assert "validator rejected liar's plan" in out.fallback and out.rejected
    assert out.validation_ok
    assert out.plan.backend in ("hold", "previous")


def test_previous_remainder_used_after_a_good_plan(paper_cells, config):
    good = get_backend("highs")
    pl = OptimisingController(paper_cells, config, good, None, SolveOptions(seed=0))
    cycle = _cycle(paper_cells, config, pl)
    snap = _queue(paper_cells, n=2, gap=3)  # at the separation: the liar's plan is unsafe
    first = cycle.run_inline(snap)
    assert first.fallback == "" and first.plan.advance_cells.sum() > 0
    # advance the fleet by the executed steps, then let the backend lie
    E = config.execute_steps
    loop = RouteDatabase(paper_cells).loop("circumference")
    moved = []
    for a, traj in zip(snap.agvs, first.plan.trajectories):
        k = a.path_ahead.index(int(traj[E]))
        start = loop.index(a.path_ahead[0]) + k
        moved.append(AgvSnapshot(a.agv_id, tuple(loop[start:start + 20])))
    pl.set_backend(Liar())
    second = cycle.run_inline(FleetSnapshot(tuple(moved), time_s=config.period_s, cycle=1))
    assert second.validation_ok and second.rejected
    assert second.plan.backend == "previous", second.fallback
    assert second.fallback.startswith("previous plan's remainder: validator rejected liar")
    rest = first.plan.trajectories[:, E:]
    pad = np.repeat(rest[:, -1:], E, axis=1)
    want = np.concatenate([rest, pad], axis=1)[:, : config.horizon_steps + 1]
    assert np.array_equal(second.plan.trajectories, want)


def test_unsafe_snapshot_holds_only_the_agvs_too_close(paper_cells, config):
    """Issue 15 item 2: the three AGVs of a too-close queue hold where they are (their
    closeness tolerated while they hold still); an AGV far from them is planned as usual."""
    pl = OptimisingController(paper_cells, config, get_backend("highs"), None)
    loop = RouteDatabase(paper_cells).loop("circumference")
    close = _queue(paper_cells, n=3, gap=1)
    far = AgvSnapshot("far", tuple(loop[40:60]))
    out = _cycle(paper_cells, config, pl).run_inline(
        FleetSnapshot(close.agvs + (far,)))
    assert "local hold: q0, q1, q2" in out.fallback, out.fallback
    assert out.plan.info["emergency"] and out.plan.info["held"] == ("q0", "q1", "q2")
    traj = out.plan.trajectories
    assert (traj[:3] == traj[:3, :1]).all()  # the close ones hold
    assert traj[3, -1] != traj[3, 0]  # the far one drives on
    assert out.validation_ok  # pre-existing closeness tolerated only because those hold


def test_two_fixed_obstacles_close_together_do_not_stop_the_others(paper_cells, config):
    """Two stale AGVs (fixed obstacles) closer than the safety distance: nobody moves them,
    so the problem tolerates their closeness and plans the rest."""
    loop = RouteDatabase(paper_cells).loop("circumference")
    snap = FleetSnapshot((AgvSnapshot("s0", (loop[0],), active=False),
                          AgvSnapshot("s1", (loop[1],), active=False),
                          AgvSnapshot("m", tuple(loop[40:60]))))
    p = build_problem(paper_cells, snap, config)
    fixed = {int(p.agv_ptr[0]), int(p.agv_ptr[1])}
    assert not any(set(map(int, c)) <= fixed for c in p.conflicts)
    pl = OptimisingController(paper_cells, config, get_backend("highs"), None)
    out = _cycle(paper_cells, config, pl).run_inline(snap)
    assert out.fallback == "" and out.validation_ok
    assert out.plan.trajectories[2, -1] != loop[40]


def test_priority_rule_changes_who_goes_first(paper_cells):
    """'Gurobi +': at a merge, the AGV with the longer queue behind it goes first."""
    g = paper_cells.plant.graph
    merge = next(n for n in g.nodes if g.in_degree(n) >= 2)
    u1, u2 = list(g.predecessors(merge))[:2]
    l1, l2 = paper_cells.lane_cells[(u1, merge)], paper_cells.lane_cells[(u2, merge)]
    out = paper_cells.lane_cells[(merge, next(iter(g.successors(merge))))][1:]
    agvs = [AgvSnapshot("solo", tuple(l1[-5:]) + out)]
    agvs += [AgvSnapshot(f"q{k}", tuple(l2[-5 - 3 * k:]) + out) for k in range(3)]
    snap = FleetSnapshot(tuple(agvs))
    plain = OptimisingController(paper_cells, PlanningConfig(), get_backend("highs"))
    prio = OptimisingController(paper_cells, PlanningConfig(priority_rule=True),
                                  get_backend("highs"))
    a = _cycle(paper_cells, PlanningConfig(), plain).run_inline(snap)
    b = _cycle(paper_cells, PlanningConfig(priority_rule=True), prio).run_inline(snap)
    assert a.validation_ok and b.validation_ok and not (a.fallback or b.fallback)
    a, b = a.plan, b.plan
    assert b.advance_cells[1] >= a.advance_cells[1]
    assert b.advance_cells[1] > 0


def test_gurobi_licence_limit_falls_back_to_backup():
    from agv_fleet_manager.solvers import availability

    if not availability("gurobi"):
        import pytest

        pytest.skip(availability("gurobi").reason)
    p = big_problem(n_agvs=400)
    pl = OptimisingController(p.cells, p.config, get_backend("gurobi"), get_backend("highs"))
    out = PlanningCycle(pl, p.cells, p.config).run_inline(p.snapshot)
    assert out.validation_ok
    if out.plan.backend == "highs":
        assert "size-limited licence" in out.fallback
