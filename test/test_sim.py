"""Simulator and metrics: safety is measured independently and can fail.

Every run here goes through a recording controller, and each ``SimResult`` figure is
recomputed from that record alone (the snapshots the simulator handed out, the plans it got
back, the time each plan call took), without the simulator's own bookkeeping.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pytest

from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.core import CellGraph, Plan, RouteDatabase
from agv_fleet_manager.core.generators import warehouse_plant
from agv_fleet_manager.sim.figures import waiting_map
from agv_fleet_manager.sim.scenarios import separated_starts
from agv_fleet_manager.sim.simulator import OneShot, Simulator


class Recorder:
    """Forwards to a controller and records each snapshot, its plan and the call's wall time."""

    def __init__(self, controller):
        self.controller = controller
        self.name = controller.name
        self.calls: list[tuple] = []  # (snapshot, plan, wall seconds of the plan call)

    def plan(self, snapshot):
        t0 = time.perf_counter()
        plan = self.controller.plan(snapshot)
        self.calls.append((snapshot, plan, time.perf_counter() - t0))
        return plan


@dataclass
class Recount:
    """What a run measured, recomputed from a record."""

    cycles: int
    steps: int
    waiting_rate: float
    working_rate: float
    per_agv_waiting_rate: dict[str, float]
    waiting_s_per_cell: np.ndarray
    distance_m: float
    laps: int
    tasks_done: int
    deadlocks: int
    collisions: int
    near_misses: int
    min_distance_m: float
    latency_ms: dict[str, float]
    fallbacks: int
    rejections: int


def executed(rec: Recorder, config, duration_s: float) -> list[tuple]:
    """Per cycle: (snapshot, plan, the cells each AGV was in at each step of the plan that
    was executed: the first ``execute_steps``, fewer where the run ends)."""
    out = []
    for snap, plan, _ in rec.calls:
        left = int(round((duration_s - snap.time_s) / config.dt_s))
        out.append((snap, plan, plan.trajectories[:, : min(config.execute_steps, left) + 1]))
    return out


def rectangle(c, heading, length, width) -> list[tuple[float, float]]:
    """Corners of a body, counter-clockwise."""
    u = np.array([math.cos(heading), math.sin(heading)])
    w = np.array([-u[1], u[0]])
    return [tuple(c + sx * length / 2 * u + sy * width / 2 * w)
            for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]


def overlap_area(a, b) -> float:
    """Area (m²) of the intersection of convex polygons ``a`` and ``b`` (counter-clockwise):
    ``a`` clipped by each edge of ``b`` (Sutherland-Hodgman), then the shoelace formula.
    Independent of the separating-axis test the code uses."""
    def inside(p, e0, e1):
        return (e1[0] - e0[0]) * (p[1] - e0[1]) - (e1[1] - e0[1]) * (p[0] - e0[0]) >= 0

    def cut(p, q, e0, e1):
        d1 = (q[0] - p[0], q[1] - p[1])
        d2 = (e1[0] - e0[0], e1[1] - e0[1])
        den = d1[0] * d2[1] - d1[1] * d2[0]
        t = ((e0[0] - p[0]) * d2[1] - (e0[1] - p[1]) * d2[0]) / den
        return (p[0] + t * d1[0], p[1] + t * d1[1])

    poly = list(a)
    for k in range(len(b)):
        e0, e1 = b[k], b[(k + 1) % len(b)]
        out = []
        for m in range(len(poly)):
            p, q = poly[m - 1], poly[m]
            if inside(q, e0, e1):
                if not inside(p, e0, e1):
                    out.append(cut(p, q, e0, e1))
                out.append(q)
            elif inside(p, e0, e1):
                out.append(cut(p, q, e0, e1))
        poly = out
        if not poly:
            return 0.0
    return 0.5 * abs(sum(poly[m - 1][0] * poly[m][1] - poly[m][0] * poly[m - 1][1]
                         for m in range(len(poly))))


def pairs_within(p: np.ndarray, d: float):
    """Index pairs (i < j) of the points ``p`` closer than ``d``, and all pairwise distances."""
    dist = np.hypot(*(p[:, None, :] - p[None, :, :]).transpose(2, 0, 1))
    i, j = np.nonzero(np.triu(dist < d, 1))
    return set(zip(i.tolist(), j.tolist())), dist[np.triu_indices(len(p), 1)]


def recount(rec: Recorder, plant, cells, config, duration_s: float,
            goals: dict[str, str] | None = None, deadlock_timeout_s: float = 60.0,
            substeps: int = 4) -> Recount:
    """Recompute the run's figures from the record.

    An AGV has a task unless it has reached its one goal (``goals``: AGV id -> node, for a
    one-shot run) in an earlier step; an AGV with a task waits in a step in which its
    executed cell does not change. On the plant's loop fleet (no ``goals``) a lap is a move
    into the first node of the AGV's route. A deadlock is a standstill of an AGV with a task
    that lasts ``deadlock_timeout_s``. A collision (bodies overlapping, each facing its last
    move, at any of ``substeps`` points of a step, moving linearly) and a near miss (centres
    closer than the safety distance in the plane at one of those points) count once while
    the pair stays so.
    """
    dt = config.dt_s
    run = executed(rec, config, duration_s)
    ids = [a.agv_id for a in run[0][0].agvs]
    n = len(ids)
    if goals is None:
        route_of = {fe.agv_id: fe.route for fe in plant.fleet}
        lap_cell = np.array([cells.node_cell[plant.routes[route_of[i]].nodes[0]] for i in ids])
        goal_cell = np.full(n, -1)
    else:
        lap_cell = np.full(n, -1)
        goal_cell = np.array([cells.node_cell[goals[i]] for i in ids])
    arrived = np.zeros(n, dtype=bool)
    body = [plant.footprint(i) for i in ids]
    touch = max(f.diagonal_m for f in body)  # farther apart, bodies cannot overlap
    safety = config.safety_distance_m
    xy = cells.xy
    heading = np.zeros(n)
    waiting = np.zeros(n)
    working = np.zeros(n)
    busy = np.zeros(n)
    wait_cell = np.zeros(cells.num_cells)
    still_for = np.zeros(n, dtype=int)
    stalled = np.zeros(n, dtype=bool)
    limit = max(1, int(round(deadlock_timeout_s / dt)))
    moves = laps = deadlocks = collisions = near = steps = 0
    contact: set = set()
    close: set = set()
    min_d = math.inf
    for snap, _, cells_run in run:
        # The planner is told which AGVs have a task.
        assert [a.active for a in snap.agvs] == (~arrived).tolist()
        for s in range(1, cells_run.shape[1]):
            a, b = cells_run[:, s - 1], cells_run[:, s]
            active = ~arrived
            arrived = arrived | (b == goal_cell)
            steps += 1
            moved = a != b
            moves += int(moved.sum())
            laps += int((moved & (b == lap_cell)).sum())
            still = active & ~moved
            waiting += still
            working += active & moved
            busy += active
            np.add.at(wait_cell, a[still], dt)
            still_for = np.where(moved, 0, still_for + still)
            stalled &= ~moved
            new_stall = (still_for >= limit) & ~stalled
            deadlocks += int(new_stall.sum())
            stalled |= new_stall
            d = xy[b] - xy[a]
            heading = np.where(moved, np.arctan2(d[:, 1], d[:, 0]), heading)
            contact_now: set = set()
            close_now: set = set()
            for k in range(1, substeps + 1):
                p = xy[a] + k / substeps * (xy[b] - xy[a])
                nearby, dist = pairs_within(p, touch)
                contact_now |= {(i, j) for i, j in nearby if overlap_area(
                    rectangle(p[i], heading[i], body[i].length_m, body[i].width_m),
                    rectangle(p[j], heading[j], body[j].length_m, body[j].width_m)) > 1e-12}
                close_now |= pairs_within(p, safety - 1e-6)[0]
                min_d = min(min_d, float(dist.min()))
            collisions += len(contact_now - contact)
            near += len(close_now - close)
            contact, close = contact_now, close_now
    lat = np.array([plan.timing_s["total"] for _, plan, _ in run]) * 1000.0
    return Recount(
        cycles=len(run),
        steps=steps,
        waiting_rate=float(waiting.sum() / busy.sum()),
        working_rate=float(working.sum() / busy.sum()),
        per_agv_waiting_rate={i: float(w / b) for i, w, b in zip(ids, waiting, busy)},
        waiting_s_per_cell=wait_cell,
        distance_m=moves * config.cell_length_m,
        laps=laps,
        tasks_done=int(arrived.sum()),
        deadlocks=deadlocks,
        collisions=collisions,
        near_misses=near,
        min_distance_m=min_d,
        latency_ms={"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                    "max": float(lat.max())},
        fallbacks=sum(bool(plan.fallback) for _, plan, _ in run),
        rejections=sum(plan.validation is not None and not plan.validation.ok
                       for _, plan, _ in run),
    )


def check_against_record(r, rec: Recorder, plant, cells, config, duration_s: float,
                         **kw) -> Recount:
    """Every figure of ``r`` equals its recount from ``rec``, and each cycle starts where the
    previous one's executed plan left the fleet, further along the same path."""
    run = executed(rec, config, duration_s)
    # The schedule: one plan every period, at the period's start, until the run ends.
    assert [s.cycle for s, _, _ in run] == list(range(len(run)))
    assert [s.time_s for s, _, _ in run] == pytest.approx(
        [c * config.period_s for c in range(len(run))])
    assert len(run) == math.ceil(duration_s / config.period_s - 1e-9)
    for (snap, plan, cells_run), (nxt, _, _) in zip(run, run[1:]):
        assert plan.agv_ids == tuple(a.agv_id for a in snap.agvs) == \
            tuple(a.agv_id for a in nxt.agvs)
        assert [a.path_ahead[0] for a in snap.agvs] == cells_run[:, 0].tolist()
        # Cycle c + 1 starts at the cells that cycle c's plan reached after execute_steps.
        assert [a.path_ahead[0] for a in nxt.agvs] == cells_run[:, -1].tolist()
        for a, row, a1 in zip(snap.agvs, cells_run.tolist(), nxt.agvs):
            entered = tuple(c for p, c in zip(row, row[1:]) if c != p)
            assert entered == a.path_ahead[1 : 1 + len(entered)]  # along its path
            m = len(entered)
            k = min(len(a.path_ahead) - m, len(a1.path_ahead))
            assert a1.path_ahead[:k] == a.path_ahead[m : m + k]  # and the path goes on
    got = recount(rec, plant, cells, config, duration_s, **kw)
    assert r.cycles == got.cycles
    assert r.duration_s == pytest.approx(got.steps * config.dt_s) == pytest.approx(duration_s)
    assert r.waiting_rate == pytest.approx(got.waiting_rate)
    assert r.working_rate == pytest.approx(got.working_rate)
    assert r.per_agv_waiting_rate == pytest.approx(got.per_agv_waiting_rate)
    np.testing.assert_allclose(r.waiting_s_per_cell, got.waiting_s_per_cell)
    assert r.distance_m == pytest.approx(got.distance_m)
    assert r.throughput_laps_per_h == pytest.approx(got.laps / duration_s * 3600.0)
    assert r.tasks_done == got.tasks_done
    assert r.throughput_tasks_per_h == pytest.approx(got.tasks_done / duration_s * 3600.0)
    assert r.deadlocks == got.deadlocks
    assert r.collisions == got.collisions
    assert r.near_misses == got.near_misses
    # The simulator looks only at pairs near each other: none nearer than the safety
    # distance may read as infinitely far.
    if not (math.isinf(r.min_distance_m) and got.min_distance_m > config.safety_distance_m):
        assert r.min_distance_m == pytest.approx(got.min_distance_m)
    assert r.latency_ms == pytest.approx(got.latency_ms)
    assert r.fallbacks == got.fallbacks
    assert r.validator_rejections == got.rejections
    # The latency a plan reports is time spent inside the plan call, and the run took them all.
    for _, plan, wall in rec.calls:  # the cycle adds the validation time to the total
        assert 0.0 < plan.timing_s["total"] - plan.timing_s["validate"] <= wall
    assert r.wall_s >= sum(wall for _, _, wall in rec.calls)
    return got


@pytest.mark.parametrize("name", ["conventional", "highs", "sa"])
def test_short_run_is_safe_and_measured(paper_plant, paper_cells, config, name):
    rec = Recorder(make_controller(name, paper_plant, paper_cells, config, seed=0))
    r = Simulator(paper_plant, paper_cells, config, rec, substeps=4).run(120)
    got = check_against_record(r, rec, paper_plant, paper_cells, config, 120)
    assert r.controller == name
    assert r.collisions == 0 and r.near_misses == 0
    assert r.validator_rejections == 0
    # Something to compare: the fleet moved, waited somewhere, and finished laps.
    assert got.distance_m > 0 and got.waiting_s_per_cell.sum() > 0 and got.laps > 0


class Reckless:
    """Drives every AGV at full speed whatever is ahead: a controller whose plans the cycle's
    validator must stop."""

    name = "reckless"

    def __init__(self, K):
        self.K = K

    def plan(self, snap):
        t0 = time.perf_counter()
        traj = np.array([list(a.path_ahead[: self.K + 1]) for a in snap.agvs])
        return Plan(snap.cycle, tuple(a.agv_id for a in snap.agvs), traj,
                    np.full(len(traj), self.K), 0.0, self.name, "", None,
                    {"total": time.perf_counter() - t0})


def test_reckless_plans_are_never_executed(paper_plant, paper_cells, config):
    """Every cycle goes through the one validator and fallback ladder, in the simulator as
    in the node: a controller that drives into others is rejected, and nobody collides."""
    r = Simulator(paper_plant, paper_cells, config, Reckless(config.horizon_steps),
                  substeps=4).run(300)
    assert r.validator_rejections > 0 and r.fallbacks >= r.validator_rejections
    assert r.collisions == 0 and r.near_misses == 0


def test_safety_meter_detects_contact_and_near_misses(paper_plant, paper_cells, config):
    """The simulator's own safety measurement, fed motion directly (no planner): two AGVs
    driven into each other along the circumference are one contact episode; a pair that
    stays one cell closer than the safety distance is a near miss."""
    from agv_fleet_manager.sim.simulator import SafetyMeter

    meter = SafetyMeter(paper_cells, config, [paper_plant.params.footprint] * 2, substeps=4)
    loop = RouteDatabase(paper_cells).loop("circumference")
    contact, near = set(), set()
    # b four cells (2 m) ahead of a; a catches up one cell (0.5 m) per step while b stands
    a0, b = 0, 4
    got = []
    for k in range(3):
        prev = np.array([loop[a0 + k], loop[b]])
        new = np.array([loop[a0 + k + 1], loop[b]])
        got.append(meter.check(prev, new, contact, near))
    (c1, n1, _, g1), (c2, n2, d2, g2), (c3, n3, d3, g3) = got
    assert (c1, n1) == (0, 0) and g1 == pytest.approx(0.5)  # 1.5 m: at the safety distance
    assert (c2, n2) == (0, 1) and d2 == pytest.approx(1.0)  # 1.0 m: too close, no contact
    assert g2 == pytest.approx(0.0, abs=1e-9)  # nose to tail, touching
    assert (c3, n3) == (1, 0) and d3 == pytest.approx(0.5)  # 0.5 m < 1 m bodies: contact
    assert g3 == 0.0
    # the same episode goes on: not counted again
    still = np.array([loop[a0 + 3], loop[b]])
    assert meter.check(still, still, contact, near)[:2] == (0, 0)


def test_deadlock_counting(paper_plant, paper_cells, config):
    class Frozen(Reckless):
        name = "frozen"

        def plan(self, snap):
            t0 = time.perf_counter()
            traj = np.array([[a.cell] * (self.K + 1) for a in snap.agvs])
            return Plan(snap.cycle, tuple(a.agv_id for a in snap.agvs), traj,
                        np.zeros(len(traj), int), 0.0, self.name, "", None,
                        {"total": time.perf_counter() - t0})

    rec = Recorder(Frozen(config.horizon_steps))
    r = Simulator(paper_plant, paper_cells, config, rec, deadlock_timeout_s=30,
                  substeps=4).run(90)
    check_against_record(r, rec, paper_plant, paper_cells, config, 90, deadlock_timeout_s=30)
    assert r.deadlocks == 10
    assert r.waiting_rate == 1.0


def test_one_shot_tasks_are_counted_and_done_agvs_are_not_busy(config):
    """Task routes: each AGV drives to one goal and is then done (inactive, neither waiting
    nor working); some are blocked for good by AGVs parked on their way (no detours)."""
    plant = warehouse_plant(4, 4, 4, 2)
    cells = CellGraph(plant, config.cell_length_m)
    starts = separated_starts(plant, 8, 2.0, seed=2)
    goals = dict(zip(starts, reversed(list(starts.values()))))
    rec = Recorder(make_controller("greedy", plant, cells, config))
    r = Simulator(plant, cells, config, rec, starts=starts, tasks=OneShot(goals),
                  substeps=4).run(300)
    got = check_against_record(r, rec, plant, cells, config, 300, goals=goals)
    assert r.collisions == 0 and r.near_misses == 0
    assert 0 < got.tasks_done < len(starts) and got.deadlocks > 0


def test_waiting_map_png(tmp_path, paper_plant, paper_cells, config):
    ctl = make_controller("conventional", paper_plant, paper_cells, config)
    r = Simulator(paper_plant, paper_cells, config, ctl).run(60)
    out = waiting_map(paper_cells, r.waiting_s_per_cell, tmp_path / "w.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
