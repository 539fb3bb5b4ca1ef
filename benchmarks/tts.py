#!/usr/bin/env python3
"""The paper's solver study (Ohzeki et al. 2019, Fig. 5 and text): per problem size (binaries)
and backend, time per sample, ground-state probability P0 and TTS(0.99), on instances where
pairs of AGVs meet at intersections (:func:`benchmarks.common.crossing_instance`); and the
exact solvers' time to a proven optimum with presolve on and off.

    .venv/bin/python benchmarks/tts.py                          # full: 100 instances per size
    .venv/bin/python benchmarks/tts.py --quick --out DIR        # tiny sizes, 2 instances
    .venv/bin/python benchmarks/tts.py --sizes 60 90 --backends sa,da --instances 20

Definitions (DESIGN.md §1):
  OPT       the optimum HiGHS proves on the ILP (presolve on);
  t_sample  wall time of one ``solve`` (QUBO build, sampling, decoding) / samples returned;
            for exact solvers, the solver's own run time (model built beforehand) per solve;
  P0        share of samples whose QUBO energy equals −OPT (exact solvers: share of solves
            that reach OPT);
  TTS(0.99) t_sample · log(1 − 0.99) / log(1 − P0); ∞ when P0 = 0, t_sample when P0 = 1
            (:func:`benchmarks.annealers.tts`).
A backend "gives out" at the first size where P0 = 0 or a solve takes longer than
``--max-solve-s``; larger sizes are not run for it. ``qpu(mock)`` is dwave-system's
MockDWaveSampler: SA on the embedded problem, not QPU physics. Seeded; measures and writes
JSON; plotting is in benchmarks/figures.py.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.annealers import backends as sampler_factories  # noqa: E402
from benchmarks.common import crossing_instance, finite, machine, tts, write_json  # noqa: E402

SIZES = [9, 21, 30, 39, 51, 60, 90, 399, 900, 2000, 5000, 10000, 20000, 50000]
QUICK_SIZES = [9, 30, 60]
SAMPLERS = ["sa", "da", "da(moves=one)", "qpu(mock)", "tabu", "sqa", "hybrid"]
EXACT = ["highs", "highs(presolve off)", "highs+split", "cpsat", "cpsat(presolve off)",
         "gurobi(Presolve 0)", "gurobi(Presolve 1)", "gurobi(Presolve 2)"]
#: the paper's numbers: backend → {binaries: P0} and per-solve times (s)
PAPER = {
    "D-Wave 2000Q (qbsolv)": {"p0": {60: 0.74, 90: 0.27, 399: 0.03, 900: 0.001}},
    "Digital Annealer": {"p0": {9: 1.0, 21: 1.0, 30: 1.0, 39: 1.0, 51: 1.0, 60: 1.0, 90: 0.97,
                                399: 0.71, 900: 0.37}, "t_sample_s": "0.22-0.52"},
    "Gurobi": {"t_solve_s": {30: 0.0028, 60: 0.0035, 90: 0.0043, 400: 0.0087},
               "note": "'over 10000' binaries within T = 3 s"},
}


# -- exact solvers, built from problem.ilp() with a presolve switch --------------------------


def _highs(problem, presolve: bool, time_limit_s: float):
    import highspy

    ilp = problem.ilp()
    from scipy.sparse import vstack

    mat = vstack([ilp.a_eq, ilp.a_ub]).tocsc() if ilp.a_ub.shape[0] else ilp.a_eq.tocsc()
    m_eq, A = ilp.a_eq.shape[0], problem.num_variables
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("threads", 1)
    h.setOptionValue("time_limit", time_limit_s)
    h.setOptionValue("presolve", "on" if presolve else "off")
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = A, mat.shape[0]
    lp.col_cost_ = -ilp.c
    lp.col_lower_, lp.col_upper_ = np.zeros(A), np.ones(A)
    lp.row_lower_ = np.r_[np.ones(m_eq), np.full(mat.shape[0] - m_eq, -np.inf)]
    lp.row_upper_ = np.ones(mat.shape[0])
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_, lp.a_matrix_.index_, lp.a_matrix_.value_ = (
        mat.indptr, mat.indices, mat.data)
    lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = A, mat.shape[0]
    lp.integrality_ = [highspy.HighsVarType.kInteger] * A
    h.passModel(lp)
    t0 = time.perf_counter()
    h.run()
    dt = time.perf_counter() - t0
    ok = h.getModelStatus() == highspy.HighsModelStatus.kOptimal
    return dt, -h.getInfo().objective_function_value, ok


def _cpsat(problem, presolve: bool, time_limit_s: float, scale: int = 1000):
    from ortools.sat.python import cp_model

    m = cp_model.CpModel()
    A = problem.num_variables
    x = [m.new_bool_var(f"q{a}") for a in range(A)]
    for i in range(problem.num_agvs):
        m.add_exactly_one(x[int(problem.agv_ptr[i]): int(problem.agv_ptr[i + 1])])
    for k in range(len(problem.res_ptr) - 1):
        m.add_at_most_one([x[int(a)] for a in
                           problem.res_cand[problem.res_ptr[k]: problem.res_ptr[k + 1]]])
    w = np.round(problem.weights * scale).astype(np.int64)
    m.maximize(sum(int(w[a]) * x[a] for a in range(A) if w[a]))
    s = cp_model.CpSolver()
    s.parameters.num_workers = 1
    s.parameters.max_time_in_seconds = time_limit_s
    s.parameters.cp_model_presolve = presolve
    t0 = time.perf_counter()
    st = s.solve(m)
    dt = time.perf_counter() - t0
    return dt, s.objective_value / scale, st == cp_model.OPTIMAL


_GRB_ENV = []


def _gurobi(problem, presolve: int, time_limit_s: float):
    import gurobipy as gp

    if not _GRB_ENV:
        env = gp.Env(empty=True)
        env.setParam("OutputFlag", 0)
        env.start()
        _GRB_ENV.append(env)
    ilp = problem.ilp()
    m = gp.Model(env=_GRB_ENV[0])
    m.Params.Threads, m.Params.TimeLimit, m.Params.Presolve = 1, time_limit_s, presolve
    x = m.addMVar(problem.num_variables, vtype=gp.GRB.BINARY)
    m.addConstr(ilp.a_eq @ x == 1)
    if ilp.a_ub.shape[0]:
        m.addConstr(ilp.a_ub @ x <= 1)
    m.setObjective(ilp.c @ x, gp.GRB.MAXIMIZE)
    t0 = time.perf_counter()
    try:
        m.optimize()
    except gp.GurobiError as exc:
        if getattr(exc, "errno", None) == 10010:
            raise LicenceLimit("beyond the pip licence (2000 vars/constraints)") from None
        raise
    dt = time.perf_counter() - t0
    return dt, m.ObjVal, m.Status == gp.GRB.OPTIMAL


class LicenceLimit(Exception):
    pass


def _split(problem, time_limit_s: float):
    from agv_fleet_manager.solvers import get_backend

    b = get_backend("highs+split", workers=1)  # one process: the machine is shared
    t0 = time.perf_counter()
    r = b.solve(problem, time_limit_s=time_limit_s, seed=0)
    return time.perf_counter() - t0, r.objective, bool(r.optimal)


def exact_solver(name):
    return {
        "highs": lambda p, t: _highs(p, True, t),
        "highs(presolve off)": lambda p, t: _highs(p, False, t),
        "highs+split": _split,
        "cpsat": lambda p, t: _cpsat(p, True, t),
        "cpsat(presolve off)": lambda p, t: _cpsat(p, False, t),
        "gurobi(Presolve 0)": lambda p, t: _gurobi(p, 0, t),
        "gurobi(Presolve 1)": lambda p, t: _gurobi(p, 1, t),
        "gurobi(Presolve 2)": lambda p, t: _gurobi(p, 2, t),
    }[name]


# -- measuring ------------------------------------------------------------------------------


def n_instances(size, a):
    return a.instances if size < 399 else a.big_instances if size < 2000 else a.huge_instances


class Instances:
    """The ``k`` seeded instances of one size, built again on each pass instead of kept
    (``--stream``: 100 instances of 50 000 binaries would need ~12 GB). Same instances as
    the list; only the build time (off the clock) is paid once per backend."""

    def __init__(self, size: int, k: int):
        self.size, self.k = size, k

    def __len__(self):
        return self.k

    def __getitem__(self, j):
        if not 0 <= j < self.k:
            raise IndexError(j)
        return crossing_instance(self.size, seed=10_000 * self.size + j)[0]

    def __iter__(self):
        return (self[j] for j in range(self.k))


def measure(a, log=print):
    names = [n for n in a.backends.split(",") if n]
    factories = sampler_factories(a.max_qpu_size)
    # The default DA accepts one flip per conflict component per step and keeps the best
    # state per component, so its "sample" is assembled per component; moves="one" accepts
    # one flip for the whole QUBO per step, as the hardware does.
    factories["da(moves=one)"] = (lambda size: _da_one(), 10**9)
    gave_out: dict[str, str] = {}
    records = []
    for size in a.sizes:
        k = n_instances(size, a)
        probs = (Instances(size, k) if a.stream
                 else [crossing_instance(size, seed=10_000 * size + j)[0] for j in range(k)])
        _highs(probs[0], True, 60)  # library load off the clock
        opts = []
        for p in probs:
            _, obj, ok = _highs(p, True, 600)
            if not ok:
                raise RuntimeError(f"HiGHS did not prove optimality at {size} binaries")
            opts.append(obj)
        for name in names:
            rec = {"size": size, "backend": name, "instances": k, "kind":
                   "exact" if name in EXACT else "sampler"}
            if name in gave_out:
                rec["note"] = f"not run: gave out at a smaller size ({gave_out[name]})"
                records.append(rec)
                continue
            t0 = time.perf_counter()
            try:
                if name in EXACT:
                    rec.update(_measure_exact(name, probs, opts, a.time_limit))
                else:
                    rec.update(_measure_sampler(name, factories, probs, opts, a.time_limit))
            except LicenceLimit as exc:
                rec["note"] = str(exc)
                gave_out[name] = f"{size}: licence"
            except Exception as exc:  # report, keep benchmarking the others
                rec["note"] = f"{type(exc).__name__}: {exc}"[:120]
                gave_out[name] = f"{size}: error"
            if "p0" in rec:
                rec["tts_s"] = tts(rec["t_sample_s"], rec["p0"])
                if rec["p0"] == 0:
                    gave_out[name] = f"{size}: P0 = 0"
                elif rec["t_solve_s"] > a.max_solve_s:
                    gave_out[name] = f"{size}: {rec['t_solve_s']:.1f} s per solve"
            records.append(rec)
            log(f"  {size:5d} {name:22s} {time.perf_counter() - t0:7.1f} s "
                f"P0={rec.get('p0', '-')} {rec.get('note', '')}")
    return records


def _da_one():
    from agv_fleet_manager.solvers.da import DigitalAnnealerBackend

    return DigitalAnnealerBackend(moves="one")


def _measure_exact(name, probs, opts, time_limit):
    solve = exact_solver(name)
    if name == "highs+split":
        solve(probs[0], time_limit)  # worker start-up off the clock
    ts, hits, proven = [], 0, 0
    for p, opt in zip(probs, opts):
        dt, obj, ok = solve(p, time_limit)
        ts.append(dt)
        hits += abs(obj - opt) < 1e-6
        proven += ok
    return {"samples": len(probs), "t_sample_s": float(np.mean(ts)),
            "t_solve_s": float(np.mean(ts)), "t_solve_max_s": float(np.max(ts)),
            "p0": hits / len(probs), "proven": proven / len(probs)}


def _measure_sampler(name, factories, probs, opts, time_limit):
    factory, cap = factories[name]
    size = probs[0].num_variables
    if size > cap:
        raise RuntimeError(f"above --max-qpu-size {cap}")
    wall, n, hits, opt_hits, solves = 0.0, 0, 0, 0, 0
    for j, (p, opt) in enumerate(zip(probs, opts)):
        b = factory(size)
        b.name = name
        av = b.availability()
        if not av:
            raise RuntimeError(f"unavailable: {av.reason}")
        t0 = time.perf_counter()
        r = b.solve(p, time_limit_s=time_limit, seed=j + 1)
        wall += time.perf_counter() - t0
        e = np.asarray(r.sample_energies if r.sample_energies is not None else [r.energy])
        n += len(e)
        hits += int(np.isclose(e, -opt, atol=1e-6).sum())
        opt_hits += abs(r.objective - opt) < 1e-6
        solves += 1
    return {"samples": n, "t_sample_s": wall / n, "t_solve_s": wall / solves,
            "p0": hits / n, "opt_rate": opt_hits / solves}


# -- printing -------------------------------------------------------------------------------


def fmt_s(x):
    if x is None or (isinstance(x, float) and math.isinf(x)):
        return "inf"
    return f"{x * 1e3:.3g} ms" if x < 1 else f"{x:.3g} s"


def table(records) -> str:
    lines = ["| binaries | backend | instances | samples | t/sample | t/solve | P0 | TTS(0.99) "
             "| decoded opt | note |", "|--:|---|--:|--:|--:|--:|--:|--:|--:|---|"]
    for r in records:
        if "p0" not in r:
            lines.append(f"| {r['size']} | {r['backend']} | {r['instances']} | | | | | | | "
                         f"{r.get('note', '')} |")
            continue
        tts_v = r["tts_s"] if r["tts_s"] is not None else math.inf
        lines.append(
            f"| {r['size']} | {r['backend']} | {r['instances']} | {r['samples']} | "
            f"{fmt_s(r['t_sample_s'])} | {fmt_s(r['t_solve_s'])} | {r['p0']:.3f} | "
            f"{fmt_s(tts_v)} | {r.get('opt_rate', r.get('proven', 1.0)):.2f} | "
            f"{r.get('note', '')} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=None, help=f"default {SIZES}")
    ap.add_argument("--backends", default=",".join(SAMPLERS + EXACT))
    ap.add_argument("--instances", type=int, default=100, help="per size below 399")
    ap.add_argument("--big-instances", type=int, default=10, help="per size 399..1999")
    ap.add_argument("--huge-instances", type=int, default=3, help="per size >= 2000")
    ap.add_argument("--time-limit", type=float, default=30.0, help="per solve (s)")
    ap.add_argument("--max-solve-s", type=float, default=10.0,
                    help="a backend slower than this per solve is not run at larger sizes")
    ap.add_argument("--max-qpu-size", type=int, default=900)
    ap.add_argument("--out", type=Path, default=Path("out/results"))
    ap.add_argument("--name", default="tts", help="output file OUT/NAME.json (report.py "
                    "merges every tts*.json it finds)")
    ap.add_argument("--stream", action="store_true",
                    help="build each instance when it is used instead of keeping them all "
                    "(memory of one instance; more build time, off the clock)")
    ap.add_argument("--quick", action="store_true", help=f"sizes {QUICK_SIZES}, 2 instances")
    a = ap.parse_args(argv)
    if a.quick:
        a.instances, a.big_instances, a.huge_instances = 2, 1, 1
    a.sizes = a.sizes or (QUICK_SIZES if a.quick else SIZES)
    t0 = time.perf_counter()
    records = measure(a, log=lambda s: print(s, file=sys.stderr, flush=True))
    result = {"benchmark": "tts", "quick": a.quick, "sizes": a.sizes,
              "instances": {"below_399": a.instances, "399_1999": a.big_instances,
                            "from_2000": a.huge_instances},
              "machine": machine(),
              "command": " ".join(["benchmarks/tts.py", *(argv or sys.argv[1:])]),
              "wall_s": round(time.perf_counter() - t0, 1),
              "records": [{k: finite(v) for k, v in r.items()} for r in records],
              "paper": PAPER}
    path = write_json(a.out / f"{a.name}.json", result)
    print(table(records))
    print(f"\n{result['wall_s']:.0f} s wall; written {path}")
    return result


if __name__ == "__main__":
    main()
