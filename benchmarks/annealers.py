#!/usr/bin/env python3
"""Annealer benchmark (issue 5): time per sample, ground-state probability P0 and TTS(0.99)
per backend and problem size, against the optimum that HiGHS proves.

    .venv/bin/python benchmarks/annealers.py                 # sizes 60 90 399 900
    .venv/bin/python benchmarks/annealers.py --sizes 60 900 --instances 2 --seeds 2
    .venv/bin/python benchmarks/annealers.py --json out/annealers.json

Definitions (Ohzeki et al. 2019, DESIGN.md §1):
  t_sample  wall time of the backend's ``solve`` (QUBO build, sampling, decoding; embedding
            included on the first solve of an instance) divided by the samples it returned;
  P0        fraction of samples whose QUBO energy equals −OPT (OPT proven by HiGHS);
  TTS(0.99) t_sample · log(1 − 0.99) / log(1 − P0), at least t_sample (one sample is the
            least one can draw); infinite when P0 = 0;
  opt       fraction of solves whose decoded answer (best feasible sample per component,
            DESIGN.md §2) reached OPT.
For ``qpu`` the QPU is dwave-system's MockDWaveSampler with simulated annealing standing in
for the anneal: its P0 and times describe SA on the embedded problem, not QPU physics; its
qubits, longest chain and chain-break rate describe the embedding, which is real.

Instances: the paper's plant (60 binaries: 10 AGVs; 90: 15 AGVs) and grids of one-way loops
(399: 66 active + 3 inactive AGVs; 900: 150 AGVs), AGVs placed at random on the loops, half of
them queued 3-6 cells behind another, all separated at t = 0. Seeded; no result is asserted.
The instance code mirrors test/test_annealers.py.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agv_fleet_manager.core import (  # noqa: E402
    CellGraph,
    PlanningConfig,
    build_problem,
    load_plant,
)

# -- instances ------------------------------------------------------------------------------
from agv_fleet_manager.sim.instances import loop_snapshot, ring_grid_plant  # noqa: E402

#: binaries → (plant, active + inactive AGVs, inactive AGVs)
SIZES = {60: ("paper", 10, 0), 90: ("paper", 15, 0), 399: ((6, 5), 69, 3),
         900: ((9, 7), 150, 0)}


def instances(size: int, count: int, config: PlanningConfig):
    plant_spec, n, inactive = SIZES[size]
    plant = (load_plant(ROOT / "config/plants/paper_plant.yaml") if plant_spec == "paper"
             else ring_grid_plant(*plant_spec))
    cells = CellGraph(plant, config.cell_length_m)
    out = []
    for k in range(count):
        snap = loop_snapshot(cells, config, n, seed=1000 * size + k, n_inactive=inactive)
        p = build_problem(cells, snap, config)
        if p.num_variables != size:
            raise RuntimeError(f"instance has {p.num_variables} binaries, wanted {size}")
        out.append(p)
    return out


# -- backends -------------------------------------------------------------------------------


def backends(max_qpu_size: int):
    """name → (factory, largest size to run)."""
    from agv_fleet_manager.solvers.da import DigitalAnnealerBackend
    from agv_fleet_manager.solvers.hybrid import HybridBackend
    from agv_fleet_manager.solvers.qpu import QpuBackend
    from agv_fleet_manager.solvers.sa import SimulatedAnnealingBackend
    from agv_fleet_manager.solvers.sqa import SqaBackend
    from agv_fleet_manager.solvers.tabu import TabuBackend

    return {
        "da": (lambda size: DigitalAnnealerBackend(), 10**9),
        "da-anneal": (lambda size: DigitalAnnealerBackend(mode="anneal", num_replicas=64,
                                                          num_steps=1000), 10**9),
        "sa": (lambda size: SimulatedAnnealingBackend(num_reads=32, num_sweeps=1000,
                                                      batch=32), 10**9),
        "tabu": (lambda size: TabuBackend(), 10**9),
        "sqa": (lambda size: SqaBackend(), 10**9),
        "qpu(mock)": (lambda size: QpuBackend(
            num_reads=100, mock=True, topology="pegasus",
            topology_shape=[6] if size <= 90 else [16]), max_qpu_size),
        "hybrid": (lambda size: HybridBackend(), 10**9),
    }


# -- measuring ------------------------------------------------------------------------------


def tts(t_sample: float, p0: float, p: float = 0.99) -> float:
    if p0 <= 0:
        return math.inf
    if p0 >= 1:
        return t_sample
    return t_sample * max(1.0, math.log(1 - p) / math.log(1 - p0))


def measure(sizes, n_instances, seeds, names, time_limit_s, max_qpu_size, log=print):
    from agv_fleet_manager.solvers.ilp import HighsBackend

    config = PlanningConfig()
    table = backends(max_qpu_size)
    records = []
    for size in sizes:
        probs = instances(size, n_instances, config)
        opts, t_highs = [], []
        warm = HighsBackend()
        warm.name = "highs"
        warm.solve(probs[0], time_limit_s=60, seed=0)  # creation and banner off the clock
        for p in probs:
            h = HighsBackend()
            h.name = "highs"
            t0 = time.perf_counter()
            ref = h.solve(p, time_limit_s=60, seed=0)
            t_highs.append(time.perf_counter() - t0)
            if not ref.optimal:
                raise RuntimeError(f"HiGHS did not prove optimality at {size} binaries")
            opts.append(ref.objective)
        records.append({"size": size, "backend": "highs", "samples": len(probs),
                        "t_sample_s": float(np.mean(t_highs)), "p0": 1.0,
                        "tts_s": float(np.mean(t_highs)), "opt_rate": 1.0})
        for name in names:
            factory, cap = table[name]
            if size > cap:
                continue
            wall, n_samples, hits, solved, opt_hits = 0.0, 0, 0, 0, 0
            qubits, chains, breaks, note = [], [], [], ""
            for p, opt in zip(probs, opts):
                backend = factory(size)
                backend.name = name
                av = backend.availability()
                if not av:
                    note = av.reason
                    break
                for seed in seeds:
                    t0 = time.perf_counter()
                    try:
                        res = backend.solve(p, time_limit_s=time_limit_s, seed=seed)
                    except Exception as exc:  # report, keep benchmarking the others
                        note = f"{type(exc).__name__}: {exc}"[:60]
                        break
                    wall += time.perf_counter() - t0
                    e = res.sample_energies
                    n_samples += len(e)
                    hits += int(np.isclose(e, -opt, atol=1e-6).sum())
                    solved += 1
                    opt_hits += int(abs(res.objective - opt) < 1e-6)
                    if "num_qubits" in res.info:
                        qubits.append(res.info["num_qubits"])
                        chains.append(res.info["max_chain_length"])
                        breaks.append(res.info["chain_break_rate"])
                if note:
                    break
            rec = {"size": size, "backend": name, "samples": n_samples, "note": note}
            if n_samples:
                t_s = wall / n_samples
                p0 = hits / n_samples
                rec.update(t_sample_s=t_s, p0=p0, tts_s=tts(t_s, p0), opt_rate=opt_hits / solved)
            if qubits:
                rec.update(qubits=int(np.max(qubits)), max_chain=int(np.max(chains)),
                           chain_break_rate=float(np.mean(breaks)))
            records.append(rec)
            log(f"  {size:4d} {name:10s} done ({n_samples} samples) {note}")
    return records


# -- printing -------------------------------------------------------------------------------


def print_table(records, out=sys.stdout):
    head = (f"{'bin':>4} {'backend':10} {'samples':>7} {'t/sample':>10} {'P0':>6} "
            f"{'TTS(0.99)':>10} {'opt':>5} {'qubits':>6} {'chain':>5} {'breaks':>7}  note")
    print(head, file=out)
    print("-" * len(head), file=out)

    def ms(x):
        return "inf" if x is None or math.isinf(x) else f"{1000 * x:.1f} ms"

    for r in records:
        if "p0" not in r:
            print(f"{r['size']:>4} {r['backend']:10} {'-':>7} {'-':>10} {'-':>6} {'-':>10} "
                  f"{'-':>5} {'':>6} {'':>5} {'':>7}  {r.get('note', '')}", file=out)
            continue
        q = (f"{r['qubits']:>6} {r['max_chain']:>5} {r['chain_break_rate']:>7.4f}"
             if "qubits" in r else f"{'':>6} {'':>5} {'':>7}")
        print(f"{r['size']:>4} {r['backend']:10} {r['samples']:>7} {ms(r['t_sample_s']):>10} "
              f"{r['p0']:>6.3f} {ms(r['tts_s']):>10} {r['opt_rate']:>5.2f} {q}  "
              f"{r.get('note', '')}", file=out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=sorted(SIZES), choices=sorted(SIZES))
    ap.add_argument("--instances", type=int, default=3, help="instances per size")
    ap.add_argument("--seeds", type=int, default=3, help="solves (seeds) per instance")
    ap.add_argument("--backends", nargs="+", default=None,
                    help="subset of: da da-anneal sa tabu sqa qpu(mock) hybrid")
    ap.add_argument("--time-limit", type=float, default=30.0, help="per solve (s)")
    ap.add_argument("--max-qpu-size", type=int, default=900,
                    help="largest size given to the mock QPU (embedding cost grows fast)")
    ap.add_argument("--json", type=Path, default=None, help="also write the records here")
    a = ap.parse_args(argv)
    names = a.backends or list(backends(a.max_qpu_size))
    unknown = set(names) - set(backends(a.max_qpu_size))
    if unknown:
        ap.error(f"unknown backend(s) {sorted(unknown)}")
    t0 = time.perf_counter()
    records = measure(a.sizes, a.instances, list(range(1, a.seeds + 1)), names, a.time_limit,
                      a.max_qpu_size, log=lambda s: print(s, file=sys.stderr))
    print_table(records)
    print(f"\n{a.instances} instance(s) x {a.seeds} seed(s) per size; "
          f"{time.perf_counter() - t0:.0f} s in all")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
