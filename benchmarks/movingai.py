#!/usr/bin/env python3
"""MovingAI benchmark (issue 7). One-shot (default): each AGV from its ``.scen`` start to its
goal, then done. Lifelong (``--mode lifelong``): from its ``.scen`` start, and a new goal, a
random free cell of the map, every time it arrives, for ``--max-time``: throughput. Measures
and prints; never fails on a result.

    .venv/bin/python benchmarks/movingai.py --map PATH.map --scen PATH.scen --agents 400
        [--mode one-shot|lifelong] [--backend greedy] [--detours on|off] [--max-time 2000]
        [--out out/results/movingai.json]

MovingAI semantics, as an AGV plant: one grid cell is one cell of the model (1 m at 1 m/s,
dt 1 s), at most one AGV per cell, no swaps, following allowed (safety distance 1 cell, AGV
length 0.5 m so that the simulator's contact check accepts an AGV entering a cell another is
leaving at right angles). The MovingAI files are data from elsewhere: pass their paths, never
copy them into the repository.

Reported: one-shot, success (AGVs at their goal at the end), sum of costs and makespan (time
steps; an AGV's cost is the last time it came to rest at its goal, so moving aside later
counts); lifelong, tasks done and per hour;
collisions and near misses (the simulator's own check), stall episodes (an AGV with a task
that did not move for ``--deadlock-s``), unresolved (AGVs not at their goal and stalled at
the end), wall time and the planner's per-cycle latency, and the coordinated maneuvers the
simulator's deadlock rule started (how many, how they ended, the time their searches took:
that search runs outside the planner's cycle, so it is not in the latency).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agv_fleet_manager.control.detours import DetourPolicy  # noqa: E402
from agv_fleet_manager.control.factory import make_controller  # noqa: E402
from agv_fleet_manager.core import CellGraph, PlanningConfig  # noqa: E402
from agv_fleet_manager.core.movingai import MOVINGAI_PARAMS, load_movingai_map  # noqa: E402
from agv_fleet_manager.sim.scenarios import load_scen  # noqa: E402
from agv_fleet_manager.sim.simulator import OneShot, RandomGoals, Simulator  # noqa: E402
from benchmarks.common import machine, write_json  # noqa: E402


def movingai_config(horizon_steps: int, period_steps: int) -> PlanningConfig:
    """One grid cell per step; the safety distance of :data:`MOVINGAI_PARAMS` (vertex and
    swap conflicts, following round a corner allowed)."""
    return PlanningConfig(dt_s=1.0, speed_mps=1.0, horizon_s=float(horizon_steps),
                          period_s=float(period_steps),
                          safety_distance_m=MOVINGAI_PARAMS.safety_distance_m,
                          merge_zones=False)  # at a separation of one cell a merge zone is
    # just the node itself, which the (t, cell) resources already cover


def run(map_path: str, scen_path: str, agents: int, backend: str, detours: bool,
        max_time_s: float, horizon: int, period: int, deadlock_s: float, seed: int = 0,
        time_limit_s: float = 2.0, policy: DetourPolicy | None = None,
        progress: bool = False, mode: str = "one-shot") -> dict:
    t0 = time.perf_counter()
    plant = load_movingai_map(map_path)
    plant = dataclasses.replace(plant, params=MOVINGAI_PARAMS)
    cfg = movingai_config(horizon, period)
    cells = CellGraph(plant, cfg.cell_length_m)
    pairs = load_scen(scen_path, agents)
    starts = {f"a{k:04d}": s for k, (s, _) in enumerate(pairs)}
    goals = {f"a{k:04d}": g for k, (_, g) in enumerate(pairs)}
    ctl = make_controller(backend, plant, cells, cfg, seed=seed, time_limit_s=time_limit_s)
    if mode not in ("one-shot", "lifelong"):
        raise ValueError(f"mode must be 'one-shot' or 'lifelong', got {mode!r}")
    lifelong = mode == "lifelong"
    # Lifelong: every goal, the first one too, drawn from the map's free cells (seeded).
    tasks = RandomGoals(sorted(plant.graph.nodes), seed) if lifelong else OneShot(goals)
    sim = Simulator(plant, cells, cfg, ctl, deadlock_timeout_s=deadlock_s, starts=starts,
                    tasks=tasks, detours=(policy or DetourPolicy()) if detours else None)
    setup = time.perf_counter() - t0

    def all_done():
        return all(a.done for a in sim.agvs)

    def show(t):
        if progress and int(t) % 50 < period:
            print(f"  t={t:.0f}s done={sum(a.done for a in sim.agvs)}/{agents}",
                  file=sys.stderr, flush=True)

    res = sim.run(max_time_s, progress=show, until=None if lifelong else all_done)
    done = [a for a in sim.agvs if a.done]
    costs = [sim.last_arrival[a.agv_id] for a in done]
    dead_steps = int(round(deadlock_s / cfg.dt_s))
    unresolved = [a.agv_id for a in sim.agvs if not a.done and a.still_steps >= dead_steps]
    close = getattr(getattr(ctl, "backend", None), "close", None)
    if close:
        close()
    out = {
        "mode": mode,
        "map": Path(map_path).name, "scen": Path(scen_path).name, "agents": agents,
        "backend": backend, "detours": detours, "horizon_steps": horizon,
        "period_steps": period, "max_time_s": max_time_s,
        "success": len(done), "all_reached": len(done) == agents,
        "sum_of_costs": float(sum(costs)) if len(done) == agents else None,
        "sum_of_costs_reached": float(sum(costs)),
        "makespan": float(max(costs)) if len(done) == agents else None,
        "simulated_s": res.duration_s, "collisions": res.collisions,
        "near_misses": res.near_misses, "stall_episodes": res.deadlocks,
        "unresolved_deadlocks": len(unresolved), "fallbacks": res.fallbacks,
        "validator_rejections": res.validator_rejections,
        "latency_ms": res.latency_ms, "cycles": res.cycles,
        "wall_s": round(res.wall_s, 2), "setup_s": round(setup, 2),
        "not_reached": [a.agv_id for a in sim.agvs if not a.done][:50],
        "maneuvers": {k: round(v, 4) if isinstance(v, float) else v
                      for k, v in sim.maneuver_stats.items()},
    }
    if lifelong:  # success and costs are one-shot measures; here what counts is throughput
        out.update(success=None, all_reached=None, sum_of_costs=None,
                   sum_of_costs_reached=None, makespan=None, not_reached=[],
                   tasks_done=res.tasks_done,
                   throughput_tasks_per_h=round(res.throughput_tasks_per_h, 1),
                   tasks_per_step=round(res.tasks_done / max(res.duration_s / cfg.dt_s, 1), 3))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--map", required=True, help="MovingAI .map file")
    ap.add_argument("--scen", required=True, help="MovingAI .scen file")
    ap.add_argument("--agents", type=int, default=400, help="first N lines of the .scen")
    ap.add_argument("--mode", choices=("one-shot", "lifelong"), default="one-shot",
                    help="one-shot: to the .scen goal, then done; lifelong: from the .scen "
                         "start, a new goal (a random free cell) on every arrival, for "
                         "--max-time")
    ap.add_argument("--backend", default="greedy", help="planner backend (e.g. highs+split)")
    ap.add_argument("--detours", choices=("on", "off"), default="on")
    ap.add_argument("--max-time", type=float, default=2000.0, help="simulated seconds at most")
    ap.add_argument("--horizon", type=int, default=3, help="horizon in steps (K)")
    ap.add_argument("--period", type=int, default=1, help="steps executed per plan")
    ap.add_argument("--deadlock-s", type=float, default=60.0)
    ap.add_argument("--time-limit", type=float, default=2.0, help="solver limit per cycle (s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--priority-by", choices=("wait", "age"), default="age",
                    help="standoff rule: priority grows with steps waited or since the goal")
    ap.add_argument("--wait-gain", type=float, default=None)
    ap.add_argument("--wait-cap", type=int, default=None)
    ap.add_argument("--yield-parked", choices=("on", "off"), default="on")
    ap.add_argument("--rerank-steps", type=int, default=50)
    ap.add_argument("--livelock-steps", type=int, default=0)
    ap.add_argument("--keep-pusher-steps", type=int, default=None,
                    help="standoff rule: steps before an AGV back from giving way may make "
                         "the one it gave way to leave its goal (0: no such rule)")
    ap.add_argument("--returning-priority", choices=("parked", "task"), default="parked",
                    help="priority of an AGV on its way back after moving aside")
    ap.add_argument("--maneuver-after", type=int, default=None,
                    help="steps without getting nearer its goal after which an AGV starts a "
                         "coordinated maneuver with those around it (0: never)")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--out", default="out/results/movingai.json")
    a = ap.parse_args(argv)
    if a.agents < 1:
        ap.error(f"--agents must be >= 1, got {a.agents}")
    kw = {k: v for k, v in (("wait_gain", a.wait_gain), ("wait_cap", a.wait_cap),
                            ("keep_pusher_steps", a.keep_pusher_steps),
                            ("maneuver_after_steps", a.maneuver_after)) if v is not None}
    policy = DetourPolicy(priority_by=a.priority_by, yield_parked=a.yield_parked == "on",
                          rerank_steps=a.rerank_steps, livelock_steps=a.livelock_steps,
                          returning_parked_priority=a.returning_priority == "parked", **kw)
    r = run(a.map, a.scen, a.agents, a.backend, a.detours == "on", a.max_time, a.horizon,
            a.period, a.deadlock_s, a.seed, a.time_limit, policy=policy, progress=a.progress,
            mode=a.mode)
    r["policy"] = dataclasses.asdict(policy) if a.detours == "on" else None
    r["seed"] = a.seed
    r["command"] = " ".join(["benchmarks/movingai.py", *(argv or sys.argv[1:])])
    r["machine"] = machine()
    result = (f"throughput {r['throughput_tasks_per_h']} tasks/h ({r['tasks_done']} tasks in "
              f"{r['simulated_s']:g} s)" if a.mode == "lifelong" else
              f"success {r['success']}/{r['agents']}, sum of costs {r['sum_of_costs']}, "
              f"makespan {r['makespan']}")
    print(f"{r['map']} {r['agents']} agents, {a.mode}, backend {r['backend']}, detours "
          f"{a.detours}: {result}, collisions {r['collisions']}, near misses "
          f"{r['near_misses']}, stall episodes {r['stall_episodes']}, unresolved "
          f"{r['unresolved_deadlocks']}, wall {r['wall_s']} s, latency p50 "
          f"{r['latency_ms']['p50']:.1f} ms p99 {r['latency_ms']['p99']:.1f} ms, maneuvers "
          f"{r['maneuvers']['started']} (search max {r['maneuvers']['search_s_max']:.2f} s)")
    print(f"wrote {write_json(a.out, r)}")
    return r


if __name__ == "__main__":
    main()
