"""Decomposition into conflict components: as good as the monolithic optimum for exact
backends, in-process and across worker processes."""

from __future__ import annotations

import numpy as np
import pytest

from agv_fleet_manager.core import PlanValidator, build_problem
from agv_fleet_manager.solvers import get_backend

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
    from agv_fleet_manager.core.warehouse import warehouse_plant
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
    be = get_backend("highs+split", workers=2, parallel_min_variables=0)
    try:
        par = be.solve(p, time_limit_s=10, seed=0)
    finally:
        be.close()
    assert par.info["parallel"] and par.info["solved"] > 1
    assert par.optimal
    mono = get_backend("highs").solve(p, time_limit_s=30, seed=0)
    assert par.objective == pytest.approx(mono.objective)
    assert par.objective >= inproc.objective


def test_unknown_inner_backend():
    with pytest.raises(ValueError, match="NAME\\+split"):
        get_backend("warp+split")
