#!/usr/bin/env python3
"""Transport orders end to end (issue 16 item 4): random station-to-station orders on a
generated warehouse, submitted at once to the planner's
:class:`~agv_fleet_manager.control.task_desk.TaskDesk` (the board, the assignment by travel
time, the legs), driven by the real :class:`~agv_fleet_manager.control.fleet.FleetManager`
in the simulator; the host calls ``TaskDesk.step`` every cycle, as the planner node does.
Measures and prints; never fails on a result.

    .venv/bin/python benchmarks/transport_orders.py [--agvs 100] [--orders 1000]
        [--stations 60] [--aisles 10] [--unreachable 5] [--cancel 10] [--seed 0]
        [--backend greedy] [--max-time 20000] [--unreachable-timeout 60]
        [--active-timeout 3000] [--out out/results/transport_orders.json]

Independent check: every AGV's cell at every time step is recorded outside the desk and the
fleet manager; an order counted done whose AGV the trace does not show at its pickup, then
at its drop, while it held the order, is counted in
``done_without_visiting_its_stations_in_order``.

``--unreachable`` orders use a station on a node no lane reaches (half as their only station:
no AGV can reach it, they fail after the unreachable timeout; half as the drop: they fail at
once, no route); ``--cancel`` orders are cancelled at random times (an AGV already on its way
drives on to the station of its current leg and parks there).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agv_fleet_manager.control.assignment import AssignmentPolicy  # noqa: E402
from agv_fleet_manager.control.detours import DetourPolicy  # noqa: E402
from agv_fleet_manager.control.factory import make_controller  # noqa: E402
from agv_fleet_manager.control.messages import TaskSpec  # noqa: E402
from agv_fleet_manager.control.task_board import (  # noqa: E402
    BoardLimits,
    TaskEvent,
    TaskState,
)
from agv_fleet_manager.control.task_desk import TaskDesk  # noqa: E402
from agv_fleet_manager.control.tasks import TaskSource  # noqa: E402
from agv_fleet_manager.core import CellGraph, PlanningConfig  # noqa: E402
from agv_fleet_manager.core.generators import warehouse_plant  # noqa: E402
from agv_fleet_manager.sim.scenarios import separated_starts  # noqa: E402
from agv_fleet_manager.sim.simulator import Simulator  # noqa: E402

ISLAND = "island"  # a station on a node without lanes


class Parks(TaskSource):
    """No goals of its own: an AGV that arrives parks (the task desk gives the tasks)."""

    def next_goal(self, agv_id, at_node):
        return None


def make_plant(aisles: int, n_stations: int, seed: int):
    """A warehouse with ``n_stations`` more stations on random pick nodes and one station on
    an island node (no lanes)."""
    plant = warehouse_plant(aisles, aisles, 8, 3)
    picks = sorted(n for n, d in plant.graph.nodes(data=True) if d["pick"])
    rng = np.random.default_rng(seed)
    chosen = rng.choice(len(picks), size=min(n_stations, len(picks)), replace=False)
    stations = dict(plant.stations)
    stations.update({f"s{k:03d}": picks[i] for k, i in enumerate(sorted(chosen))})
    plant.graph.add_node(ISLAND, x=-10.0, y=-10.0, pick=False)
    stations[ISLAND] = ISLAND
    return dataclasses.replace(plant, stations=stations)


def make_orders(plant, n: int, n_unreachable: int, seed: int) -> list[TaskSpec]:
    rng = np.random.default_rng(seed + 1)
    names = sorted(s for s in plant.stations if s != ISLAND)
    out = []
    for k in range(n):
        a, b = rng.choice(len(names), size=2, replace=False)
        out.append(TaskSpec(f"order{k:05d}", "", (names[a], names[b]), loop=False))
    for k in range(n_unreachable):  # even: a pickup no AGV reaches; odd: a drop unreachable
        other = names[int(rng.integers(len(names)))]
        legs = (ISLAND,) if k % 2 == 0 else (other, ISLAND)
        out.insert(int(rng.integers(len(out) + 1)),
                   TaskSpec(f"island{k:03d}", "", legs, loop=False))
    return out


class Host:
    """What the planner node does each cycle (``TaskDesk.step``), plus the independent trace:
    every AGV's cell at every time step, recorded outside the desk and the fleet manager."""

    def __init__(self, sim: Simulator, desk: TaskDesk):
        self.sim, self.desk, self.fm = sim, desk, sim.manager
        self.events: list[TaskEvent] = []
        self.round_ms: list[float] = []
        self.trace: dict[str, list[tuple[float, int]]] = {v.agv_id: [] for v in self.fm.vehicles}
        observe = self.fm.observe_step

        def recording(cells_now, time_s):
            for v, c in zip(self.fm.vehicles, cells_now):
                tr = self.trace[v.agv_id]
                if not tr or tr[-1][1] != int(c):
                    tr.append((time_s, int(c)))
            return observe(cells_now, time_s)

        self.fm.observe_step = recording

    def cycle(self, now_s: float) -> None:
        t0 = time.perf_counter()
        self.desk.step(now_s)
        self.round_ms.append((time.perf_counter() - t0) * 1e3)
        self.events += self.desk.drain_events()

    def cancel(self, task_id: str, now_s: float) -> None:
        rec = self.desk.state_of(task_id)
        if rec is not None and rec.state not in (TaskState.DONE, TaskState.FAILED,
                                                 TaskState.CANCELLED):
            self.desk.cancel(task_id, now_s)
            self.events += self.desk.drain_events()

    def open_orders(self) -> int:
        c = self.desk.board.counts()
        return c[TaskState.ACCEPTED] + c[TaskState.ASSIGNED] + c[TaskState.ACTIVE]

    def wrong(self, specs) -> list[str]:
        """Done orders whose AGV the trace does not show at the pickup, then at the drop,
        while it held the order (the independent check)."""
        by = {s.task_id: s for s in specs}
        held: dict[str, tuple[str, float]] = {}
        out = []
        st, nc = self.fm.cells.plant.stations, self.fm.cells.node_cell
        for ev in self.events:
            if ev.state == TaskState.ACTIVE:
                held[ev.task_id] = (ev.agv_id, ev.stamp_s)
            elif ev.state == TaskState.DONE:
                agv, t0 = held[ev.task_id]
                want = [nc[st[x]] for x in by[ev.task_id].stations]
                tr = self.trace[agv]  # (time it entered a cell, cell)
                before = [c for t, c in tr if t < t0 - 1e-9]
                seq = before[-1:] + [c for t, c in tr if t0 - 1e-9 <= t <= ev.stamp_s + 1e-9]
                k = 0
                for c in seq:  # where it stood when it took the order, then where it went
                    if k < len(want) and c == want[k]:
                        k += 1
                        if k < len(want) and want[k] == c:  # pickup and drop on one node
                            k += 1
                if k < len(want):
                    out.append(ev.task_id)
        return out


def run(agvs: int = 100, orders: int = 1000, stations: int = 60, aisles: int = 10,
        unreachable: int = 5, cancel: int = 10, seed: int = 0, backend: str = "greedy",
        max_time_s: float = 20000.0, unreachable_timeout_s: float = 60.0,
        active_timeout_s: float = 3000.0) -> tuple[dict, list[TaskEvent], list[TaskSpec]]:
    """One run: (summary, every task event in order, the orders submitted)."""
    w0 = time.perf_counter()
    plant = make_plant(aisles, stations, seed)
    cfg = PlanningConfig()
    cells = CellGraph(plant, cfg.cell_length_m)
    starts = separated_starts(plant, agvs, 2.0, seed,
                              candidates=[n for n in plant.graph.nodes if n != ISLAND])
    sim = Simulator(plant, cells, cfg, make_controller(backend, plant, cells, cfg, seed=seed),
                    starts=starts, tasks=Parks(), detours=DetourPolicy())
    desk = TaskDesk(sim.manager,
                    BoardLimits(keep_final=10 * orders, active_timeout_s=active_timeout_s),
                    AssignmentPolicy(unreachable_timeout_s=unreachable_timeout_s))
    host = Host(sim, desk)
    specs = make_orders(plant, orders, unreachable, seed)
    answers = desk.submit_many(specs, 0.0)
    host.events += desk.drain_events()
    rng = np.random.default_rng(seed + 2)
    cancels = {int(c): specs[int(i)].task_id for c, i in zip(
        rng.integers(0, 200, size=cancel), rng.choice(len(specs), size=cancel, replace=False))}
    n_cycle = [0]

    def after_cycle() -> bool:
        n_cycle[0] += 1
        now = n_cycle[0] * cfg.period_s
        if n_cycle[0] in cancels:
            host.cancel(cancels[n_cycle[0]], now)
        host.cycle(now)
        return host.open_orders() == 0

    host.cycle(0.0)
    res = sim.run(max_time_s, until=after_cycle) if host.open_orders() else None
    return summary(host, answers, specs, res, w0), host.events, specs


def summary(host: Host, answers, specs, res, w0: float) -> dict:
    finals: dict[str, TaskEvent] = {}
    for ev in host.events:
        if ev.state in (TaskState.DONE, TaskState.FAILED, TaskState.CANCELLED):
            finals[ev.task_id] = ev
    kinds: dict[str, int] = {}
    for ev in finals.values():
        if ev.state == TaskState.FAILED:
            k = ev.reason.split(":")[0]
            kinds[k] = kinds.get(k, 0) + 1
    by = {s.value: sum(ev.state == s for ev in finals.values()) for s in
          (TaskState.DONE, TaskState.FAILED, TaskState.CANCELLED)}
    sim_s = res.duration_s if res is not None else 0.0
    done_s = sorted(ev.stamp_s for ev in finals.values() if ev.state == TaskState.DONE)
    rounds = np.array(host.round_ms)
    return {
        "agvs": len(host.fm.vehicles), "orders": len(specs),
        "answered": len(answers), "accepted": sum(a.state == TaskState.ACCEPTED
                                                   for a in answers),
        **by, "failed_by_reason": kinds, "open_at_end": host.open_orders(),
        "lost": len(specs) - len(finals) - host.open_orders(),
        "legs_done_by_fleet_manager": host.fm.tasks_done,
        "done_without_visiting_its_stations_in_order": len(host.wrong(specs)),
        "stuck_at_end": sum(not v.done and v.still_steps * host.fm.config.dt_s >= 60.0
                            for v in host.fm.vehicles),
        "maneuvers": host.fm.maneuver_stats,
        "simulated_s": sim_s,
        # until the last order was done (the end waits for the timeouts of stuck orders)
        "orders_per_h": by["done"] / done_s[-1] * 3600.0 if done_s and done_s[-1] else 0.0,
        "done_by_s": {f"{q}%": done_s[max(0, int(len(done_s) * q / 100) - 1)] if done_s
                      else None for q in (50, 90, 100)},
        "collisions": res.collisions if res else 0, "near_misses": res.near_misses if res
        else 0, "round_ms_p50": float(np.median(rounds)), "round_ms_max": float(rounds.max()),
        "rounds": len(rounds), "wall_s": time.perf_counter() - w0,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--agvs", type=int, default=100)
    ap.add_argument("--orders", type=int, default=1000)
    ap.add_argument("--stations", type=int, default=60, help="stations added on pick nodes")
    ap.add_argument("--aisles", type=int, default=10, help="aisles each way (even)")
    ap.add_argument("--unreachable", type=int, default=5)
    ap.add_argument("--cancel", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", default="greedy")
    ap.add_argument("--max-time", type=float, default=20000.0, help="simulated s at most")
    ap.add_argument("--unreachable-timeout", type=float, default=60.0, help="s")
    ap.add_argument("--active-timeout", type=float, default=3000.0,
                    help="an active order fails after this long, s")
    ap.add_argument("--out", type=Path, default=None, help="write the summary here (JSON)")
    a = ap.parse_args(argv)
    s, _, _ = run(a.agvs, a.orders, a.stations, a.aisles, a.unreachable, a.cancel, a.seed,
                  a.backend, a.max_time, a.unreachable_timeout, a.active_timeout)
    s["command"] = " ".join(["benchmarks/transport_orders.py", *(argv or sys.argv[1:])])
    print(json.dumps(s, indent=1))
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(s, indent=1) + "\n")
    return s


if __name__ == "__main__":
    main()
