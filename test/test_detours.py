"""Detours and deadlock resolution (issue 7, part 3) on small generated plants."""

from __future__ import annotations

import dataclasses

import dimod
import numpy as np
import pytest

from agv_fleet_manager.control.detours import DetourPolicy, DetourSearch
from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.core import (
    AgvSnapshot,
    CellGraph,
    FleetSnapshot,
    PlanningConfig,
    PlanValidator,
    build_problem,
    plant_from_dict,
)
from agv_fleet_manager.core.generators import warehouse_plant
from agv_fleet_manager.sim.scenarios import separated_starts
from agv_fleet_manager.sim.simulator import OneShot, RandomGoals, Simulator
from agv_fleet_manager.solvers import get_backend

from .conftest import SHARED

# One cell per metre, one AGV per cell, no swaps (the MovingAI convention).
GRID = PlanningConfig(dt_s=1.0, speed_mps=1.0, horizon_s=3.0, period_s=1.0,
                      safety_distance_m=1.0, merge_zones=False)


def corridor(length: int = 7, side_at: int | None = 3, side_len: float = 1.0):
    """A two-way corridor c0..c{length-1} (1 m lanes) with an optional siding ``s`` beside
    ``c{side_at}``."""
    nodes = [{"id": f"c{k}", "x": float(k), "y": 0.0} for k in range(length)]
    lanes = [{"from": f"c{k}", "to": f"c{k + 1}", "two_way": True} for k in range(length - 1)]
    if side_at is not None:
        nodes.append({"id": "s", "x": float(side_at), "y": side_len})
        lanes.append({"from": f"c{side_at}", "to": "s", "two_way": True})
    return plant_from_dict({"name": "corridor", "nodes": nodes, "lanes": lanes,
                            "params": {"agv_length_m": 0.5}})


def one_shot(plant, cfg, starts, goals, detours, backend="highs+split", duration=120.0):
    cells = CellGraph(plant, cfg.cell_length_m)
    ctl = make_controller(backend, plant, cells, cfg)
    sim = Simulator(plant, cells, cfg, ctl, deadlock_timeout_s=30.0, starts=starts,
                    tasks=OneShot(goals), detours=detours)
    res = sim.run(duration, until=lambda: all(a.done for a in sim.agvs))
    return sim, res


@pytest.mark.parametrize("cfg", [GRID, PlanningConfig(merge_zones=False)],
                         ids=["grid", "paper-cells"])
def test_head_on_standoff_in_two_way_corridor_is_resolved(cfg):
    plant = corridor(7, 3, side_len=1.0 if cfg is GRID else 2.0)
    starts, goals = {"a": "c0", "b": "c6"}, {"a": "c6", "b": "c0"}
    sim, res = one_shot(plant, cfg, starts, goals, DetourPolicy())
    assert all(a.done for a in sim.agvs), [(a.agv_id, a.cell) for a in sim.agvs]
    assert res.collisions == 0 and res.near_misses == 0
    assert res.validator_rejections == 0 and res.fallbacks == 0
    goal_cell = {k: sim.cells.node_cell[v] for k, v in goals.items()}
    assert all(a.cell == goal_cell[a.agv_id] for a in sim.agvs)
    # one of them used the siding, so the pair took longer than the corridor alone
    assert max(sim.last_arrival.values()) > 6


def test_without_detours_the_standoff_stays():
    plant = corridor(7, 3)
    sim, res = one_shot(plant, GRID, {"a": "c0", "b": "c6"}, {"a": "c6", "b": "c0"}, None,
                        duration=60.0)
    assert not any(a.done for a in sim.agvs)
    assert res.deadlocks == 2
    assert res.collisions == 0


@pytest.mark.parametrize("backend", ["highs", "highs+split"])
def test_parked_agv_on_the_path_moves_aside_and_returns(backend):
    plant = corridor(7, 3)
    starts, goals = {"a": "c0", "p": "c3"}, {"a": "c6", "p": "c3"}
    sim, res = one_shot(plant, GRID, starts, goals, DetourPolicy(), backend=backend)
    assert all(a.done for a in sim.agvs)
    cell = {a.agv_id: a.cell for a in sim.agvs}
    assert cell == {"a": sim.cells.node_cell["c6"], "p": sim.cells.node_cell["c3"]}
    assert sim.last_arrival["p"] > 0  # it left its goal and came back
    assert res.tasks_done == 2  # coming back is not a new task
    assert res.collisions == 0 and res.validator_rejections == 0
    # without detours the parked AGV is a wall
    sim, _ = one_shot(plant, GRID, starts, goals, None, backend=backend, duration=60.0)
    assert [a.agv_id for a in sim.agvs if a.done] == ["p"]


def test_parked_agv_is_bypassed_on_a_loop():
    """A parked AGV on the shortest path of another, with a longer way round: the penalised
    re-route or a push; either way both end at their goals."""
    nodes = [{"id": f"{x},{y}", "x": float(x), "y": float(y)} for x in range(5) for y in (0, 1)]
    lanes = [{"from": f"{x},{y}", "to": f"{x + 1},{y}", "two_way": True}
             for x in range(4) for y in (0, 1)]
    lanes += [{"from": "0,0", "to": "0,1", "two_way": True},
              {"from": "4,0", "to": "4,1", "two_way": True}]
    plant = plant_from_dict({"name": "loop", "nodes": nodes, "lanes": lanes,
                             "params": {"agv_length_m": 0.5}})
    starts, goals = {"a": "0,0", "p": "2,0"}, {"a": "4,0", "p": "2,0"}
    sim, res = one_shot(plant, GRID, starts, goals, DetourPolicy(move_aside=False))
    assert all(a.done for a in sim.agvs)
    assert res.collisions == 0 and res.validator_rejections == 0
    assert sim.last_arrival["a"] < 30.0


def test_detour_candidates_cells_and_weights():
    plant = corridor(7, 3)
    cells = CellGraph(plant, 1.0)
    dp = DetourSearch(cells)
    c = cells.node_cell
    goal = c["c6"]
    primary = dp.shortest(c["c3"], goal)
    dets = dp.alternatives(c["c3"], goal, primary[1], DetourPolicy(), None)
    assert sorted(d[1] for d in dets) == sorted([c["c2"], c["s"]])
    assert all(d[0] == c["c3"] and d[-1] == goal for d in dets)
    snap = FleetSnapshot((AgvSnapshot("a", primary, detours=tuple(d[:4] for d in dets),
                                      path_gains=(dp.gains(primary, goal),
                                                  *(dp.gains(d[:4], goal) for d in dets))),))
    p = build_problem(cells, snap, GRID)
    assert p.has_detours
    # hold + 3 along the corridor + 3 per detour
    assert p.num_variables == 1 + 3 + 3 + 3
    assert p.positions[0].tolist() == [c["c3"]] * 4
    via_s = [a for a in range(p.num_variables) if p.positions[a, 1] == c["s"]]
    assert [p.cand_advance[a] for a in via_s] == [1, 2, 3]
    # gains (-1, 0, +1) averaged over the three steps: (-1-1-1)/3, (-1+0+0)/3, (-1+0+1)/3
    assert np.allclose(p.weights[via_s], [-1.0, -1 / 3, 0.0])
    assert np.allclose(p.weights[1:4], [1.0, 5 / 3, 2.0])  # straight on: 1, (1+2+2)/3, 2
    labels = {p.var(a) for a in range(p.num_variables)}
    assert len(labels) == p.num_variables  # QUBO labels stay unique


def test_without_alternatives_the_problem_is_the_papers(paper_cells, config):
    from agv_fleet_manager.core import RouteDatabase

    loop = RouteDatabase(paper_cells).loop("circumference")
    snap = FleetSnapshot((AgvSnapshot("a", loop[:12], priority=2.0),
                          AgvSnapshot("b", loop[30:40])))
    p = build_problem(paper_cells, snap, config)
    assert not p.has_detours
    assert p.weights.tolist() == (p.cand_advance * p.priority[p.cand_agv]).tolist()
    assert [p.var(a)[1] for a in range(p.num_variables)] == p.cand_advance.tolist()
    # the simulator without a policy sends no alternatives
    plant = warehouse_plant(4, 4, 4, 2)
    cells = CellGraph(plant, config.cell_length_m)
    starts = separated_starts(plant, 6, 2.0, seed=1)
    picks = sorted(n for n, d in plant.graph.nodes(data=True) if d["pick"])
    sim = Simulator(plant, cells, config, make_controller("greedy", plant, cells, config),
                    starts=starts, tasks=RandomGoals(picks, 0))
    assert not any(a.has_alternatives for a in sim.snapshot(0, 0.0).agvs)


def test_snapshot_rejects_bad_detours():
    with pytest.raises(ValueError, match="must start at its cell"):
        FleetSnapshot((AgvSnapshot("a", (1, 2), detours=((3, 4),)),))
    with pytest.raises(ValueError, match="one entry per path"):
        FleetSnapshot((AgvSnapshot("a", (1, 2), detours=((1, 4),), path_gains=((0, 1),)),))
    with pytest.raises(ValueError, match="one per cell"):
        FleetSnapshot((AgvSnapshot("a", (1, 2, 3), path_gains=((0, 1),)),))
    with pytest.raises(ValueError, match="wait_gain"):
        DetourPolicy(wait_gain=-1)


def _two_way_warehouse():
    """A small generated warehouse with every aisle made two-way (0.5 m AGVs)."""
    plant = warehouse_plant(4, 4, 3, 1)
    g = plant.graph
    for u, v in list(g.edges):
        g.add_edge(v, u, **g.edges[u, v])
    return dataclasses.replace(plant, params=dataclasses.replace(plant.params,
                                                                 agv_length_m=0.5))


def _dense_detour_snapshot(seed: int, n: int):
    """A generated warehouse made two-way, AGVs with detours and random priorities."""
    plant = _two_way_warehouse()
    cells = CellGraph(plant, 1.0)
    dp = DetourSearch(cells)
    rng = np.random.default_rng(seed)
    occupied = rng.choice(cells.num_cells, size=n, replace=False)
    mask = np.zeros(cells.num_cells, bool)
    mask[occupied] = True
    agvs = []
    for k, c in enumerate(occupied):
        goal = int(rng.integers(cells.num_cells))
        ahead = dp.shortest(int(c), goal, limit=6)
        blocked = mask.copy()
        blocked[c] = False
        pen = dp.penalised_tree(goal, blocked, 20.0)
        dets = tuple(d[:4] for d in dp.alternatives(int(c), goal, ahead[1] if len(ahead) > 1
                                                    else None, DetourPolicy(), pen, depth=3))
        agvs.append(AgvSnapshot(f"a{k}", ahead, priority=float(rng.uniform(0.5, 2.0)),
                                detours=dets, path_gains=(dp.gains(ahead, goal, pen[0]),
                                                          *(dp.gains(d, goal, pen[0])
                                                            for d in dets))))
    return cells, FleetSnapshot(tuple(agvs))


@pytest.mark.parametrize("seed", range(4))
def test_split_and_monolithic_agree_with_detours_and_plans_validate(seed):
    cells, snap = _dense_detour_snapshot(seed, 18)
    p = build_problem(cells, snap, GRID)
    assert p.has_detours and len(p.conflicts) > 0
    mono = get_backend("highs").solve(p, time_limit_s=10, seed=0)
    split = get_backend("highs+split", workers=1).solve(p, time_limit_s=10, seed=0)
    assert mono.feasible and split.feasible and mono.optimal
    assert split.objective == pytest.approx(mono.objective, abs=1e-6)
    greedy = get_backend("greedy").solve(p, time_limit_s=10, seed=0)
    assert greedy.feasible and greedy.objective <= mono.objective + 1e-9
    v = PlanValidator(cells, GRID.safety_distance_m, GRID.speed_mps, GRID.dt_s)
    for r in (mono, split, greedy):
        assert v.validate(snap, p.trajectories(r.choice)).ok


@pytest.mark.parametrize("seed", range(3))
def test_qubo_ground_state_is_ilp_optimum_with_negative_gains(seed):
    """Detour gains can be negative; the penalty bound must still hold (brute force)."""
    cells, snap = _dense_detour_snapshot(100 + seed, 3)
    keep = tuple(AgvSnapshot(a.agv_id, a.path_ahead[:3], priority=a.priority,
                             detours=tuple(d[:3] for d in a.detours[:2]),
                             path_gains=tuple(gg[:3] for gg in a.path_gains[:3]))
                 for a in snap.agvs)
    cfg = dataclasses.replace(GRID, horizon_s=2.0, period_s=1.0)
    p = build_problem(cells, FleetSnapshot(keep), cfg)
    assert p.num_variables <= 22
    best = dimod.ExactSolver().sample(p.bqm()).first
    choice = p.choice_from_sample(best.sample)
    assert choice is not None and p.is_feasible(choice)
    opt = get_backend("highs").solve(p, time_limit_s=10, seed=0)
    assert p.objective(choice) == pytest.approx(opt.objective, abs=1e-6)
    assert best.energy == pytest.approx(-opt.objective, abs=1e-6)


def test_lifelong_two_way_warehouse_keeps_finishing_tasks():
    """A dense two-way warehouse: with detours the fleet keeps delivering and never stalls
    for good; every published plan passed the validator."""
    plant = _two_way_warehouse()
    cells = CellGraph(plant, 1.0)
    picks = sorted(n for n, d in plant.graph.nodes(data=True) if d["pick"])
    starts = separated_starts(plant, 12, 1.0, seed=3)
    out, sims = {}, {}
    for label, pol in (("on", DetourPolicy()), ("off", None)):
        sims[label] = sim = Simulator(plant, cells, GRID,
                                      make_controller("highs+split", plant, cells, GRID),
                                      deadlock_timeout_s=30.0, starts=starts,
                                      tasks=RandomGoals(picks, 0), detours=pol)
        out[label] = sim.run(300.0)
        assert out[label].collisions == 0 and out[label].validator_rejections == 0
    assert out["on"].tasks_done > out["off"].tasks_done
    assert not any(a.still_steps >= 30 for a in sims["on"].agvs)  # nobody stuck at the end


def test_wait_for_graph_and_who_gives_way():
    from agv_fleet_manager.control.detours import standoffs, waits_for

    # 0 and 1 head-on; 2 waits for 3, which is parked; 4 waits for 0 (a chain, no cycle)
    cells_now = np.array([10, 11, 20, 21, 9])
    paths = [(10, 11, 12), (11, 10, 9), (20, 21, 22), (21,), (9, 10, 11)]
    waiting = np.array([True, True, True, False, True])
    blocker = waits_for(cells_now, paths, waiting)
    assert blocker.tolist() == [1, 0, 3, -1, 0]
    parked = np.array([False, False, False, True, False])
    prio = np.array([2.0, 1.0, 1.0, 0.5, 3.0])
    assert sorted(standoffs(blocker, prio, parked)) == [(1, 0), (3, 2)]
    assert standoffs(blocker, prio, parked, yield_parked=False) == [(1, 0)]
    prio[:2] = [1.0, 2.0]  # the other one gives way now
    assert (0, 1) in standoffs(blocker, prio, parked)
    # a cycle of three: the lowest gives way to the one waiting for it
    blocker = np.array([1, 2, 0])
    assert standoffs(blocker, np.array([3.0, 1.0, 2.0]), np.zeros(3, bool)) == [(1, 0)]
    # a parked AGV does not give way to one it once made leave its goal
    blocker = np.array([1, 0, 3, -1, 0])
    without = standoffs(blocker, prio, parked)
    assert (3, 2) in without
    assert standoffs(blocker, prio, parked, keep={(2, 3)}) == [p for p in without
                                                              if p != (3, 2)]


@pytest.mark.parametrize("pushed", [False, True])
def test_agv_back_from_giving_way_does_not_push_out_the_one_it_gave_way_to(pushed):
    """y left its goal c1 for w (now parked at c3) and drives home through c3: w gives way
    to it only if w never made it leave (else each pushes the other out in turn)."""
    plant = corridor(7, 3)
    cells = CellGraph(plant, 1.0)
    ctl = make_controller("greedy", plant, cells, GRID)
    sim = Simulator(plant, cells, GRID, ctl, starts={"w": "c3", "y": "c5"},
                    tasks=OneShot({"w": "c3", "y": "c1"}), detours=DetourPolicy())
    w, y = sim.agvs
    assert w.done and not y.done
    y.aside, y.still_steps = True, 5
    if pushed:
        y.pushed_by.add(0)
    occ = np.zeros(cells.num_cells, dtype=bool)
    occ[[w.cell, y.cell]] = True
    sim.manager.coordinator._resolve_standoffs(occ)
    if pushed:
        assert w.yield_to is None and w.done
    else:
        assert w.yield_to == 1 and w.path[-1] == cells.node_cell["s"]
    # after waiting keep_pusher_steps the rule lapses (y may have no way round)
    y.still_steps = DetourPolicy().keep_pusher_steps
    sim.manager.coordinator._resolve_standoffs(occ)
    assert w.yield_to == 1


def test_refuge_is_off_the_other_route_and_respects_the_check():
    from agv_fleet_manager.control.detours import refuge_path

    plant = corridor(7, 3)
    cells = CellGraph(plant, 1.0)
    dp = DetourSearch(cells)
    c = cells.node_cell
    avoid = np.zeros(cells.num_cells, bool)
    avoid[[c[f"c{k}"] for k in range(7)]] = True  # the other's route: the whole corridor
    impassable = np.zeros(cells.num_cells, bool)
    impassable[c["c1"]] = True  # the other AGV
    assert refuge_path(dp, c["c2"], avoid, impassable) == (c["c2"], c["c3"], c["s"])
    # a refuge the check refuses is skipped; with none accepted the nearest is taken
    assert refuge_path(dp, c["c2"], avoid, impassable, ok=lambda v: False, max_checks=1) == (
        c["c2"], c["c3"], c["s"])
    impassable[c["c3"]] = True
    assert refuge_path(dp, c["c2"], avoid, impassable) is None


@pytest.mark.skipif(not (SHARED / "movingai/warehouse-10-20-10-2-1-random-1.scen").exists(),
                    reason="shared MovingAI files not present")
def test_movingai_one_shot_small_all_reach_with_detours(tmp_path):
    """The first 60 agents of the MovingAI warehouse scenario: all reach their goals with
    detours, collision-free; without, some stay stuck behind parked ones."""
    from benchmarks.movingai import main

    m = SHARED / "movingai"
    args = ["--map", str(m / "warehouse-10-20-10-2-1.map"), "--scen",
            str(m / "warehouse-10-20-10-2-1-random-1.scen"), "--agents", "60",
            "--backend", "highs+split", "--max-time", "400"]
    on = main([*args, "--out", str(tmp_path / "on.json")])
    assert on["success"] == 60 and on["collisions"] == 0 and on["near_misses"] == 0
    assert on["validator_rejections"] == 0 and on["makespan"] is not None
    off = main([*args, "--detours", "off", "--out", str(tmp_path / "off.json")])
    assert off["success"] < 60 and off["unresolved_deadlocks"] > 0


LIFELONG_MAP = """type octile
height 7
width 12
map
............
.@@@@.@@@@@.
............
.@@@@@.@@@@.
............
.@@@.@@@@@@.
............
"""


def test_movingai_lifelong_mode_keeps_finishing_tasks(tmp_path):
    """The benchmark's lifelong mode on a small map of our own: new goals on every arrival,
    tasks keep being done, collision-free, and the report lists it as lifelong."""
    from benchmarks import report
    from benchmarks.movingai import main

    (tmp_path / "m.map").write_text(LIFELONG_MAP)
    free = [(x, y) for y, row in enumerate(LIFELONG_MAP.splitlines()[4:])
            for x, ch in enumerate(row) if ch == "."]
    lines = ["version 1"] + [f"0\tm.map\t12\t7\t{x}\t{y}\t{x}\t{y}\t0" for x, y in free[::4]]
    (tmp_path / "m.scen").write_text("\n".join(lines) + "\n")
    res = tmp_path / "results"
    r = main(["--map", str(tmp_path / "m.map"), "--scen", str(tmp_path / "m.scen"),
              "--agents", "10", "--mode", "lifelong", "--backend", "highs+split",
              "--max-time", "150", "--out", str(res / "movingai_lifelong_small.json")])
    assert r["mode"] == "lifelong" and r["simulated_s"] == 150
    assert r["tasks_done"] >= 20 and r["throughput_tasks_per_h"] > 0
    assert r["collisions"] == 0 and r["near_misses"] == 0 and r["validator_rejections"] == 0
    assert r["success"] is None and r["unresolved_deadlocks"] == 0
    md = "\n".join(report._movingai(res))
    assert "Lifelong" in md and "movingai_lifelong_small" in md


def test_penalised_re_routes_per_cycle_are_limited_and_unchanged_ones_reused():
    """A fleet that stands still (every AGV waiting) must not cost one tree over the whole
    plant per AGV per cycle: at most ``penalised_per_cycle`` are computed, an AGV without
    one first, then the oldest; a tree whose inputs are the same is reused without counting,
    and is the tree a fresh computation gives."""
    from agv_fleet_manager.control.coordination import Coordinator
    from agv_fleet_manager.control.vehicle import Vehicle

    plant = _two_way_warehouse()
    cells = CellGraph(plant, 1.0)
    dp = DetourSearch(cells)
    rng = np.random.default_rng(5)
    where = [int(c) for c in rng.choice(cells.num_cells, size=6, replace=False)]
    goals = []
    for c in where:
        goal = int(rng.integers(cells.num_cells))
        while goal in where or not np.isfinite(dp.distance(c, goal)):
            goal = int(rng.integers(cells.num_cells))
        goals.append(goal)

    def fleet(limit):
        vs = [Vehicle(f"a{k}", path=dp.shortest(c, g), cell=c, still_steps=5)
              for k, (c, g) in enumerate(zip(where, goals))]
        co = Coordinator(cells, GRID, DetourPolicy(penalised_per_cycle=limit, escapes=False,
                                                   maneuver_after_steps=0), vs,
                         lambda v, t: None)
        made = []
        real = co.dp.penalised_tree
        co.dp.penalised_tree = lambda g, b, p: made.append(g) or real(g, b, p)
        return co, vs, made

    co, vs, made = fleet(2)
    got = []
    for cycle in range(4):
        made.clear()
        co.snapshot(cycle, float(cycle))
        got.append(sorted(made))
    assert [len(g) for g in got] == [2, 2, 2, 0]  # then all six are reused
    assert sorted(got[0] + got[1] + got[2]) == sorted(goals)
    free, _, made0 = fleet(0)  # no limit: all six at once, the same trees
    free.snapshot(0, 0.0)
    assert len(made0) == 6
    for v, w in zip(vs, free.vehicles):
        assert np.array_equal(v.pen[1][0], w.pen[1][0])
    vs[0].still_steps = 0  # it moves: the still cells change, every other tree is out of date
    old = sorted((v.pen_step, k) for k, v in enumerate(vs) if k > 0)
    made.clear()
    co.snapshot(4, 4.0)
    assert len(made) == 2
    assert {k for k, v in enumerate(vs) if v.pen_step == co._step} == {k for _, k in old[:2]}
    assert all(v.pen is not None and v.pen[0] == v.path[-1] for v in vs[1:])  # kept


def test_the_goal_trees_kept_are_bounded_and_a_dropped_one_comes_back_the_same(paper_cells):
    """At most the cache's limit of goal trees is kept (least recently asked for dropped
    first); a dropped tree is computed again, the same."""
    dp = DetourSearch(paper_cells)
    dp._tree_limit = 3
    first = {g: dp.tree(g) for g in (0, 5, 9)}
    dp.tree(0)  # 0 is now the most recent: 5 goes first
    dp.tree(12)
    assert list(dp._trees) == [9, 0, 12]
    again = dp.tree(5)
    assert np.array_equal(again[0], first[5][0]) and np.array_equal(again[1], first[5][1])
    assert list(dp._trees) == [0, 12, 5]
    assert DetourSearch(paper_cells)._tree_limit >= 8
