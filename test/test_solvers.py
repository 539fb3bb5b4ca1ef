"""One conformance suite for every registered backend (skipping unavailable ones)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agv_fleet_manager.core import PlanValidator, build_problem
from agv_fleet_manager.solvers import (
    BackendLicenceError,
    ProblemTooLargeError,
    availability,
    backend_names,
    get_backend,
)

from .conftest import random_instance

EXACT = {"highs", "cpsat", "gurobi", "exact"}


def _instances(n=6, agvs=4):
    out = []
    for seed in range(40):
        inst = random_instance(seed, n_agvs=agvs, cols=3, rows=3)
        if inst is not None:
            out.append(inst)
        if len(out) == n:
            break
    return out


INSTANCES = _instances()


# Offline stand-ins run the same suite: the QPU backend on dwave-system's MockDWaveSampler.
VARIANTS = {"qpu-mock-pegasus": ("qpu", {"mock": True, "topology": "pegasus"})}


@pytest.fixture(scope="module", params=backend_names() + sorted(VARIANTS))
def backend(request):
    name, options = VARIANTS.get(request.param, (request.param, {}))
    be = get_backend(name, **options)
    av = be.availability()
    if not av:
        pytest.skip(f"{request.param}: {av.reason}")
    return be


def test_backend_names_with_split_forms():
    base = backend_names()
    both = backend_names(split=True)
    assert both == base + [f"{n}+split" for n in base]
    for name in both:  # each one a name that get_backend builds
        assert get_backend(name).name == name


@pytest.mark.parametrize("k", range(len(INSTANCES)))
def test_backend_conformance(backend, k):
    cells, snap, cfg = INSTANCES[k]
    p = build_problem(cells, snap, cfg)
    ref = get_backend("highs").solve(p, time_limit_s=10, seed=0)
    assert ref.optimal
    if backend.name == "exact" and np.bincount(p.components[p.cand_agv]).max() > 20:
        with pytest.raises(ProblemTooLargeError):
            backend.solve(p, time_limit_s=2.0, seed=1)
        return
    res = backend.solve(p, time_limit_s=2.0, seed=1)
    assert res.backend == backend.name
    assert res.feasible and p.is_feasible(res.choice)
    val = PlanValidator(cells, cfg.safety_distance_m, cfg.speed_mps, cfg.dt_s)
    verdict = val.validate(snap, p.trajectories(res.choice))
    assert verdict.ok, verdict.summary()
    assert res.objective <= ref.objective + 1e-9  # nobody beats the proven optimum
    if backend.name in EXACT:
        assert res.objective == pytest.approx(ref.objective)
    assert res.energy == pytest.approx(-res.objective)
    assert {"solve", "total"} <= set(res.timing_s)
    if res.sample_energies is not None:
        assert len(res.sample_energies) == len(res.sample_feasible) > 0
        assert res.sample_energies.min() >= -ref.objective - 1e-9


def test_seed_reproducible(backend):
    cells, snap, cfg = INSTANCES[0]
    p = build_problem(cells, snap, cfg)
    a = backend.solve(p, time_limit_s=2.0, seed=7)
    b = backend.solve(p, time_limit_s=2.0, seed=7)
    assert np.array_equal(a.choice, b.choice)


def test_bad_arguments(backend):
    cells, snap, cfg = INSTANCES[0]
    p = build_problem(cells, snap, cfg)
    with pytest.raises(ValueError, match="seed"):
        backend.solve(p, time_limit_s=1.0, seed=-3)
    with pytest.raises(ValueError, match="time_limit_s"):
        backend.solve(p, time_limit_s=0, seed=0)


def test_unknown_backend_lists_known():
    with pytest.raises(ValueError, match="known: .*highs.*sa"):
        get_backend("quantum-magic")


def test_sa_rejects_bad_options():
    with pytest.raises(ValueError, match="num_reads"):
        get_backend("sa", num_reads=0)
    with pytest.raises(TypeError):
        get_backend("highs", bogus=1)


def test_exact_refuses_big_components(paper_cells, config):
    from agv_fleet_manager.core import AgvSnapshot, FleetSnapshot, RouteDatabase

    loop = RouteDatabase(paper_cells).loop("circumference")
    # a queue of 5 AGVs 3 cells apart: one component of 30 variables
    snap = FleetSnapshot(tuple(AgvSnapshot(f"q{i}", loop[3 * i:3 * i + 20]) for i in range(5)))
    p = build_problem(paper_cells, snap, config)
    with pytest.raises(ProblemTooLargeError, match="at most 20"):
        get_backend("exact").solve(p, time_limit_s=1, seed=0)


def test_gurobi_size_limit_is_a_typed_error():
    if not availability("gurobi"):
        pytest.skip(availability("gurobi").reason)
    from .test_optimising import big_problem

    p = big_problem(n_agvs=400)
    assert p.num_variables > 2000
    gb = get_backend("gurobi")
    try:
        gb.solve(p, time_limit_s=5, seed=0)
    except BackendLicenceError as exc:
        assert "size-limited licence" in str(exc)
    else:
        pytest.skip("this Gurobi licence is not size-limited")


DATA = Path(__file__).parent / "data"


def test_saved_problem_round_trip(tmp_path):
    from agv_fleet_manager.core.problem import RouteProblem

    problem = build_problem(*INSTANCES[0])
    problem.save(tmp_path / "p.npz")
    back = RouteProblem.load(tmp_path / "p.npz")
    for k in RouteProblem._SAVED:
        np.testing.assert_array_equal(getattr(back, k), getattr(problem, k))
    np.testing.assert_array_equal(back.components, problem.components)
    a = get_backend("highs").solve(problem, time_limit_s=5.0, seed=0)
    b = get_backend("highs").solve(back, time_limit_s=5.0, seed=0)
    assert a.objective == pytest.approx(b.objective)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a saved route problem"):
        RouteProblem.load(tmp_path / "other.npz")


@pytest.mark.parametrize("name", ["highs", "cpsat", "highs+split", "greedy"])
def test_stale_warm_start_problem(name):
    """A cycle of the MovingAI warehouse run (detours on) on which HiGHS 1.16 reports the
    optimum but returns the everyone-holds warm start: the backend must return a plan with
    the optimum's objective. CP-SAT is the independent check of the optimum."""
    from agv_fleet_manager.core.problem import RouteProblem

    for needed in ("cpsat", name):
        av = availability(needed)
        if not av.available:
            pytest.skip(f"{needed}: {av.reason}")
    p = RouteProblem.load(DATA / "highs_stale_warm_start.npz")
    ref = get_backend("cpsat").solve(p, time_limit_s=10.0, seed=0)
    assert ref.optimal and ref.objective > 1.0  # holding (objective 0) is not optimal
    r = get_backend(name).solve(p, time_limit_s=10.0, seed=0)
    assert r.feasible and p.is_feasible(r.choice)
    if name != "greedy":
        assert r.objective == pytest.approx(ref.objective, abs=1e-6)
    else:
        assert r.objective <= ref.objective + 1e-9


def test_highs_retries_without_warm_start_when_vector_is_stale(monkeypatch):
    """Whatever HiGHS version: if the returned vector does not have the objective HiGHS
    reports, the backend solves again without the warm start."""
    from agv_fleet_manager.core.problem import RouteProblem
    from agv_fleet_manager.solvers.ilp import HighsBackend

    p = RouteProblem.load(DATA / "highs_stale_warm_start.npz")
    real = HighsBackend._run
    calls = []

    def fake(h, lp, problem, warm):
        x = real(h, lp, problem, warm)
        calls.append(warm)
        if warm:  # what HiGHS 1.16 did: the optimum reported, the warm start returned
            x = np.zeros(problem.num_variables)
            x[problem.hold_choice()] = 1
        return x

    monkeypatch.setattr(HighsBackend, "_run", staticmethod(fake))
    r = get_backend("highs").solve(p, time_limit_s=10.0, seed=0)
    assert calls == [True, False]
    assert r.info["stale_warm_start"] and r.objective > 1.0
