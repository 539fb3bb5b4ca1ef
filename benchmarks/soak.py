#!/usr/bin/env python3
"""Soak run (issue 15): many simulated runs on randomised plants, fleets, report rates,
solvers and faults, driving the planner node's own cycle without ROS, until at least
``--agv-steps`` AGV-steps (AGVs x simulated seconds / dt_s) are done. Measures and prints;
never fails on a result (it exits 0 whatever it counts).

    .venv/bin/python benchmarks/soak.py [--agv-steps 1000000] [--seed 0] [--quick]
        [--solvers greedy,highs+split,sa] [--replay SEED,SEED]
        [--out out/results/soak.json]

One run, all in-process on a simulated clock:

* the planner: :class:`~agv_fleet_manager.control.report_cycle.ReportCycle` over the fleet
  manager that :func:`~agv_fleet_manager.control.factory.make_fleet_manager` builds from the
  planner's parameters (what the ``planner`` node runs). A cycle is due every ``period_s``;
  its plan is ready ``solve_s`` later on the node clock (the clock runs on while it plans,
  so it plans ``plan_ahead_s`` ahead) and its commands are delivered then. A few cycles per
  run take longer than ``plan_ahead_s + late_tolerance_s``: not handed out.
* the vehicles: :class:`~agv_fleet_manager.sim.emulator.Emulator` with the mock AGV's
  motion (:class:`~agv_fleet_manager.ros.mock_vehicle.MockAgv`), each AGV reporting at its
  own rate with jitter, from a random phase: a fifth of the AGVs log-uniform in 0.2-50 Hz,
  the others in 0.5-10 Hz (the reports take most of the wall time).
* faults at random times on random AGVs for a while, then cleared (the list is in the
  JSON): report faults (the vehicle still obeys its commands: ``drop``, ``delay_s``,
  ``future_s``, ``freeze``, ``bad_pose`` NaN or off the plant), motion faults (it disobeys:
  ``ignore_commands`` last / stand / move, ``too_fast``, ``off_route``) and identity faults
  (``jump`` to a lane cell far from every body, ``share_id``: a parked second vehicle far
  from every body publishing under its id). After a motion fault or a jump, an AGV where
  its task cannot go on from (off its route; off the strongly connected part of a grid),
  or closer than the safety distance to another body, is put back (a jump to a far free
  cell of its route or of that part; an operator would drive it), and so is the AGV with
  the latest fault of a fault-driven breach that lasts UNTANGLE_S (a faulty vehicle that
  drove into another would otherwise stay there for good): ``recoveries``. No fault
  starts in the last TAIL_S of a run. AGVs start, jump and are put back only outside
  two-way lanes (two facing each other inside one could never pass: a deadlock the world
  would be born with).
* safety: the emulator's independent check of the true bodies at 10 Hz (centres closer than
  the safety distance: separation breach; bodies overlapping: collision; it shares no code
  with the planner or its validator). Each breach is classed ``under_command`` (neither body
  is under a motion or identity fault, nor within GRACE_S after one: the planner's
  responsibility) or ``fault_driven``; counted per check (samples) and per pair episode
  (a breach episode: from a pair's first check closer than the safety distance to the next
  check without; a collision episode: the same for overlapping bodies; each classed at its
  start).
* stalls: an AGV with a task that has not moved (STILL_M) for STALL_S while no fault of its
  own was on (nor cleared within STALL_S) is in a stall episode; it resolves when it moves.
  A stall episode still going at the end of a run (the last fault anywhere cleared at least
  TAIL_S - 45 s before: an AGV that has a task, no fault of its own in the last STALL_S and
  has not moved for the last STALL_S simulated seconds) is *stalled at the end*. Those that
  the planner flags then (stale, bad input, non-compliant, task problem) are listed with
  the reason and counted apart. For the others the run goes on, fault-free, up to EXTEND_S
  (until they have all moved): one that moves in that time was in a long queue (``resolved
  after the end``); one that has not is an **unresolved deadlock**. AGV-steps, the run's
  duration and its stall episodes are counted to the end proper; its safety counts cover
  the extension too.

``--replay SEED,...`` runs just those run seeds (from the JSON's ``runs[].seed``) with the
same mode flags: a run is a function of its seed and the mode (up to wall-clock deadline
misses of the solver).
"""

from __future__ import annotations

import argparse
import heapq
import math
import random
import re
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agv_fleet_manager.control.factory import (  # noqa: E402
    make_fleet_manager,
    planner_controller,
)
from agv_fleet_manager.control.messages import StateReport, TaskSpec  # noqa: E402
from agv_fleet_manager.control.params import (  # noqa: E402
    planner_config_from_params,
    solver_refusal,
)
from agv_fleet_manager.control.report_cycle import ReportCycle  # noqa: E402
from agv_fleet_manager.core.cells import CellGraph  # noqa: E402
from agv_fleet_manager.core.plant import load_plant, plant_from_dict  # noqa: E402
from agv_fleet_manager.core.plant_files import find_plant  # noqa: E402
from agv_fleet_manager.core.routes import RouteDatabase  # noqa: E402
from agv_fleet_manager.ros.mock_vehicle import MockAgv  # noqa: E402
from agv_fleet_manager.sim.emulator import RATE_RANGE_HZ, Emulator  # noqa: E402
from agv_fleet_manager.sim.instances import grid_plant_dict, ring_grid_plant  # noqa: E402
from agv_fleet_manager.sim.measure import PlaneMeter  # noqa: E402
from benchmarks.common import machine, write_json  # noqa: E402

SHIPPED = ("paper_plant", "two_way_aisle", "station_spur")  # plant files with fleets + routes
CHECK_HZ = 10.0  # the independent safety check
SAMPLE_S = 1.0  # positions sampled for stalls and distance
STILL_M = 0.25  # moved: this far from where it stood
STALL_S = 60.0  # still this long (no fault of its own): a stall
TAIL_S = 150.0  # no fault starts in the last TAIL_S of a run (faults last <= 45 s)
#: a run whose end finds AGVs stalled (unflagged) goes on fault-free up to this long, until
#: they have all moved: a stall that resolves by itself (a long queue) is no deadlock
EXTEND_S = 900.0
WARMUP_S = 30.0  # nor in the first
GRACE_S = 10.0  # after a motion or identity fault: period + plan ahead + horizon, rounded up
UNTANGLE_S = 10.0  # a fault-driven breach lasting this long is untangled (a body put back)
REPORT_FAULTS = ("drop", "delay_s", "future_s", "freeze", "bad_pose")
MOTION_FAULTS = ("ignore_last", "ignore_stand", "ignore_move", "too_fast", "off_route")
IDENTITY_FAULTS = ("jump", "share_id")
MAX_EVENTS = 20  # breach / stall / crash events kept per run
WIDE_RATE_P = 0.2  # this share of AGVs reports at a rate log-uniform in RATE_RANGE_HZ,
TYPICAL_RATE_HZ = (0.5, 10.0)  # the others log-uniform in this (the reports cost the time)


# -- worlds ---------------------------------------------------------------------------------


@dataclass
class World:
    """A plant with a fleet: start cells (of ``cells``) and a task per AGV."""

    kind: str
    name: str
    plant: object
    cells: CellGraph
    starts: dict[str, int]
    tasks: dict[str, TaskSpec]
    task_cells: dict[str, frozenset[int]]  # where each AGV may be put (back): its route's
    info: dict = field(default_factory=dict)  # one-way cells, or any one-way cell (tours)
    # where each AGV's task can go on from: its route's cells (route tasks), the cells of
    # the strongly connected part the stations are on (tours)
    route_cells: dict[str, frozenset[int]] = field(default_factory=dict)


def _one_way(cells: CellGraph) -> set[int]:
    """Cells not inside a two-way lane: an AGV put inside one could face another there,
    where neither can pass (a deadlock the world was born with, not the planner's)."""
    g = cells.plant.graph
    return {c for c, loc in enumerate(cells.locations)
            if loc.v is None or not g.has_edge(loc.v, loc.u)}


def _off_mouths(cells: CellGraph, cands, margin_m: float) -> list[int]:
    """``cands`` without the cells within ``margin_m`` of a node that ends a two-way lane:
    a body put there stands in the way out of an aisle or spur that another AGV may be
    inside (seed 1396742090: a put-back on an aisle's end node, in front of the AGV inside,
    a deadlock the soak made)."""
    g = cells.plant.graph
    ends = sorted({n for u, v in g.edges if g.has_edge(v, u) for n in (u, v)})
    cands = sorted(cands)
    if not ends or not cands:
        return cands
    d, _ = cKDTree(np.array([cells.plant.xy(n) for n in ends])).query(cells.xy[cands])
    return [c for c, dist in zip(cands, d) if dist > margin_m]


def _usable_cells(cells: CellGraph, nodes: set) -> list[int]:
    """Cells on nodes of ``nodes`` or inside one-way lanes between two of them."""
    ok = _one_way(cells)
    return [c for c, loc in enumerate(cells.locations)
            if c in ok and loc.u in nodes and (loc.v is None or loc.v in nodes)]


def _place(cells: CellGraph, candidates: list[list[int]], min_sep_m: float,
           rng: random.Random, tries: int = 400) -> list[int] | None:
    """One cell per AGV (AGV k from ``candidates[k]``), every two at least ``min_sep_m``
    apart in the plane; None when the random tries find none."""
    out: list[int] = []
    xy = cells.xy
    for cand in candidates:
        for _ in range(tries):
            c = cand[rng.randrange(len(cand))]
            if all(math.dist(xy[c], xy[o]) >= min_sep_m for o in out):
                out.append(c)
                break
        else:
            return None
    return out


def _once_cells(loop, cells: CellGraph) -> list[int]:
    """The cells a route loop passes once (not the spurs it drives down and up), outside
    two-way lanes."""
    n, ok = Counter(loop), _one_way(cells)
    return [c for c in loop if n[c] == 1 and c in ok]


def _random_grid(rng: random.Random):
    """A grid plant with random lane directions and some two-way aisles
    (:func:`agv_fleet_manager.sim.instances.grid_plant_dict`) whose largest strongly connected
    part has at least 70 % of the nodes (the fleet and its stations go there)."""
    while True:
        plant, scc = _grid_once(rng)
        if len(scc) >= 0.7 * plant.graph.number_of_nodes():
            return plant, scc


def _grid_once(rng: random.Random):
    cols, rows = rng.randint(3, 5), rng.randint(3, 4)
    d = grid_plant_dict(cols, rows, 10.0, rng, prefix="g", name=f"grid{cols}x{rows}")
    plant = plant_from_dict(d, source="soak random grid")
    scc = max(nx.strongly_connected_components(plant.graph), key=len)
    return plant, scc


def _with_stations(plant, nodes: list, rng: random.Random, k: int):
    picks = rng.sample(sorted(nodes), min(k, len(nodes)))
    return replace(plant, stations={f"st{i}": n for i, n in enumerate(picks)})


def _tours(ids, stations: list[str], rng: random.Random) -> dict[str, TaskSpec]:
    out = {}
    for a in ids:
        k = rng.randint(2, min(4, len(stations)))
        out[a] = TaskSpec(f"tour-{a}", a, stations=tuple(rng.sample(stations, k)), loop=True)
    return out


def make_world(rng: random.Random) -> World:
    """A random plant, fleet and tasks (see the module docstring)."""
    kind = rng.choices(("shipped", "rings", "grid"), weights=(0.45, 0.35, 0.2))[0]
    if kind == "shipped":
        name = rng.choice(SHIPPED)
        plant = load_plant(find_plant(name))
    elif kind == "rings":
        plant = ring_grid_plant(rng.randint(3, 6), rng.randint(3, 5))
        name = plant.name
    else:
        plant, scc = _random_grid(rng)
        name = plant.name
    p = plant.params
    cells = CellGraph(plant, p.speed_mps * 1.0)  # as the mock AGVs cut it (dt = 1 s)
    routes = RouteDatabase(cells)
    nodes = set(plant.graph.nodes) if kind != "grid" else scc
    lane_m = sum(d["length_m"] for u, v, d in plant.graph.edges(data=True)
                 if u in nodes and v in nodes)
    sep = p.safety_distance_m + 0.5
    mode = "tours" if kind == "grid" else rng.choice(("routes", "tours"))
    if kind == "shipped":
        n_max = len(plant.fleet)
    else:
        n_max = int(min(30 if kind == "rings" else 16, lane_m / (15.0 if kind == "rings"
                                                               else 25.0)))
    n = rng.randint(2 if kind == "shipped" else max(3, n_max // 3), max(3, n_max))
    if kind == "shipped" and mode == "routes" and rng.random() < 0.5:  # its own fleet
        fleet = rng.sample(list(plant.fleet), min(n, len(plant.fleet)))
        fleet.sort(key=lambda f: f.agv_id)
        ids = [f.agv_id for f in fleet]
        starts = {f.agv_id: cells.nearest_cell(*plant.start_xy(f))[0] for f in fleet}
        tasks = {f.agv_id: TaskSpec(f"route-{f.agv_id}", f.agv_id, route=f.route)
                 for f in fleet}
        cand = {f.agv_id: frozenset(_once_cells(routes.loop(f.route), cells))
                for f in fleet}
        return World(kind, name, plant, cells, starts, tasks, cand,
                     {"fleet": "plant file's", "mode": mode},
                     {f.agv_id: frozenset(routes.loop(f.route)) for f in fleet})
    ids = [f"agv{k:02d}" for k in range(n)]
    if mode == "routes":
        rids = sorted(plant.routes)
        chosen = {a: rng.choice(rids) for a in ids}
        cand = {a: _once_cells(routes.loop(chosen[a]), cells) for a in ids}
        tasks = {a: TaskSpec(f"route-{a}", a, route=chosen[a]) for a in ids}
    else:
        if kind != "shipped" or len(plant.stations) < 2:
            plant = _with_stations(plant, list(nodes), rng, rng.randint(3, 6))
            cells = CellGraph(plant, p.speed_mps * 1.0)
        use = _usable_cells(cells, nodes)
        cand = dict.fromkeys(ids, use)
        tasks = _tours(ids, sorted(plant.stations), rng)
    got = None
    while got is None:
        got = _place(cells, [cand[a] for a in ids], sep, rng)
        if got is None:
            ids = ids[:-1]  # fewer AGVs
            if len(ids) < 2:
                raise RuntimeError(f"could not place 2 AGVs on plant {name}")
    tasks = {a: tasks[a] for a in ids}
    return World(kind, name, plant, cells, dict(zip(ids, got)), tasks,
                 {a: frozenset(cand[a]) for a in ids} if mode == "routes" else
                 dict.fromkeys(ids, frozenset(cand[ids[0]])),
                 {"fleet": "random", "mode": mode},
                 {a: frozenset(routes.loop(chosen[a])) for a in ids} if mode == "routes"
                 else dict.fromkeys(ids, frozenset(
                     c for c, loc in enumerate(cells.locations)
                     if loc.u in nodes and (loc.v is None or loc.v in nodes))))


# -- one run --------------------------------------------------------------------------------


def _fault_change(kind: str, rng: random.Random) -> dict:
    """The emulator's fault changes for ``kind`` (jump / share_id get their pose later)."""
    if kind == "drop":
        return {"drop": round(rng.uniform(0.3, 0.95), 2)}
    if kind == "delay_s":
        return {"delay_s": round(rng.uniform(0.3, 5.0), 2)}
    if kind == "future_s":
        return {"future_s": round(rng.uniform(1.0, 10.0), 2)}
    if kind == "freeze":
        return {"freeze": True}
    if kind == "bad_pose":
        return {"bad_pose": rng.choice(([math.nan, 0.0], [1000.0, -1000.0]))}
    if kind.startswith("ignore_"):
        return {"ignore_commands": kind.removeprefix("ignore_")}
    if kind == "too_fast":
        return {"too_fast": round(rng.uniform(1.5, 3.0), 2)}
    if kind == "off_route":
        return {"off_route": True}
    return {}


def _kind_of(text: str) -> str:
    """A fallback / problem message without its numbers and names: a countable kind."""
    t = re.sub(r"agv\w*|\d+(\.\d+)?", "#", text)
    return t[:90]


def draw_spec(seed: int, mode: dict) -> dict:
    """Everything random about run ``seed`` but the world (drawn from the same generator)."""
    rng = random.Random(seed)
    return {"seed": seed, "rng": rng,
            "solver": rng.choice(mode["solvers"]),
            "solve_s": round(rng.uniform(0.05, 0.5), 3),
            "p_late": rng.choice((0.0, 0.0, 0.02, 0.1)),
            "jitter": round(rng.uniform(0.0, 0.5), 2),
            "duration_s": float(rng.randint(*mode["duration_s"])),
            "fault_gap_s": round(rng.uniform(*mode["fault_gap_s"]), 1)}


class Run:
    """One soak run (see the module docstring); :meth:`go` returns its record."""

    def __init__(self, seed: int, mode: dict):
        self.spec = draw_spec(seed, mode)
        rng = self.rng = self.spec.pop("rng")
        self.world = w = make_world(rng)
        self.ids = list(w.starts)
        self.rates = {a: round(math.exp(rng.uniform(*map(math.log, RATE_RANGE_HZ if
                                                           rng.random() < WIDE_RATE_P
                                                           else TYPICAL_RATE_HZ))), 3)
                      for a in self.ids}
        solver = self.spec["solver"]
        params = {"plant_file": w.name, "solver": solver, "agv_ids": self.ids,
                  "seed": seed % 2**31}
        if solver.endswith("+split"):
            params["split_workers"] = 1  # one process (the soak runs beside the tests)
        if solver.removesuffix("+split") == "sa":
            params["backend_options"] = "num_reads=16,num_sweeps=20"
        self.cfg = cfg = planner_config_from_params(params, w.plant.params, self.ids)
        cells = CellGraph(w.plant, cfg.planning.cell_length_m)  # the planner's own
        if cells.num_cells != w.cells.num_cells:
            raise RuntimeError("the planner cuts the plant into other cells than the AGVs")
        self.fm = make_fleet_manager(cfg, w.plant, cells, RouteDatabase(cells),
                                     planner_controller(solver, cfg, w.plant, cells))
        for task in w.tasks.values():
            p = self.fm.set_task(task)
            if p is not None:
                raise RuntimeError(f"task refused: {p}")
        self.rc = ReportCycle(self.fm)
        pp = w.plant.params
        self.safety = pp.safety_distance_m
        self.speed = pp.speed_mps
        self.emu = Emulator(w.cells, w.starts, pp.speed_mps, MockAgv, self.rates,
                            self.spec["jitter"], pp.safety_distance_m,
                            {a: w.plant.footprint(a) for a in self.ids}, 0.0, seed)
        self._meters: dict[tuple, PlaneMeter] = {}
        # commands behind the AGV (issue 15 item 2), classed when they arrive (_on_behind)
        self.behind = _behind_table(worst=None)
        self.emu.metrics.on_behind = self._on_behind
        self._events: list = []  # (t, seq, what, agv, data)
        self._seq = 0
        self.excused: dict[str, float] = {}  # AGV -> until (s): under a motion/identity fault
        self.faulty: dict[str, float] = {}  # AGV -> own fault-free since (s; inf: fault on)
        self.faults: list[dict] = []
        self.c = Counter()
        self.fallbacks: Counter = Counter()
        self.problems: Counter = Counter()
        self.refusals: Counter = Counter()
        self.breach = {cls: {"collision_samples": 0, "breach_samples": 0,
                             "collision_episodes": 0, "breach_episodes": 0}
                       for cls in ("under_command", "fault_driven")}
        self.breach_events: list[dict] = []
        self.min_centre_m = {"under_command": math.inf, "fault_driven": math.inf}
        self._pairs: dict = {}  # (a, b) -> (class, since s): breach episodes going on
        self._contacts: set = set()  # pairs in contact at the last check
        self._untangled: dict = {}  # (a, b) -> when last untangled (s)
        self.cycle_ms: list[float] = []
        self.report_s = 0.0
        self.distance_m = dict.fromkeys(self.ids, 0.0)
        self.anchor: dict[str, tuple[float, float, float]] = {}  # x, y, since
        self.stall_start: dict[str, float] = {}
        self.extend_s = float(self.spec.get("extend_s", EXTEND_S))
        self.end_stuck: dict[str, tuple[float, str]] = {}  # at the end: AGV -> (since, flag)
        self.end_stalls: dict[str, float] | None = None  # the unflagged ones (None: not yet)
        self.stalls: list[dict] = []
        self.crash: dict | None = None
        self._schedule_faults()

    # -- faults -----------------------------------------------------------------------------

    def _push(self, t: float, what: str, agv: str, data=None) -> None:
        self._seq += 1
        heapq.heappush(self._events, (t, self._seq, what, agv, data))

    def _schedule_faults(self) -> None:
        rng, T = self.rng, self.spec["duration_s"]
        t = WARMUP_S + rng.expovariate(1.0 / self.spec["fault_gap_s"])
        busy_until = dict.fromkeys(self.ids, -math.inf)
        while t < T - TAIL_S:
            free = [a for a in self.ids if busy_until[a] < t]
            if free:
                a = rng.choice(free)
                group = rng.choices((REPORT_FAULTS, MOTION_FAULTS, IDENTITY_FAULTS),
                                    weights=(0.5, 0.3, 0.2))[0]
                kind = rng.choice(group)
                dur = 0.0 if kind == "jump" else round(rng.uniform(5.0, 45.0), 1)
                busy_until[a] = t + dur + GRACE_S
                self._push(t, "on", a, (kind, _fault_change(kind, rng), dur))
            t += rng.expovariate(1.0 / self.spec["fault_gap_s"])

    def _far_cell(self, agv: str | None, cands, now: float, need_m: float) -> int | None:
        """A random cell of ``cands`` at least ``need_m`` from every body but ``agv``'s."""
        keys, xy, _ = self.emu.true_xy(now)
        others = np.array([p for k, p in zip(keys, xy) if k != agv]).reshape(-1, 2)
        cands = np.fromiter(cands, dtype=np.int64)
        if not len(others):
            return int(cands[self.rng.randrange(len(cands))])
        d, _ = cKDTree(others).query(self.world.cells.xy[cands])
        ok = cands[d >= need_m]
        return int(ok[self.rng.randrange(len(ok))]) if len(ok) else None

    def _mouth_m(self) -> float:
        """How far from a two-way lane's end a body may be put: the safety distance and a
        cell (the block rule's stop line and separation)."""
        return self.safety + self.cfg.planning.cell_length_m

    def _need_m(self, agv: str) -> float:
        """How far from every body a body may appear: what the others can drive before a
        plan that knows of it is out (its report interval + a period + plan ahead + 1 s)."""
        c = self.cfg
        late = 1.5 / self.rates[agv] + c.planning.period_s + c.plan_ahead_s + 1.0
        return self.safety + self.speed * late

    def _fault_on(self, now: float, agv: str, kind: str, change: dict, dur: float) -> None:
        rec = {"t_s": round(now, 2), "agv": agv, "kind": kind, "for_s": dur,
               "change": {k: (str(v) if isinstance(v, list) else v)
                          for k, v in change.items()}}
        if kind in ("jump", "share_id"):
            cands = _off_mouths(self.world.cells, self.world.task_cells[agv] if kind == "jump"
                                else _one_way(self.world.cells), self._mouth_m())
            c = self._far_cell(agv if kind == "jump" else None, cands, now,
                               self._need_m(agv))
            if c is None:
                rec["done"] = ["skipped: no lane cell far enough from every body"]
                self.faults.append(rec)
                self.c["faults_skipped"] += 1
                return
            x, y = map(float, self.world.cells.xy[c])
            change = {kind: [x, y]}
            rec["change"] = {kind: [round(x, 2), round(y, 2)]}
        rec["done"] = self.emu.set_faults(agv, change, now)
        self.faults.append(rec)
        self.c["faults"] += 1
        self.faulty[agv] = math.inf
        if kind in MOTION_FAULTS or kind in IDENTITY_FAULTS:
            self.excused[agv] = math.inf
        self._push(now + dur, "off", agv, kind)

    def _fault_off(self, now: float, agv: str, kind: str) -> None:
        self.emu.clear(agv, now)
        self.faulty[agv] = now
        if kind in MOTION_FAULTS or kind in IDENTITY_FAULTS:
            self.excused[agv] = now + GRACE_S
            self._push(now + 3.0, "recover", agv, 0)

    def _recover(self, now: float, agv: str, tries: int) -> None:
        """Put ``agv`` back where it can go on (its route; away from a body it is too near
        to) once it drives by its commands again."""
        u = self.emu.units[agv]
        if u.mover is not None and tries < 10:
            self._push(now + 2.0, "recover", agv, tries + 1)
            return
        keys, xy, _ = self.emu.true_xy(now)
        me = xy[keys.index(agv)]
        near = any(k != agv and math.dist(me, p) < self.safety for k, p in zip(keys, xy))
        cell = u.vehicle.cell if u.mover is None else u.mover.cell
        off = cell not in self.world.route_cells[agv]
        if not (near or off):
            return
        if not self._put_back(now, agv, "too near another body" if near else
                              "where its task cannot go on from") and tries < 30:
            self._push(now + 5.0, "recover", agv, tries + 1)

    def _put_back(self, now: float, agv: str, why: str) -> bool:
        """Jump ``agv`` to a free cell where its task goes on, as far from every body as
        :meth:`_need_m` asks, else at least 2 m, 1 m beyond the safety distance."""
        cands = (_off_mouths(self.world.cells, self.world.task_cells[agv], self._mouth_m())
                 or self.world.task_cells[agv])
        for need in (self._need_m(agv), self.safety + 2.0, self.safety + 1.0):
            c = self._far_cell(agv, cands, now, need)
            if c is not None:
                break
        else:
            return False
        x, y = map(float, self.world.cells.xy[c])
        self.emu.set_faults(agv, {"jump": [x, y]}, now)
        self.excused[agv] = now + GRACE_S
        self.faulty[agv] = now
        self.c["recoveries"] += 1
        self.faults.append({"t_s": round(now, 2), "agv": agv, "kind": "recovery",
                            "why": why, "change": {"jump": [round(x, 2), round(y, 2)]}})
        return True

    def _untangle(self, now: float, a: str, b: str, since: float) -> None:
        """A fault-driven breach of ``a`` and ``b`` that lasts: put back the one with the
        latest fault of its own (none while a fault is still on: it drives by itself)."""
        if now - self._untangled.get((a, b), -math.inf) < UNTANGLE_S:
            return
        self._untangled[(a, b)] = now
        who = [k for k in (a, b) if "#" not in k]
        if not who or any(self.faulty.get(k) == math.inf for k in who):
            return
        k = max(who, key=lambda k: self.faulty.get(k, -math.inf))
        self._put_back(now, k, f"untangled: in a fault-driven breach with "
                               f"{b if k == a else a} for {now - since:.0f} s")

    def _event(self, now: float, what: str, agv: str, data) -> None:
        if what == "on":
            self._fault_on(now, agv, *data)
        elif what == "off":
            self._fault_off(now, agv, data)
        else:
            self._recover(now, agv, data)

    # -- the host's work ---------------------------------------------------------------------

    def _reports(self, now: float) -> None:
        t0 = time.perf_counter()
        for st in self.emu.due(now):
            q = (0.0, 0.0, math.sin(0.5 * st.yaw), math.cos(0.5 * st.yaw))
            p = self.fm.report_state(StateReport(st.agv_id, st.stamp_s, st.x, st.y,
                                                 st.speed_mps, st.status, q), now_s=now)
            self.c["reports"] += 1
            if p is not None:
                self.problems[p.kind] += 1
            holds = self.fm.take_holds()  # an AGV stopped: those near it hold at once
            if holds:
                self.c["hazard_holds"] += len(holds)
                for c in holds:
                    why = self.emu.on_command(c.agv_id, c, now)
                    if why and why != "ignored":
                        self.refusals[_kind_of("hold: " + why)] += 1
        self.report_s += time.perf_counter() - t0

    def _cycle(self, due: float) -> tuple[float, list] | None:
        solve = self.spec["solve_s"] * self.rng.uniform(0.8, 1.2)
        if self.rng.random() < self.spec["p_late"]:
            solve = self.cfg.plan_ahead_s + self.cfg.late_tolerance_s + self.rng.uniform(
                0.1, 1.0)
        t0 = time.perf_counter()
        res = self.rc.run(due, self.cfg, clock=lambda: due + solve, wait=False)
        self.cycle_ms.append((time.perf_counter() - t0) * 1e3)
        self.c["cycles"] += 1
        out = res.decision.outcome
        if out is None:
            self.c["cycles_without_plan"] += 1
        else:
            if out.fallback:
                self.fallbacks[_kind_of(out.fallback)] += 1
            if not out.validation_ok:
                self.c["plans_not_validated"] += 1
        if res.not_published:
            self.c["not_published"] += 1
            return None
        if not res.commands:
            return None
        return due + solve, res.commands

    def _deliver(self, now: float, cmds) -> None:
        for c in cmds:
            why = self.emu.on_command(c.agv_id, c, now)
            self.c["commands"] += 1
            if why == "ignored":
                self.c["commands_ignored"] += 1
            elif why:
                self.refusals[_kind_of(why)] += 1

    def _on_behind(self, kind: str, agv: str, now: float, behind_m: float, hold: bool) -> None:
        """A command put ``agv`` behind where it is (``backward``) or last said it was
        (``behind_reported``): under command unless the AGV is under a fault of its own,
        any kind (a delayed or dropped report is one the planner never had), or within
        GRACE_S after one."""
        cls = ("fault_driven" if self.faulty.get(agv, -math.inf) + GRACE_S >= now
               else "under_command")
        r = self.behind[kind][cls]
        r["count"] += 1
        r["holds"] += hold
        if behind_m > r["max_m"]:
            r["max_m"] = round(behind_m, 3)
            r["worst"] = {"agv": agv, "t_s": round(now, 2), "hold": hold}

    def _is_excused(self, key: str, now: float) -> bool:
        return "#" in key or self.excused.get(key, -math.inf) >= now

    def _check(self, now: float) -> None:
        """The emulator's check; each breach classed and counted (samples and episodes);
        a fault-driven one that lasts UNTANGLE_S is untangled."""
        m = self.emu.metrics
        before = (m.near, m.contacts)
        self.emu.check(now)
        if (m.near, m.contacts) == before:
            self._pairs, self._contacts = {}, set()
            return
        keys, xy, yaw = self.emu.true_xy(now)
        sig = tuple(keys)
        meter = self._meters.get(sig)
        if meter is None:
            meter = self._meters[sig] = PlaneMeter(
                self.safety, [self.world.plant.footprint(k.split("#")[0]) for k in keys])
        inst = meter.measure(xy, yaw)
        pairs, contacts = {}, set()
        for i, j in sorted(inst.near | inst.contact):
            a, b = keys[i], keys[j]
            cls = ("fault_driven" if self._is_excused(a, now) or self._is_excused(b, now)
                   else "under_command")
            contact = (i, j) in inst.contact
            d = inst.centre_m[(i, j)]
            self.min_centre_m[cls] = min(self.min_centre_m[cls], d)
            self.breach[cls]["breach_samples"] += 1
            self.breach[cls]["collision_samples"] += contact
            ep = self._pairs.get((a, b))
            new = ep is None
            if new:  # a breach episode begins: its class is the class at its start
                ep = (cls, now)
                self.breach[cls]["breach_episodes"] += 1
            pairs[(a, b)] = ep
            ev_cls = ep[0]
            if contact:
                contacts.add((a, b))
                if (a, b) not in self._contacts:  # a collision begins: its class is now's
                    self.breach[cls]["collision_episodes"] += 1
                    new, ev_cls = True, cls
            if new and len(self.breach_events) < MAX_EVENTS:
                self.breach_events.append({
                    "t_s": round(now, 2), "a": a, "b": b, "centre_m": round(d, 3),
                    "collision": contact, "class": ev_cls,
                    "recent_faults": [f for f in self.faults if f["agv"] in
                                      (a.split("#")[0], b.split("#")[0])][-3:]})
            if ep[0] == "fault_driven" and now - ep[1] >= UNTANGLE_S:
                self._untangle(now, a, b, ep[1])
        self._pairs, self._contacts = pairs, contacts

    def _sample(self, now: float) -> None:
        """Distance driven; stall episodes (see the module docstring)."""
        keys, xy, _ = self.emu.true_xy(now)
        for k, p in zip(keys, xy):
            if "#" in k:
                continue
            x, y = float(p[0]), float(p[1])
            anc = self.anchor.get(k)
            if anc is None:
                self.anchor[k] = (x, y, now)
                continue
            d = math.hypot(x - anc[0], y - anc[1])
            if d >= STILL_M:
                self.distance_m[k] += d
                self.anchor[k] = (x, y, now)
                s0 = self.stall_start.pop(k, None)
                if s0 is not None:
                    self.stalls.append({"agv": k, "from_s": round(s0, 1),
                                        "for_s": round(now - s0, 1), "resolved": True})
                continue
            since = max(anc[2], self.faulty.get(k, -math.inf))
            if k not in self.stall_start and now - since >= STALL_S:
                self.stall_start[k] = since

    def go(self) -> dict:
        T = self.cfg.planning.period_s
        end = self.spec["duration_s"]
        k_cycle, k_check, k_sample = 1, 0, 0
        deliveries: list = []
        seq = 0
        now = 0.0
        w0 = time.perf_counter()
        limit = end  # then, while AGVs stalled at the end, up to EXTEND_S more
        try:
            while True:
                now = min(self.emu.next_due_s(), k_cycle * T, k_check / CHECK_HZ,
                          deliveries[0][0] if deliveries else math.inf,
                          self._events[0][0] if self._events else math.inf)
                if now > limit + 1e-9:
                    now = limit
                    if self.end_stalls is None:
                        self.end_stuck = {a: (s0, self._flag(a, now))
                                          for a, s0 in self.stall_start.items()}
                        self.end_stalls = {a: s0 for a, (s0, f) in self.end_stuck.items()
                                           if not f}
                        if self.end_stalls and self.extend_s > 0:
                            limit = end + self.extend_s  # does the stall resolve by itself?
                            continue
                    break
                if self.end_stalls and not self._still_stalled():
                    break  # every stall of the end has resolved
                while self._events and self._events[0][0] <= now + 1e-9:
                    t, _, what, agv, data = heapq.heappop(self._events)
                    self._event(now, what, agv, data)
                self._reports(now)
                while deliveries and deliveries[0][0] <= now + 1e-9:
                    self._deliver(now, heapq.heappop(deliveries)[2])
                if k_cycle * T <= now + 1e-9:
                    got = self._cycle(k_cycle * T)
                    k_cycle += 1
                    if got is not None:
                        seq += 1
                        heapq.heappush(deliveries, (got[0], seq, got[1]))
                if k_check / CHECK_HZ <= now + 1e-9:
                    self._check(now)
                    k_check += 1
                    if k_check >= k_sample * SAMPLE_S * CHECK_HZ:
                        self._sample(now)
                        k_sample += 1
        except Exception as exc:  # a planner crash: recorded, the soak goes on
            self.crash = {"t_s": round(now, 3), "error": f"{type(exc).__name__}: {exc}",
                          "traceback": traceback.format_exc()[-3000:]}
        finally:
            self.fm.shutdown()
        if self.end_stalls is None:  # crashed before the end
            self.end_stuck = {a: (s0, self._flag(a, now)) for a, s0 in self.stall_start.items()}
            self.end_stalls = {}
        return self.record(min(now, end), time.perf_counter() - w0, extended_s=max(0.0,
                                                                                  now - end))

    def _still_stalled(self) -> list[str]:
        """The AGVs stalled (unflagged) at the run's end whose stall still goes on."""
        return [a for a, s0 in self.end_stalls.items() if self.stall_start.get(a) == s0]

    # -- the record --------------------------------------------------------------------------

    def _flag(self, agv: str, now: float) -> str:
        """Why the planner does not plan ``agv`` as a free AGV now ('' when it does)."""
        tr = self.fm.tracker.tracks[agv]
        if tr.bad is not None:
            return f"bad input: {tr.bad.kind}"
        if tr.task is not None and tr.path is None:
            return f"task problem: {tr.task_problem[:120]}"
        age = now - tr.stamp_s
        if age > self.fm.tracker.stale_limit(tr, self.cfg.stale_after_s):
            return f"stale ({age:.1f} s old)"
        return ""

    def record(self, now: float, wall_s: float, extended_s: float = 0.0) -> dict:
        """The run's record; ``now``: the end of the run proper (AGV-steps and stalls are
        counted to it), ``extended_s``: how long it was run on, fault-free, to see whether
        the stalls of its end resolve by themselves."""
        w, n = self.world, len(self.ids)
        stuck = []
        going_on = set(self._still_stalled())
        for a, (s0, flag) in sorted(self.end_stuck.items()):
            tr = self.fm.tracker.tracks[a]
            v = self.emu.units[a].vehicle
            stuck.append({"agv": a, "still_since_s": round(s0, 1),
                          "still_for_s": round(now - s0, 1), "flag": flag,
                          "resolved_after_end": not flag and a not in going_on,
                          "cell": int(v.cell), "task": tr.task.task_id if tr.task else "",
                          "last_fault": next((f for f in reversed(self.faults)
                                              if f["agv"] == a), None)})
        rep = self.emu.metrics.report(now)
        steps = n * now / self.cfg.planning.dt_s
        ms = np.asarray(self.cycle_ms) if self.cycle_ms else np.zeros(1)
        return {
            "seed": self.spec["seed"], "plant": w.name, "plant_kind": w.kind,
            "fleet": w.info["fleet"], "tasks": w.info["mode"], "agvs": n,
            "solver": self.spec["solver"], "solve_s": self.spec["solve_s"],
            "p_late": self.spec["p_late"], "jitter": self.spec["jitter"],
            "fault_gap_s": self.spec["fault_gap_s"],
            "rates_hz": {"min": min(self.rates.values()), "max": max(self.rates.values()),
                         "median": float(np.median(list(self.rates.values())))},
            "duration_s": round(now, 1), "planned_duration_s": self.spec["duration_s"],
            "agv_steps": round(steps),
            "cycles": self.c["cycles"], "cycles_without_plan": self.c["cycles_without_plan"],
            "not_published": self.c["not_published"],
            "plans_not_validated": self.c["plans_not_validated"],
            "fallbacks": dict(self.fallbacks.most_common()),
            "commands": self.c["commands"], "commands_ignored": self.c["commands_ignored"],
            "hazard_holds": self.c["hazard_holds"],
            "refusals": dict(self.refusals.most_common(8)),
            "reports": self.c["reports"], "report_problems": dict(self.problems),
            "faults_injected": self.c["faults"], "faults_skipped": self.c["faults_skipped"],
            "recoveries": self.c["recoveries"],
            "safety": {cls: dict(v, min_centre_m=None if math.isinf(self.min_centre_m[cls])
                                 else round(self.min_centre_m[cls], 3))
                       for cls, v in self.breach.items()}
            | {"checks": rep["safety"]["checks"], "near_miss_samples_all":
               rep["safety"]["near_misses"], "contact_samples_all": rep["safety"]["contacts"],
               "min_centre_m_all": rep["safety"]["min_centre_m"],
               "events": self.breach_events},
            "stalls": {"resolved": len(self.stalls),
                       "resolved_max_s": max((s["for_s"] for s in self.stalls), default=0.0),
                       "episodes": self.stalls[:MAX_EVENTS]},
            "unresolved_deadlocks": sum(not s["flag"] and not s["resolved_after_end"]
                                        for s in stuck),
            "stuck_flagged_at_end": sum(bool(s["flag"]) for s in stuck),
            "stalled_at_end_resolved_after": sum(s["resolved_after_end"] for s in stuck),
            "extended_s": round(extended_s, 1),
            "stuck_at_end": stuck,
            "distance_m": round(sum(self.distance_m.values()), 1),
            "emulator": {"states": rep["states"], "backward": rep["backward"]["count"],
                         "behind_reported": rep["behind_reported"]["count"],
                         "behind": self.behind,
                         "teleport": rep["teleport"]},
            "cycle_wall_ms": {"p50": round(float(np.percentile(ms, 50)), 2),
                              "p99": round(float(np.percentile(ms, 99)), 2),
                              "max": round(float(ms.max()), 2)},
            "report_wall_s": round(self.report_s, 2),
            "crash": self.crash,
            "faults": self.faults,
            "wall_s": round(wall_s, 2),
        }


# -- the soak -------------------------------------------------------------------------------


def _behind_table(**extra) -> dict:
    """Commands behind the AGV (:meth:`Run._on_behind`), per kind and class."""
    return {k: {cls: {"count": 0, "holds": 0, "max_m": 0.0, **extra}
                for cls in ("under_command", "fault_driven")}
            for k in ("backward", "behind_reported")}


def totals(runs: list[dict]) -> dict:
    def s(key):
        return sum(r[key] for r in runs)

    safety = {cls: {k: sum(r["safety"][cls][k] for r in runs) for k in
                    ("collision_samples", "breach_samples", "collision_episodes",
                     "breach_episodes")} for cls in ("under_command", "fault_driven")}
    fb, faults = Counter(), Counter()
    behind = _behind_table()
    for r in runs:
        for k, by in r["emulator"]["behind"].items():
            for cls, v in by.items():
                t = behind[k][cls]
                t["count"] += v["count"]
                t["holds"] += v["holds"]
                t["max_m"] = max(t["max_m"], v["max_m"])
    for r in runs:
        fb.update(r["fallbacks"])
        faults.update(f["kind"] for f in r["faults"])
    return {
        "runs": len(runs), "agv_steps": s("agv_steps"),
        "simulated_s": round(sum(r["duration_s"] for r in runs), 1),
        "agvs_max": max((r["agvs"] for r in runs), default=0),
        "cycles": s("cycles"), "commands": s("commands"), "reports": s("reports"),
        "not_published": s("not_published"), "plans_not_validated": s("plans_not_validated"),
        "fallbacks": dict(fb.most_common()), "faults": dict(faults.most_common()),
        "faults_injected": s("faults_injected"), "recoveries": s("recoveries"),
        "collisions": safety["under_command"]["collision_episodes"]
        + safety["fault_driven"]["collision_episodes"],
        "collisions_under_command": safety["under_command"]["collision_episodes"],
        "separation_breaches_under_command": safety["under_command"]["breach_episodes"],
        "safety": safety,
        "unresolved_deadlocks": s("unresolved_deadlocks"),
        "stuck_flagged_at_end": s("stuck_flagged_at_end"),
        "stalled_at_end_resolved_after": s("stalled_at_end_resolved_after"),
        "extended_s": round(s("extended_s"), 1),
        "stalls_resolved": sum(r["stalls"]["resolved"] for r in runs),
        "stall_resolved_max_s": max((r["stalls"]["resolved_max_s"] for r in runs),
                                    default=0.0),
        "crashes": sum(r["crash"] is not None for r in runs),
        "seeds_with_collisions_under_command": [
            r["seed"] for r in runs if r["safety"]["under_command"]["collision_episodes"]],
        "seeds_with_breaches_under_command": [
            r["seed"] for r in runs if r["safety"]["under_command"]["breach_episodes"]],
        "seeds_with_unresolved_deadlocks": [r["seed"] for r in runs
                                            if r["unresolved_deadlocks"]],
        "seeds_with_crashes": [r["seed"] for r in runs if r["crash"] is not None],
        "commands_behind": behind,
        "seeds_with_holds_behind_reported_under_command": [
            r["seed"] for r in runs
            if r["emulator"]["behind"]["behind_reported"]["under_command"]["holds"]],
        "distance_km": round(sum(r["distance_m"] for r in runs) / 1e3, 1),
        "by_solver": dict(Counter(r["solver"] for r in runs)),
        "by_plant": dict(Counter(r["plant_kind"] + ":" + r["tasks"] for r in runs)),
    }


def _line(r: dict) -> str:
    s = r["safety"]
    u, f = s["under_command"], s["fault_driven"]
    return (f"seed {r['seed']:>10} {r['plant']:>14} {r['tasks']:>6} {r['agvs']:2d} AGVs "
            f"{r['solver']:>11} {r['duration_s']:6.0f} s: cycles {r['cycles']:4d}, "
            f"not published {r['not_published']:3d}, fallbacks {sum(r['fallbacks'].values()):4d}"
            f", faults {r['faults_injected']:3d}, collisions {u['collision_episodes']} under "
            f"command / {f['collision_episodes']} fault-driven, breaches "
            f"{u['breach_episodes']}/{f['breach_episodes']}, stalls resolved "
            f"{r['stalls']['resolved']}"
            + (f" (+{r['stalled_at_end_resolved_after']} after the end, in "
               f"{r['extended_s']:.0f} s run on)" if r.get("stalled_at_end_resolved_after")
               else "")
            + f", deadlocks {r['unresolved_deadlocks']} (+"
            f"{r['stuck_flagged_at_end']} flagged), "
            + ("CRASH " + r["crash"]["error"][:80] + ", " if r["crash"] else "")
            + f"wall {r['wall_s']:.0f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agv-steps", type=float, default=1e6,
                    help="run until this many AGV-steps (AGVs x simulated s / dt_s)")
    ap.add_argument("--quick", action="store_true",
                    help="short runs (260-360 s), 10000 AGV-steps unless --agv-steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solvers", default="greedy,highs+split,sa")
    ap.add_argument("--replay", default="", help="comma-separated run seeds: only those runs")
    ap.add_argument("--out", default="out/results/soak.json")
    a = ap.parse_args(argv)
    args = list(sys.argv[1:] if argv is None else argv)
    if a.quick and "--agv-steps" not in args:
        a.agv_steps = 1e4
    solvers = [s for s in a.solvers.split(",") if s]
    bad = [f"{s}: {solver_refusal(s)}" for s in solvers if solver_refusal(s)]
    if bad:
        raise SystemExit("unusable solver(s): " + "; ".join(bad))
    mode = {"solvers": solvers, "duration_s": (260, 360) if a.quick else (900, 2400),
            "fault_gap_s": (8.0, 25.0) if a.quick else (20.0, 90.0)}
    master = random.Random(a.seed)
    seeds = [int(s) for s in a.replay.split(",") if s]
    runs: list[dict] = []
    w0 = time.perf_counter()
    done = 0.0
    while (done < a.agv_steps) if not seeds else len(runs) < len(seeds):
        seed = seeds[len(runs)] if seeds else master.randrange(2**31)
        r = Run(seed, mode).go()
        runs.append(r)
        done += r["agv_steps"]
        print(_line(r), f"[{done:.0f} AGV-steps]", flush=True)
        tot = _write(a, args, mode, runs, time.perf_counter() - w0)  # after each run
    wall = time.perf_counter() - w0
    tot = _write(a, args, mode, runs, wall)
    print(f"total: {tot['runs']} runs, {tot['agv_steps']} AGV-steps "
          f"({tot['simulated_s']:.0f} simulated s), {tot['cycles']} cycles, "
          f"{tot['commands']} commands, {tot['faults_injected']} faults; collisions "
          f"{tot['collisions_under_command']} under command / "
          f"{tot['collisions'] - tot['collisions_under_command']} fault-driven; separation "
          f"breaches under command {tot['separation_breaches_under_command']}; unresolved "
          f"deadlocks {tot['unresolved_deadlocks']} (+{tot['stuck_flagged_at_end']} flagged; "
          f"{tot['stalled_at_end_resolved_after']} stalled at the end resolved after it, in "
          f"{tot['extended_s']:.0f} s run on); stalls resolved {tot['stalls_resolved']}; "
          f"not published {tot['not_published']}; "
          f"crashes {tot['crashes']}; wall {wall:.0f} s")
    print(f"wrote {a.out}")
    return 0


def _write(a, args, mode: dict, runs: list[dict], wall: float) -> dict:
    """The JSON so far; returns its totals."""
    tot = totals(runs)
    out = {"machine": machine(), "command": " ".join(["benchmarks/soak.py", *args]),
           "mode": {"quick": a.quick, "agv_steps_target": a.agv_steps, "seed": a.seed,
                    "replay": a.replay, **mode, "check_hz": CHECK_HZ,
                    "rates_hz": {"wide": list(RATE_RANGE_HZ), "wide_share": WIDE_RATE_P,
                                 "typical": list(TYPICAL_RATE_HZ)},
                    "stall_s": STALL_S, "tail_s": TAIL_S, "grace_s": GRACE_S,
                    "extend_s": EXTEND_S,
                    "untangle_s": UNTANGLE_S},
           "definitions": {
               "agv_steps": "AGVs x simulated seconds / dt_s, summed over runs",
               "collision": "two true bodies overlapping at a 10 Hz check (episode: a pair "
                            "from its first such check until a check without it)",
               "separation_breach": "two true centres closer than the safety distance",
               "under_command": f"neither body under a motion or identity fault nor within "
                                f"{GRACE_S:g} s after one (the planner's responsibility)",
               "commands_behind": "commands whose position at their receipt lies behind the "
                                  "AGV along its heading (more than 1 cm, within 0.3 m of "
                                  "its line): 'backward' behind its true pose, "
                                  "'behind_reported' behind the last pose it sent; "
                                  "'holds' of them hold commands (issue 15 item 2 asks "
                                  "for holds at or ahead of the last report; a moving "
                                  "command behind it can be a turn back, the report's "
                                  "heading being the old one); "
                                  f"under command: the AGV under no fault of its own, of "
                                  f"any kind, nor within {GRACE_S:g} s after one",
               "stall": f"an AGV with a task, still (< {STILL_M} m) for {STALL_S:g} s with "
                        "no fault of its own on or cleared in that time",
               "unresolved_deadlock": f"a stall still going at the end of a run (no fault "
                                      f"starts in the last {TAIL_S:g} s), not flagged by "
                                      "the planner (stale, bad input, task problem), and "
                                      f"still going after the run has gone on, fault-free, "
                                      f"for up to {EXTEND_S:g} s more"},
           "totals": tot, "wall_s": round(wall, 1), "runs": runs}
    write_json(Path(a.out), out)
    return tot


if __name__ == "__main__":
    raise SystemExit(main())
