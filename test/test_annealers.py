"""Annealing and quantum backends (issue 5): da, tabu, sqa, qpu (mock QPU), hybrid.

Every backend is checked against independent references: HiGHS proves the ILP optimum, dimod's
ExactSolver (``exact``) enumerates tiny instances, and the plant validator re-checks each plan.
Backends are built from their classes here, so the tests do not depend on registry entries.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from agv_fleet_manager.core import (
    CellGraph,
    FleetSnapshot,
    PlanningConfig,
    PlanValidator,
    build_problem,
)
from agv_fleet_manager.sim.instances import loop_snapshot, ring_grid_plant
from agv_fleet_manager.solvers.base import BackendUnavailable, ProblemTooLargeError
from agv_fleet_manager.solvers.exact import ExactBackend
from agv_fleet_manager.solvers.ilp import HighsBackend

from .conftest import random_instance

# -- instances ------------------------------------------------------------------------------






CFG = PlanningConfig()


def _paper_cases():
    from agv_fleet_manager.core import load_plant

    from .conftest import PAPER

    cells = CellGraph(load_plant(PAPER), CFG.cell_length_m)
    cases = [(cells, loop_snapshot(cells, CFG, n, seed), CFG)
             for n, seed in ((6, 1), (8, 2), (10, 3), (10, 4))]
    cases.append((cells, loop_snapshot(cells, CFG, 9, 5, n_inactive=2), CFG))
    grid = [random_instance(s, n_agvs=4) for s in range(8)]
    cases += [g for g in grid if g is not None][:2]
    return cases


SMALL = _paper_cases()


def _tiny_cases():
    from agv_fleet_manager.core import load_plant

    from .conftest import PAPER

    cells = CellGraph(load_plant(PAPER), CFG.cell_length_m)
    out = []
    for seed in range(11, 60):
        snap = loop_snapshot(cells, CFG, 3 + seed % 2, seed, follow=0.9)
        p = build_problem(cells, snap, CFG)
        # conflicting AGVs, but components small enough for ExactSolver (2^16 states)
        sizes = np.bincount(p.components[p.cand_agv])
        if len(p.conflicts) and sizes.max() <= 16:
            out.append((cells, snap, CFG))
        if len(out) == 3:
            break
    assert len(out) == 3, "too few tiny instances with conflicts"
    return out


TINY = _tiny_cases()

_REF: dict[int, float] = {}


def optimum(problem) -> float:
    """The proven ILP optimum (HiGHS), cached per snapshot (snapshots live in SMALL/TINY)."""
    key = id(problem.snapshot)
    if key not in _REF:
        h = HighsBackend()
        h.name = "highs"
        ref = h.solve(problem, time_limit_s=30, seed=0)
        assert ref.optimal, "HiGHS did not prove optimality"
        _REF[key] = ref.objective
    return _REF[key]


_EXACT: dict[int, float] = {}


def exact_optimum(problem) -> float:
    """The QUBO ground state by enumeration (dimod ExactSolver per component), cached."""
    key = id(problem.snapshot)
    if key not in _EXACT:
        ex = ExactBackend()
        ex.name = "exact"
        _EXACT[key] = ex.solve(problem, time_limit_s=30, seed=0).objective
    return _EXACT[key]


# -- backends -------------------------------------------------------------------------------


def _mock(topology, shape):
    from dwave.system.testing import MockDWaveSampler

    return MockDWaveSampler(topology_type=topology, topology_shape=shape)


def make(kind: str):
    """A fresh backend by test name; ``None`` options stand for the class defaults."""
    if kind == "da":
        from agv_fleet_manager.solvers.da import DigitalAnnealerBackend as C
        b = C()
    elif kind == "da_anneal_one":
        from agv_fleet_manager.solvers.da import DigitalAnnealerBackend as C
        b = C(mode="anneal", moves="one", num_replicas=32, num_steps=600)
    elif kind == "tabu":
        from agv_fleet_manager.solvers.tabu import TabuBackend as C
        b = C()
    elif kind == "sqa":
        from agv_fleet_manager.solvers.sqa import SqaBackend as C
        b = C()
    elif kind == "hybrid":
        from agv_fleet_manager.solvers.hybrid import HybridBackend as C
        b = C(subproblem_size=18)  # smaller than the problems: decomposition really happens
    elif kind == "hybrid_qpu":
        from agv_fleet_manager.solvers.hybrid import HybridBackend as C
        b = C(subproblem_size=18, subsampler="qpu",
              qpu_options={"mock": True, "topology": "pegasus", "topology_shape": [4]})
    elif kind == "qpu_pegasus":
        from agv_fleet_manager.solvers.qpu import QpuBackend as C
        b = C(num_reads=30, sampler=_mock("pegasus", [6]))  # the stock mock (steepest descent)
    elif kind == "qpu_pegasus_sa":
        from agv_fleet_manager.solvers.qpu import QpuBackend as C
        b = C(num_reads=30, mock=True, topology="pegasus", topology_shape=[6])
    elif kind == "qpu_chimera":
        from agv_fleet_manager.solvers.qpu import QpuBackend as C
        b = C(num_reads=30, mock=True, topology="chimera", topology_shape=[4, 4, 4])
    else:
        raise ValueError(kind)
    b.name = kind.split("_")[0]
    return b


def available(kind: str):
    try:
        b = make(kind)
    except ImportError as exc:  # the stock mock needs dwave-system itself
        pytest.skip(f"{kind}: {exc}")
    av = b.availability()
    if not av:
        pytest.skip(f"{kind}: {av.reason}")
    return b


SMALL_KINDS = ["da", "da_anneal_one", "tabu", "sqa", "hybrid", "hybrid_qpu", "qpu_pegasus",
               "qpu_pegasus_sa"]
#: backends that must reach the proven optimum on the small instances (seeded). Not hybrid:
#: SA on subproblems with the rest fixed misses by one cell on some of them. Not tabu: under
#: the plane rule (issue 14) it misses by two cells on one of them (SMALL[4], every seed 0-7
#: but one), holding two AGVs that the optimum advances by one cell.
REACH_OPTIMUM = {"da", "sqa"}


def check_result(res, problem, snap, cells, cfg, opt):
    assert res.feasible and problem.is_feasible(res.choice)
    verdict = PlanValidator(cells, cfg.safety_distance_m, cfg.speed_mps, cfg.dt_s).validate(
        snap, problem.trajectories(res.choice))
    assert verdict.ok, verdict.summary()
    assert res.objective <= opt + 1e-9  # never better than the proven optimum
    assert res.energy == pytest.approx(-res.objective)
    # No sample, feasible or not, has a QUBO energy below the ground state −OPT.
    assert res.sample_energies.min() >= -opt - 1e-9


# -- conformance ----------------------------------------------------------------------------


@pytest.mark.parametrize("k", range(len(SMALL)))
@pytest.mark.parametrize("kind", SMALL_KINDS)
def test_small_against_optimum(kind, k):
    backend = available(kind)
    cells, snap, cfg = SMALL[k]
    p = build_problem(cells, snap, cfg)
    opt = optimum(p)
    res = backend.solve(p, time_limit_s=10, seed=1)
    check_result(res, p, snap, cells, cfg, opt)
    if kind in REACH_OPTIMUM:
        assert res.objective == pytest.approx(opt)


@pytest.mark.parametrize("k", range(len(TINY)))
@pytest.mark.parametrize("kind", ["da", "tabu", "sqa", "hybrid", "qpu_pegasus_sa",
                                  "qpu_chimera"])
def test_tiny_against_exact_solver(kind, k):
    backend = available(kind)
    cells, snap, cfg = TINY[k]
    p = build_problem(cells, snap, cfg)
    exact = exact_optimum(p)
    assert exact == pytest.approx(optimum(p))  # two independent references agree
    res = backend.solve(p, time_limit_s=10, seed=2)
    check_result(res, p, snap, cells, cfg, exact)
    if kind in REACH_OPTIMUM:
        assert res.objective == pytest.approx(exact)


@pytest.mark.parametrize("kind", ["da", "da_anneal_one", "tabu", "sqa", "hybrid",
                                  "hybrid_qpu", "qpu_pegasus_sa", "qpu_chimera"])
def test_same_seed_same_result(kind):
    cells, snap, cfg = TINY[1] if kind == "qpu_chimera" else SMALL[2]
    p = build_problem(cells, snap, cfg)
    a = available(kind).solve(p, time_limit_s=20, seed=5)
    b = available(kind).solve(p, time_limit_s=20, seed=5)  # a fresh backend, same seed
    assert np.array_equal(a.choice, b.choice)
    assert np.array_equal(a.sample_energies, b.sample_energies)


def test_different_seeds_differ():
    """The seed reaches the random draws (otherwise the test above proves nothing): short
    runs, so that samples are not all the same ground state."""
    from agv_fleet_manager.solvers.da import DigitalAnnealerBackend
    from agv_fleet_manager.solvers.qpu import QpuBackend
    from agv_fleet_manager.solvers.sqa import SqaBackend

    cells, snap, cfg = SMALL[3]
    p = build_problem(cells, snap, cfg)
    short = {
        "da": lambda: DigitalAnnealerBackend(mode="anneal", num_steps=5, num_replicas=8),
        "sqa": lambda: SqaBackend(num_reads=4, num_sweeps=5),
        "qpu": lambda: QpuBackend(num_reads=8, mock=True, mock_sweeps=2),
    }
    for kind, ctor in short.items():
        available({"da": "da", "sqa": "sqa", "qpu": "qpu_pegasus_sa"}[kind])
        runs = []
        for s in (1, 2, 3):
            b = ctor()
            b.name = kind
            runs.append(tuple(b.solve(p, time_limit_s=20, seed=s).sample_energies))
        assert len(set(runs)) > 1, f"{kind}: three seeds gave identical samples"


# -- time limits ----------------------------------------------------------------------------


def _big_problem(n_agvs=150, seed=0):
    cells = CellGraph(ring_grid_plant(9, 7), CFG.cell_length_m)
    snap = loop_snapshot(cells, CFG, n_agvs, seed)
    return cells, snap, build_problem(cells, snap, CFG)


BIG = _big_problem()


@pytest.mark.parametrize("kind,options", [
    ("da", {"num_steps": 10**6}),
    ("tabu", {"num_reads": 10**4, "num_restarts": 10**6, "reads_per_call": 1}),
    ("sqa", {"num_reads": 10**4, "num_sweeps": 200}),
    ("hybrid", {"convergence": 10**6}),
])
def test_time_limit_stops_early(kind, options):
    available(kind)
    mod = {"da": "da", "tabu": "tabu", "sqa": "sqa", "hybrid": "hybrid"}[kind]
    cls = {"da": "DigitalAnnealerBackend", "tabu": "TabuBackend", "sqa": "SqaBackend",
           "hybrid": "HybridBackend"}[kind]
    import importlib

    backend = getattr(importlib.import_module(f"agv_fleet_manager.solvers.{mod}"), cls)(**options)
    backend.name = kind
    cells, snap, p = BIG
    t0 = time.perf_counter()
    res = backend.solve(p, time_limit_s=0.5, seed=0)
    elapsed = time.perf_counter() - t0
    assert res.info["stopped_by_time"]
    assert elapsed < 0.5 + 2.0  # building the QUBO and decoding come on top of the limit
    assert res.feasible


def test_qpu_time_limit_stops_reads():
    from agv_fleet_manager.solvers.qpu import QpuBackend

    b = QpuBackend(num_reads=10**4, reads_per_call=5, mock=True, topology="pegasus",
                   topology_shape=[6])
    b.name = "qpu"
    cells, snap, cfg = SMALL[2]
    p = build_problem(cells, snap, cfg)
    res = b.solve(p, time_limit_s=0.5, seed=0)
    assert res.info["stopped_by_time"] and 0 < res.info["num_reads"] < 10**4
    check_result(res, p, snap, cells, cfg, optimum(p))


# -- da at scale ----------------------------------------------------------------------------


def test_da_reaches_optimum_at_900_binaries():
    """The issue's target size: 150 AGVs, 900 binaries; every sample optimal here."""
    from agv_fleet_manager.solvers.da import DigitalAnnealerBackend

    cells, snap, p = BIG
    assert p.num_variables == 900
    opt = optimum(p)
    da = DigitalAnnealerBackend()
    da.name = "da"
    res = da.solve(p, time_limit_s=30, seed=0)
    check_result(res, p, snap, cells, CFG, opt)
    assert res.objective == pytest.approx(opt)
    p0 = float(np.mean(np.isclose(res.sample_energies, -opt)))
    assert p0 >= 0.9, f"ground-state probability {p0}"


def test_da_samples_stay_one_hot_and_start_from_holding():
    from agv_fleet_manager.solvers.da import DigitalAnnealerBackend

    cells, snap, cfg = SMALL[3]
    p = build_problem(cells, snap, cfg)
    da = DigitalAnnealerBackend(num_steps=1, num_replicas=8, mode="anneal",
                                beta_range=(1e-3, 1e-3))
    X, info = da.sample(p, time_limit_s=5, seed=0)
    counts = np.add.reduceat(X, p.agv_ptr[:-1], axis=1)
    assert (counts == 1).all()
    # After one step each conflict component has moved at most one AGV away from holding.
    moved = X[:, p.hold_choice()] == 0
    per_comp = np.stack([np.bincount(p.components[m], minlength=p.components.max() + 1)
                         for m in moved])
    assert per_comp.max() <= 1 and moved.any()


def test_da_rejects_bad_options():
    from agv_fleet_manager.solvers.da import DigitalAnnealerBackend

    for kw in ({"num_replicas": 0}, {"mode": "qa"}, {"moves": "two"},
               {"beta_range": (2.0, 1.0)}, {"dtype": "int8"}):
        with pytest.raises(ValueError):
            DigitalAnnealerBackend(**kw)


# -- qpu: embedding, scaling, chains, tokens -----------------------------------------------


def test_qpu_reports_embedding_scale_and_chains():
    b = available("qpu_pegasus_sa")
    cells, snap, cfg = SMALL[2]
    p = build_problem(cells, snap, cfg)
    info = b.solve(p, time_limit_s=10, seed=0).info
    assert info["num_qubits"] >= p.num_variables and info["max_chain_length"] >= 2
    assert info["chain_strength"] > 0
    assert 0 <= info["chain_break_rate"] <= 1
    # Rescaled into the QPU's ranges: chain couplers carry −chain_strength·scale.
    lo, hi = info["j_range"]
    assert 0 < info["scale"] and info["chain_strength"] * info["scale"] <= -lo + 1e-9


def test_qpu_embedding_cached_while_graph_unchanged():
    b = available("qpu_pegasus_sa")
    cells, snap, cfg = SMALL[2]
    p1 = build_problem(cells, snap, cfg)
    r1 = b.solve(p1, time_limit_s=10, seed=0)
    assert not r1.info["embedding_cache_hit"] and r1.info["embeddings_computed"] == 1
    p2 = build_problem(cells, snap, cfg)  # next cycle, same conflict graph
    r2 = b.solve(p2, time_limit_s=10, seed=1)
    assert r2.info["embedding_cache_hit"] and r2.info["embeddings_computed"] == 1
    assert r2.info["embedding_s"] < r1.info["embedding_s"]
    other = SMALL[3]
    r3 = b.solve(build_problem(*other), time_limit_s=10, seed=0)  # another graph
    assert not r3.info["embedding_cache_hit"] and r3.info["embeddings_computed"] == 2


def test_qpu_graph_signature_tracks_interactions():
    pytest.importorskip("dimod")
    from agv_fleet_manager.solvers.qpu import graph_signature

    cells, snap, cfg = SMALL[2]
    a = graph_signature(build_problem(cells, snap, cfg).bqm())
    assert a == graph_signature(build_problem(cells, snap, cfg).bqm())
    fewer = FleetSnapshot(snap.agvs[:-1])
    assert a != graph_signature(build_problem(cells, fewer, cfg).bqm())


def test_qpu_too_large_is_a_typed_error():
    available("qpu_chimera")
    from agv_fleet_manager.solvers.qpu import QpuBackend

    b = QpuBackend(mock=True, topology="chimera", topology_shape=[2, 2, 4],
                   embedding_timeout_s=1.0, embedding_tries=2)
    b.name = "qpu"
    cells, snap, cfg = SMALL[3]
    with pytest.raises(ProblemTooLargeError, match="hybrid"):
        b.solve(build_problem(cells, snap, cfg), time_limit_s=5, seed=0)


def test_qpu_without_token_is_unavailable(monkeypatch, tmp_path):
    pytest.importorskip("dwave.system")
    from agv_fleet_manager.solvers.qpu import QpuBackend

    empty = tmp_path / "dwave.conf"
    empty.write_text("")
    monkeypatch.delenv("DWAVE_API_TOKEN", raising=False)
    monkeypatch.setenv("DWAVE_CONFIG_FILE", str(empty))
    b = QpuBackend()
    b.name = "qpu"
    av = b.availability()
    assert not av and av.reason.startswith("no API token")
    cells, snap, cfg = SMALL[0]
    with pytest.raises(BackendUnavailable, match="no API token") as exc:
        b.solve(build_problem(cells, snap, cfg), time_limit_s=5, seed=0)
    assert not isinstance(exc.value, ValueError)


def test_real_qpu_if_configured():
    pytest.importorskip("dwave.system")
    from agv_fleet_manager.solvers.qpu import QpuBackend, configured_token

    if configured_token() is None:
        pytest.skip("qpu: no API token configured (DWAVE_API_TOKEN or 'dwave config create')")
    b = QpuBackend(num_reads=50)
    b.name = "qpu"
    cells, snap, cfg = SMALL[0]
    p = build_problem(cells, snap, cfg)
    res = b.solve(p, time_limit_s=60, seed=0)
    check_result(res, p, snap, cells, cfg, optimum(p))
    assert not res.info["mock"] and res.info["qpu_access_time_us"] > 0


def test_qpu_rejects_bad_options():
    from agv_fleet_manager.solvers.qpu import QpuBackend

    for kw in ({"num_reads": 0}, {"annealing_time_us": -1.0}, {"topology": "torus"},
               {"mock": True, "sampler": object()}):
        with pytest.raises(ValueError):
            QpuBackend(**kw)
