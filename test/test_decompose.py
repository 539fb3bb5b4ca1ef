"""Decomposition into conflict components: as good as the monolithic optimum for exact
backends, in-process and across worker processes."""

from __future__ import annotations

import numpy as np
import pytest

from agv_fleet_manager.core import PlanValidator, build_problem
from agv_fleet_manager.solvers import get_backend

from .conftest import random_instance
from .test_planner import big_problem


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


def test_parallel_workers_match_in_process():
    p = big_problem(n_agvs=300)
    inproc = get_backend("greedy+split", workers=1).solve(p, time_limit_s=10, seed=0)
    be = get_backend("highs+split", workers=2, parallel_min_variables=0)
    try:
        par = be.solve(p, time_limit_s=10, seed=0)
    finally:
        be.close()
    assert par.info["parallel"] and par.info["components"] > 1
    assert par.optimal
    mono = get_backend("highs").solve(p, time_limit_s=30, seed=0)
    assert par.objective == pytest.approx(mono.objective)
    assert par.objective >= inproc.objective


def test_unknown_inner_backend():
    with pytest.raises(ValueError, match="NAME\\+split"):
        get_backend("warp+split")
