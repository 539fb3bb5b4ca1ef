"""Candidates, conflicts, ILP and QUBO, checked against independent brute force."""

from __future__ import annotations

import itertools

import dimod
import numpy as np
import pytest

from agv_fleet_manager.core import (
    AgvSnapshot,
    FleetSnapshot,
    PlanningConfig,
    RouteDatabase,
    UnsafeSnapshotError,
    build_problem,
)
from agv_fleet_manager.solvers import get_backend

from .conftest import random_instance


def test_paper_numbers_give_six_candidates(config):
    assert config.cell_length_m == 0.5
    assert config.horizon_steps == 5
    assert config.execute_steps == 3
    assert config.min_separation_cells == 3
    assert config.footprint_radius == 1  # 2r+1 = 3 cells = 1.5 m along a lane


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="period_s"):
        PlanningConfig(period_s=6.0)
    with pytest.raises(ValueError, match="speed_mps"):
        PlanningConfig(speed_mps=-1)
    with pytest.raises(ValueError, match="multiple of dt_s"):
        PlanningConfig(horizon_s=5.5)


def test_candidates_are_prefixes(paper_cells, config):
    routes = RouteDatabase(paper_cells)
    loop = routes.loop("circumference")
    snap = FleetSnapshot((AgvSnapshot("a", loop[:12]),))
    p = build_problem(paper_cells, snap, config)
    assert p.num_variables == 6
    for a in range(6):
        cand = p.candidate(a)
        assert cand.advance_cells == a
        assert cand.cells == tuple(loop[min(t, a)] for t in range(6))
    assert list(p.weights) == [0, 1, 2, 3, 4, 5]
    # an inactive AGV only holds; a short path limits the advance
    snap = FleetSnapshot((AgvSnapshot("a", loop[:12], active=False),
                          AgvSnapshot("b", loop[20:23])))
    p = build_problem(paper_cells, snap, config)
    assert list(np.diff(p.agv_ptr)) == [1, 3]


def test_route_database_caches(paper_cells):
    db = RouteDatabase(paper_cells)
    a = db.shortest("n0_0", "n3_2")
    b = db.shortest("n0_0", "n3_2")
    assert a is b and db.hits == 1 and db.misses == 1
    assert a[0] == paper_cells.node_cell["n0_0"] and a[-1] == paper_cells.node_cell["n3_2"]
    with pytest.raises(ValueError, match="unknown plant node"):
        db.shortest("n0_0", "nowhere")


def plane_approach(xy, ca, cb) -> float:
    """Closest approach (m) of two cell sequences ``ca``, ``cb`` (one cell per step, moving
    in straight lines between cells), by sampling each step at 240 instants: every closest
    approach on these grids (cell offsets of 0.5 m, moves of 0.5 m along the axes) falls on
    a multiple of 1/240 of a step. Independent of the index and of the validator."""
    s = np.linspace(0.0, 1.0, 241)[:, None]
    best = np.inf
    for t in range(len(ca) - 1):
        pa = xy[ca[t]] + s * (xy[ca[t + 1]] - xy[ca[t]])
        pb = xy[cb[t]] + s * (xy[cb[t + 1]] - xy[cb[t]])
        best = min(best, float(np.hypot(*(pa - pb).T).min()))
    return best


def brute_force_conflicts(problem, config):
    """All pairs of candidates of different AGVs whose centres come closer than the safety
    distance in the plane at some instant (:func:`plane_approach`), never by the index.
    Two fixed AGVs (one hold candidate each) never conflict: nobody can move them."""
    out = set()
    xy = problem.cells.xy
    n_cand = np.diff(problem.agv_ptr)
    for a, b in itertools.combinations(range(problem.num_variables), 2):
        if problem.cand_agv[a] == problem.cand_agv[b]:
            continue
        if n_cand[problem.cand_agv[a]] == 1 and n_cand[problem.cand_agv[b]] == 1:
            continue
        if plane_approach(xy, problem.positions[a], problem.positions[b]) < (
                config.safety_distance_m - 1e-6):
            out.add((a, b))
    return out


@pytest.mark.parametrize("seed", range(12))
def test_conflict_index_equals_brute_force(seed):
    cfg = PlanningConfig(merge_zones=False)
    inst = random_instance(seed, n_agvs=4, config=cfg)
    if inst is None:
        pytest.skip("no separated placement")
    cells, snap, cfg = inst
    p = build_problem(cells, snap, cfg)
    got = {tuple(x) for x in p.conflicts.tolist()}
    assert got == brute_force_conflicts(p, cfg)  # nothing unsafe allowed, nothing safe barred


def test_unsafe_snapshot_is_reported(paper_cells, config):
    loop = RouteDatabase(paper_cells).loop("circumference")
    snap = FleetSnapshot((AgvSnapshot("a", loop[0:10]), AgvSnapshot("b", loop[2:12])))
    with pytest.raises(UnsafeSnapshotError, match="a/b"):
        build_problem(paper_cells, snap, config)


def test_merge_zone_prevents_the_standoff():
    """Two AGVs on different lanes into one merge node may not both be on its approach.
    The lanes come in from opposite sides: on perpendicular ones (the paper plant's) the
    plane rule alone keeps two AGVs off the approach, here only the zone rule does."""
    from agv_fleet_manager.core import CellGraph, plant_from_dict

    plant = plant_from_dict({
        "nodes": [{"id": "w", "x": -5, "y": 0}, {"id": "e", "x": 5, "y": 0},
                  {"id": "m", "x": 0, "y": 0}, {"id": "n", "x": 0, "y": 5}],
        "lanes": [{"from": "w", "to": "m"}, {"from": "e", "to": "m"}, {"from": "m", "to": "n"}]})
    config = PlanningConfig()
    cells = CellGraph(plant, config.cell_length_m)
    l1, l2 = cells.lane_cells[("w", "m")], cells.lane_cells[("e", "m")]
    beyond = cells.lane_cells[("m", "n")][1:]
    # A 4 cells before the node, B 3 cells before: each can reach the approach (2 cells).
    pa = tuple(l1[-5:]) + beyond
    pb = tuple(l2[-4:]) + beyond
    snap = FleetSnapshot((AgvSnapshot("a", pa), AgvSnapshot("b", pb)))
    p = build_problem(cells, snap, config)
    best = get_backend("highs").solve(p, time_limit_s=5, seed=0)
    traj = p.trajectories(best.choice)
    zone = set(next(iter(cells.merge_approaches(2))).tolist())
    assert cells.node_cell["m"] in zone
    for t in range(traj.shape[1]):
        assert not (traj[0, t] in zone and traj[1, t] in zone)
    # without the zone rule both may stop on the approach: the deadlock the rule prevents
    p2 = build_problem(cells, snap, PlanningConfig(merge_zones=False))
    assert len(p2.conflicts) < len(p.conflicts)


def _all_vectors(n_vars):
    return np.array(list(itertools.product([0, 1], repeat=n_vars)), dtype=float)


@pytest.mark.parametrize("seed", range(10))
def test_qubo_ground_state_equals_ilp_optimum(seed):
    inst = random_instance(seed, n_agvs=3)
    if inst is None:
        pytest.skip("no separated placement")
    cells, snap, cfg = inst
    p = build_problem(cells, snap, cfg)
    if p.num_variables > 18:
        pytest.skip("too big to enumerate")
    bqm = p.bqm()
    ss = dimod.ExactSolver().sample(bqm)
    ground = ss.first.energy
    opt = get_backend("highs").solve(p, time_limit_s=5, seed=0)
    assert opt.optimal
    assert ground == pytest.approx(-opt.objective)
    # every ground state is feasible and optimal; every infeasible state is strictly higher
    for rec in ss.data(["sample", "energy"]):
        x = np.array([rec.sample[a] for a in range(p.num_variables)])
        choice = p.choice_from_vector(x)
        feasible = choice is not None and p.is_feasible(choice)
        if not feasible:
            assert rec.energy > ground + 1e-9
        assert rec.energy == pytest.approx(p.energy_of_vector(x))


def test_paper_form_relation():
    """The paper's (Σ F q − 1)² collision term = our pair term with 2λ2 per shared resource,
    a linear reward λ2·d_a and a constant λ2·|R| (problem.paper_bqm docstring)."""
    inst = random_instance(3, n_agvs=3)
    cells, snap, cfg = inst
    p = build_problem(cells, snap, cfg)
    lam1, lam2 = 7.0, 3.0
    paper = p.paper_bqm(lam1, lam2)
    rng = np.random.default_rng(0)
    R = len(p.res_ptr) - 1
    members = [set(p.res_cand[p.res_ptr[k]:p.res_ptr[k + 1]].tolist()) for k in range(R)]
    for _ in range(50):
        x = rng.integers(0, 2, p.num_variables)
        e = paper.energy({a: int(x[a]) for a in range(p.num_variables)})
        # independent evaluation of the formula as written in the paper
        onehot = sum((x[p.agv_ptr[i]:p.agv_ptr[i + 1]].sum() - 1) ** 2
                     for i in range(p.num_agvs))
        coll = sum((sum(x[a] for a in m) - 1) ** 2 for m in members)
        assert e == pytest.approx(-p.weights @ x + lam1 * onehot + lam2 * coll)
        # and the expansion written in the docstring
        d = np.array([sum(a in m for m in members) for a in range(p.num_variables)])
        pair = sum(x[a] * x[b] * sum(a in m and b in m for m in members)
                   for a, b in itertools.combinations(range(p.num_variables), 2))
        expanded = (-(p.weights + lam2 * d) @ x + lam1 * onehot + 2 * lam2 * pair + lam2 * R)
        assert e == pytest.approx(expanded)


def test_priority_rule_counts_followers(paper_cells):
    loop = RouteDatabase(paper_cells).loop("circumference")
    cfg = PlanningConfig(priority_rule=True, priority_gain=0.5)
    # leader at 20, two followers behind it within 10 m (20 cells)
    snap = FleetSnapshot((AgvSnapshot("lead", loop[20:60]), AgvSnapshot("f1", loop[14:60]),
                          AgvSnapshot("f2", loop[8:60])))
    p = build_problem(paper_cells, snap, cfg)
    assert p.priority[0] == pytest.approx(2.0)  # the queue behind lead: f1 and f2
    assert p.priority[1] == pytest.approx(1.5)
    assert p.priority[2] == pytest.approx(1.0)
