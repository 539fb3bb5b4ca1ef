"""Property tests on random small plants and fleets (hypothesis)."""

from __future__ import annotations

import dimod
import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from agv_fleet_manager.core import PlanValidator, build_problem
from agv_fleet_manager.solvers import availability, backend_names, get_backend

from .conftest import random_instance

BACKENDS = [b for b in backend_names() if b != "neal" and availability(b)]
SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def _instance(seed, n_agvs, size):
    inst = random_instance(seed, n_agvs=n_agvs, cols=size, rows=size)
    assume(inst is not None)
    return inst


@SETTINGS
@given(seed=st.integers(0, 10_000), n_agvs=st.integers(1, 5), size=st.integers(2, 4))
def test_every_backend_plan_passes_the_validator(seed, n_agvs, size):
    cells, snap, cfg = _instance(seed, n_agvs, size)
    p = build_problem(cells, snap, cfg)
    val = PlanValidator(cells, cfg.safety_distance_m, cfg.speed_mps, cfg.dt_s)
    opt = get_backend("highs").solve(p, time_limit_s=10, seed=0).objective
    for name in BACKENDS:
        be = get_backend(name)
        if name == "exact" and np.bincount(p.components[p.cand_agv]).max() > 20:
            continue
        res = be.solve(p, time_limit_s=2, seed=seed)
        assert res.feasible, name
        v = val.validate(snap, p.trajectories(res.choice))
        assert v.ok, f"{name}: {v.summary()}"
        assert res.objective <= opt + 1e-9, name  # no annealer beats the exact optimum


@SETTINGS
@given(seed=st.integers(0, 10_000), n_agvs=st.integers(1, 3))
def test_qubo_ground_state_is_the_ilp_optimum(seed, n_agvs):
    cells, snap, cfg = _instance(seed, n_agvs, 3)
    p = build_problem(cells, snap, cfg)
    assume(p.num_variables <= 16)
    ground = dimod.ExactSolver().sample(p.bqm()).first
    x = np.array([ground.sample[a] for a in range(p.num_variables)])
    choice = p.choice_from_vector(x)
    assert choice is not None and p.is_feasible(choice)
    opt = get_backend("highs").solve(p, time_limit_s=10, seed=0)
    assert ground.energy == -opt.objective
    assert p.objective(choice) == opt.objective


@SETTINGS
@given(seed=st.integers(0, 10_000), n_agvs=st.integers(2, 5))
def test_hold_is_always_feasible_and_valid(seed, n_agvs):
    cells, snap, cfg = _instance(seed, n_agvs, 3)
    p = build_problem(cells, snap, cfg)
    hold = p.hold_choice()
    assert p.is_feasible(hold)
    val = PlanValidator(cells, cfg.safety_distance_m, cfg.speed_mps, cfg.dt_s)
    assert val.validate(snap, p.trajectories(hold)).ok
