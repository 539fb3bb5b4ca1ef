"""Decomposition into conflict components: as good as the monolithic optimum for exact
backends, in-process and across worker processes, with and without the frontier DP."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from agv_fleet_manager.core import PlanValidator, build_problem
from agv_fleet_manager.solvers import frontier, get_backend
from agv_fleet_manager.solvers.decompose import DecomposingBackend
from agv_fleet_manager.solvers.frontier import solve_components

from .conftest import random_instance


@pytest.mark.parametrize("seed", range(6))
def test_split_equals_monolithic_optimum(seed):
    inst = random_instance(seed, n_agvs=6, cols=4, rows=4)
    if inst is None:
        pytest.skip("no separated placement")
    cells, snap, cfg = inst
    p = build_problem(cells, snap, cfg)
    mono = get_backend("highs").solve(p, time_limit_s=10, seed=0)
    split = get_backend("highs+split", workers=1).solve(p, time_limit_s=10, seed=0)
    assert split.optimal and mono.optimal
    if len(p.conflicts):
        assert split.info["dp"] > 0  # the frontier DP took the conflicting components
    assert split.objective == pytest.approx(mono.objective)
    assert p.is_feasible(split.choice)
    val = PlanValidator(cells, cfg.safety_distance_m, cfg.speed_mps, cfg.dt_s)
    assert val.validate(snap, p.trajectories(split.choice)).ok


def test_restrict_keeps_the_component_structure():
    inst = random_instance(1, n_agvs=6, cols=4, rows=4)
    cells, snap, cfg = inst
    p = build_problem(cells, snap, cfg)
    for agvs in p.component_agvs():
        sub = p.restrict(agvs)
        assert sub.num_agvs == len(agvs)
        assert np.array_equal(sub.weights, p.weights[sub.global_index])
        g = {tuple(x) for x in p.conflicts.tolist()}
        mapped = {(int(sub.global_index[a]), int(sub.global_index[b]))
                  for a, b in sub.conflicts.tolist()}
        inside = {c for c in g if c[0] in set(sub.global_index.tolist())}
        assert mapped == inside


def warehouse_problem(n_agvs=150, seed=0):
    """A busy generated warehouse: many AGVs 1.6 m apart heading to pick locations."""
    from agv_fleet_manager.core import (
        AgvSnapshot,
        CellGraph,
        FleetSnapshot,
        PlanningConfig,
        RouteDatabase,
    )
    from agv_fleet_manager.core.generators import warehouse_plant
    from agv_fleet_manager.sim.scenarios import separated_starts

    plant = warehouse_plant(8, 8, 6, 2)
    cfg = PlanningConfig()
    cells = CellGraph(plant, cfg.cell_length_m)
    db = RouteDatabase(cells)
    picks = sorted(n for n, d in plant.graph.nodes(data=True) if d["pick"])
    rng = np.random.default_rng(seed)
    agvs = []
    for aid, node in separated_starts(plant, n_agvs, 1.6, seed).items():
        goal = picks[int(rng.integers(len(picks)))]
        path = db.shortest(node, goal) if goal != node else (cells.node_cell[node],)
        agvs.append(AgvSnapshot(aid, path))
    return build_problem(cells, FleetSnapshot(tuple(agvs)), cfg)


def test_parallel_workers_match_in_process():
    p = warehouse_problem()
    assert len(p.conflicts) > 0
    inproc = get_backend("greedy+split", workers=1).solve(p, time_limit_s=10, seed=0)
    # The DP off, so that every conflicting component goes to the worker processes.
    be = get_backend("highs+split", workers=2, parallel_min_variables=0, dp_max_states=0)
    try:
        par = be.solve(p, time_limit_s=10, seed=0)
    finally:
        be.close()
    assert par.info["parallel"] and par.info["solved"] > 1
    assert par.optimal
    mono = get_backend("highs").solve(p, time_limit_s=30, seed=0)
    assert par.objective == pytest.approx(mono.objective)
    assert par.objective >= inproc.objective


def test_composite_wraps_the_child_it_is_given():
    """A child instance handed in directly (no registry): solved in-process, and pickled to
    the worker processes when no factory is given; the DP default follows the child."""
    p = warehouse_problem(n_agvs=60, seed=1)
    mono = get_backend("highs").solve(p, time_limit_s=30, seed=0)
    child = get_backend("highs")
    be = DecomposingBackend(child, workers=2, parallel_min_variables=0, dp_max_states=0)
    assert be.child is child and be.name == "highs+split"
    try:
        par = be.solve(p, time_limit_s=10, seed=0)
    finally:
        be.close()
    assert par.info["parallel"] and par.info["solver_calls"] > 1 and par.optimal
    assert par.objective == pytest.approx(mono.objective)
    own = DecomposingBackend(get_backend("highs"), workers=1).solve(p, time_limit_s=10, seed=0)
    assert own.info["dp"] > 0 and own.objective == pytest.approx(mono.objective)
    assert DecomposingBackend(get_backend("greedy")).dp_max_states == 0
    with pytest.raises(TypeError, match="child must be a Backend"):
        DecomposingBackend("highs")


def test_split_passes_inner_options_to_the_child():
    be = get_backend("sa+split", workers=1, inner_options={"num_reads": 3})
    assert be.child.name == "sa" and be.child.num_reads == 3
    assert be.child_factory().num_reads == 3  # what each worker process builds


def test_unknown_inner_backend():
    with pytest.raises(ValueError, match="NAME\\+split"):
        get_backend("warp+split")


def brute_force(problem, agvs):
    """Best objective over every assignment of ``agvs`` (an independent check: plain
    enumeration against the pairwise conflict list)."""
    conf = {tuple(x) for x in problem.conflicts.tolist()}
    ranges = [range(problem.agv_ptr[i], problem.agv_ptr[i + 1]) for i in agvs]
    best = -np.inf
    for combo in itertools.product(*ranges):
        if any((min(a, b), max(a, b)) in conf for a, b in itertools.combinations(combo, 2)):
            continue
        best = max(best, float(problem.weights[list(combo)].sum()))
    return best


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("paths", ["fast", "fallback"])
def test_frontier_dp_is_the_optimum_of_every_component(seed, paths, monkeypatch):
    if paths == "fallback":  # binary search for conflicts, lexsort on unpacked keys
        monkeypatch.setattr(frontier, "TABLE_MAX_D", 0)
        monkeypatch.setattr(frontier, "PACK_BITS", 0)
    inst = random_instance(100 + seed, n_agvs=7, cols=3, rows=3, spacing=2.0)
    if inst is None:
        pytest.skip("no separated placement")
    cells, snap, cfg = inst
    p = build_problem(cells, snap, cfg)
    comps = [c for c in p.component_agvs() if len(c) > 1]
    if not comps:
        pytest.skip("no conflicts")
    choice, unsolved = solve_components(p, comps, max_states=10**6)
    assert unsolved == []
    # A small work budget gives the largest components up; the rest stay exact.
    for budget in (1, 40):
        small, given_up = solve_components(p, comps, max_states=10**6, max_rows=budget)
        for k, c in enumerate(comps):
            if k in given_up:
                assert (small[c] == -1).all()
            else:
                assert float(p.weights[small[c]].sum()) == pytest.approx(brute_force(p, c))
    for c in comps:
        chosen = choice[c]
        assert (p.cand_agv[chosen] == c).all()
        x = set(chosen.tolist())
        assert not any(a in x and b in x for a, b in p.conflicts.tolist())
        assert float(p.weights[chosen].sum()) == pytest.approx(brute_force(p, c))


@pytest.mark.parametrize("max_states,workers", [(1, 1), (4, 1), (2048, 1), (6, 2)])
def test_dp_with_ilp_for_the_rest_equals_monolithic_optimum(max_states, workers):
    """However the components are shared between the DP and HiGHS (in this process or in
    workers), the optimum is the same."""
    p = warehouse_problem(n_agvs=150, seed=2)
    mono = get_backend("highs").solve(p, time_limit_s=30, seed=0)
    be = get_backend("highs+split", workers=workers, dp_max_states=max_states,
                     parallel_min_variables=0)
    try:
        r = be.solve(p, time_limit_s=10, seed=0)
    finally:
        be.close()
    if workers > 1:
        assert r.info["parallel"] and 0 < r.info["dp"] < r.info["solved"]
    assert mono.optimal and r.optimal and r.feasible
    assert r.objective == pytest.approx(mono.objective)
    if max_states == 1:
        assert r.info["solver_calls"] == 1  # some component was given up to HiGHS
    if max_states == 2048:
        assert r.info["dp"] == r.info["solved"]


def test_dp_off_and_samplers_keep_their_inner_backend():
    p = warehouse_problem(n_agvs=60, seed=1)
    off = get_backend("highs+split", workers=1, dp_max_states=0).solve(p, time_limit_s=10)
    assert off.info["dp"] == 0 and off.optimal
    greedy = get_backend("greedy+split", workers=1).solve(p, time_limit_s=10, seed=0)
    assert greedy.info["dp"] == 0


def test_dp_options_are_checked():
    with pytest.raises(ValueError, match="dp_max_states"):
        get_backend("highs+split", dp_max_states=-1)
    with pytest.raises(ValueError, match="dp_max_agvs"):
        get_backend("highs+split", dp_max_agvs=1)
