"""Coordinated maneuvers (issue 7, part 3): joint plans for knots of AGVs, and their safe
execution as an action dependency graph, checked against a plain step-by-step checker."""

from __future__ import annotations

import numpy as np
import pytest

from agv_fleet_manager.control.coordination import Coordinator
from agv_fleet_manager.control.detours import DetourPolicy, DetourSearch
from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.control.maneuver import Maneuver, joint_plan, plan_is_valid, region
from agv_fleet_manager.core import CellGraph, PlanningConfig
from agv_fleet_manager.core.movingai import load_movingai_map
from agv_fleet_manager.sim.simulator import OneShot, Simulator

from .test_detours import GRID, corridor


def _setup(plant):
    cells = CellGraph(plant, GRID.cell_length_m)
    return cells, DetourSearch(cells)


def same_cell(c):  # separation of one cell: only the cell itself is taken
    return [c]


def check_plan(cells, paths, starts, goals):
    """Independent checker: legal steps, one AGV per cell, no swaps, starts and goals."""
    moves = cells.directed_moves
    T = len(paths[0])
    assert all(len(p) == T for p in paths)
    assert [p[0] for p in paths] == list(starts)
    assert [p[-1] for p in paths] == list(goals)
    for t in range(T):
        now = [p[t] for p in paths]
        assert len(set(now)) == len(now), f"two AGVs in one cell at t={t}: {now}"
        if t:
            for i, p in enumerate(paths):
                assert p[t] == p[t - 1] or (p[t - 1], p[t]) in moves, (i, t, p[t - 1], p[t])
                for j, q in enumerate(paths):
                    if i != j and p[t] != p[t - 1]:
                        assert not (q[t - 1] == p[t] and q[t] == p[t - 1]), f"swap at t={t}"


def test_head_on_pair_swaps_by_the_siding():
    cells, dp = _setup(corridor(7, 3))
    n = cells.node_cell
    starts, goals = [n["c0"], n["c6"]], [n["c6"], n["c0"]]
    inside = np.ones(cells.num_cells, dtype=bool)
    paths = joint_plan(dp.successors, same_cell, inside, starts, goals, t_max=60)
    assert paths is not None
    check_plan(cells, paths, starts, goals)
    assert any(n["s"] in p for p in paths)  # one of them waits in the siding
    assert plan_is_valid(paths, same_cell, dp.successors)


def test_region_is_a_wall_for_the_search():
    cells, dp = _setup(corridor(7, 3))
    n = cells.node_cell
    inside = np.ones(cells.num_cells, dtype=bool)
    inside[n["s"]] = False  # without the siding a head-on pair cannot pass
    assert joint_plan(dp.successors, same_cell, inside, [n["c0"], n["c6"]],
                      [n["c6"], n["c0"]], t_max=60, tries=20) is None
    ball = region(dp.successors, [n["c3"]], 2, cells.num_cells)
    assert {int(c) for c in np.flatnonzero(ball)} == {n[k] for k in ("c1", "c2", "c3", "c4",
                                                                      "c5", "s")}


def test_another_order_is_tried_when_the_first_fails():
    # Dead-end corridor c0..c5 with a siding at c1: B (in the siding) must let A pass to the
    # far end first; planning B first parks it at c4, in A's way.
    cells, dp = _setup(corridor(6, 1))
    n = cells.node_cell
    starts, goals = [n["c0"], n["s"]], [n["c5"], n["c4"]]
    inside = np.ones(cells.num_cells, dtype=bool)
    assert joint_plan(dp.successors, same_cell, inside, starts, goals, t_max=40, tries=1,
                      joint_expansions=0, first=[1]) is None
    info = {}
    paths = joint_plan(dp.successors, same_cell, inside, starts, goals, t_max=40, tries=10,
                       joint_expansions=0, first=[1], info=info)
    assert paths is not None and info["method"] == "prioritized" and info["tries"] > 1
    check_plan(cells, paths, starts, goals)


def test_backing_out_of_a_dead_end_needs_the_joint_search():
    # Dead end c0..c5 with a siding at c1: A (at c3, for c5) is in front of B, parked at c4.
    # A has to back out past the siding so that B can get out of its way and come back: no
    # order of prioritized planning does that (each AGV only ever heads for its goal).
    cells, dp = _setup(corridor(6, 1))
    n = cells.node_cell
    starts, goals = [n["c3"], n["c4"]], [n["c5"], n["c4"]]
    inside = np.ones(cells.num_cells, dtype=bool)
    assert joint_plan(dp.successors, same_cell, inside, starts, goals, t_max=40, tries=30,
                      joint_expansions=0) is None
    info = {}
    paths = joint_plan(dp.successors, same_cell, inside, starts, goals, t_max=40, info=info)
    assert paths is not None and info["method"] == "joint"
    check_plan(cells, paths, starts, goals)
    d = dp.tree(n["c5"])[0]
    assert max(d[c] for c in paths[0]) >= d[n["c1"]]  # A backs out as far as the siding
    assert n["s"] in paths[0] or n["s"] in paths[1]


def test_bad_input_is_refused():
    cells, dp = _setup(corridor(5, None))
    inside = np.ones(cells.num_cells, dtype=bool)
    with pytest.raises(ValueError, match="distinct"):
        joint_plan(dp.successors, same_cell, inside, [0, 1], [2, 2], t_max=10)
    with pytest.raises(ValueError, match="maneuver_radius"):
        DetourPolicy(maneuver_radius=-1)


GRID_MAP = """type octile
height 7
width 9
map
.........
.@@.@@.@.
.........
.@@.@.@@.
.........
.@.@@.@@.
.........
"""


@pytest.mark.parametrize("seed", range(6))
def test_execution_with_random_delays_keeps_order_and_finishes(tmp_path, seed):
    """Members that are held up at random (as the planner may hold them for a third AGV)
    never meet and never deadlock: some member can always move until all are done."""
    f = tmp_path / "grid.map"
    f.write_text(GRID_MAP)
    cells, dp = _setup(load_movingai_map(str(f)))
    rng = np.random.default_rng(seed)
    pick = rng.choice(cells.num_cells, size=16, replace=False)
    starts, goals = [int(c) for c in pick[:8]], [int(c) for c in pick[8:]]
    inside = np.ones(cells.num_cells, dtype=bool)
    paths = joint_plan(dp.successors, same_cell, inside, starts, goals, t_max=120, tries=50,
                       seed=seed)
    assert paths is not None, "8 AGVs on an open 9x7 grid: prioritized planning finds a plan"
    check_plan(cells, paths, starts, goals)
    m = Maneuver.from_plan(list(range(8)), paths, same_cell)
    assert m.deadlock_free()
    idx = [0] * 8
    for _ in range(10 * len(paths[0]) + 10):
        if m.finished(idx):
            break
        can = [i for i in range(8) if m.allowed(i, idx) > idx[i]]
        assert can, f"no member may move at {idx}"
        movers = [i for i in can if rng.random() < 0.5] or [can[0]]
        before = [m.routes[i][idx[i]] for i in range(8)]
        for i in movers:
            idx[i] += 1
        after = [m.routes[i][idx[i]] for i in range(8)]
        assert len(set(after)) == 8, f"two members in one cell: {after}"
        for i in movers:
            for j in movers:
                assert not (i != j and after[i] == before[j] and after[j] == before[i])
    assert m.finished(idx)
    assert [m.routes[i][-1] for i in range(8)] == goals


SQUARE = """type octile
height 2
width 2
map
..
..
"""


@pytest.mark.parametrize("case", ["ring", "diagonal"])
def test_no_plan_whose_dependencies_form_a_cycle(tmp_path, case):
    """A ring of AGVs moving up one place at once, or two crossing diagonally at a
    separation of two cells, is a valid plan, but executed as a dependency graph each waits
    for the other to move first; prioritized planning must not return it."""
    f = tmp_path / "square.map"
    f.write_text(SQUARE)
    cells, dp = _setup(load_movingai_map(str(f)))
    at = {tuple(int(v) for v in cells.xy[c]): c for c in range(cells.num_cells)}
    a, b, c, d = at[(0, 0)], at[(1, 0)], at[(1, 1)], at[(0, 1)]
    if case == "ring":
        ball, starts, goals = same_cell, [a, b, c, d], [b, c, d, a]
    else:
        bptr, bidx = cells.balls(1)

        def ball(x):
            return [int(y) for y in bidx[bptr[x] : bptr[x + 1]]]

        starts, goals = [a, c], [b, d]
    inside = np.ones(cells.num_cells, dtype=bool)
    paths = joint_plan(dp.successors, ball, inside, starts, goals, t_max=20, tries=30,
                       joint_expansions=0)
    if paths is not None:
        assert plan_is_valid(paths, ball, dp.successors)
        assert Maneuver.from_plan(list(range(len(starts))), paths, ball).deadlock_free()
    # a plan in which they all move at once is refused by the dependency check itself
    if case == "ring":
        m = Maneuver.from_plan([0, 1, 2, 3], [[a, b], [b, c], [c, d], [d, a]], ball)
    else:
        m = Maneuver.from_plan([0, 1], [[a, b], [c, d]], ball)
    assert not m.deadlock_free()


def _only_maneuvers(**kw):
    """A policy with every other detour rule off: what is resolved, the maneuver resolved."""
    return DetourPolicy(neighbours=False, escapes=False, penalised=False, move_aside=False,
                        yield_parked=False, wait_gain=0.0, **kw)


KNOTS = {
    # head-on in a corridor with a siding
    "head-on": (corridor(7, 3), {"a": "c0", "b": "c6"}, {"a": "c6", "b": "c0"}),
    # dead end with two goals: the one parked nearer the mouth has to come out first
    "dead-end": (corridor(6, 1), {"a": "c0", "b": "c4"}, {"a": "c5", "b": "c4"}),
}


PAPER_CELLS = PlanningConfig(merge_zones=False)  # 0.5 m cells, 1.5 m safety distance


@pytest.mark.parametrize("knot,cfg", [("head-on", GRID), ("dead-end", GRID),
                                      ("head-on-paper-cells", PAPER_CELLS)])
@pytest.mark.parametrize("on", [True, False], ids=["maneuvers", "none"])
def test_maneuver_resolves_knots_in_the_simulator(knot, cfg, on, monkeypatch):
    monkeypatch.setattr(Coordinator, "_resolve_standoffs", lambda self, occ: None)
    if knot == "head-on-paper-cells":  # a siding long enough for an AGV and its separation
        plant, starts, goals = corridor(7, 3, side_len=2.0), *KNOTS["head-on"][1:]
    else:
        plant, starts, goals = KNOTS[knot]
    pol = _only_maneuvers(maneuver_after_steps=5 if on else 0)
    cells = CellGraph(plant, cfg.cell_length_m)
    sim = Simulator(plant, cells, cfg, make_controller("highs+split", plant, cells, cfg),
                    deadlock_timeout_s=30.0, starts=starts, tasks=OneShot(goals), detours=pol)
    trace = []
    res = sim.run(80.0, progress=lambda t: trace.append({a.agv_id: a.cell for a in sim.agvs}),
                  until=lambda: all(a.done for a in sim.agvs))
    assert res.collisions == 0 and res.near_misses == 0
    assert res.validator_rejections == 0
    reached = all(a.done for a in sim.agvs)
    assert reached == on, [(a.agv_id, a.cell) for a in sim.agvs]
    if on:
        assert sim.maneuver_stats["finished"] >= 1
        goal_cell = {k: cells.node_cell[v] for k, v in goals.items()}
        assert all(a.cell == goal_cell[a.agv_id] for a in sim.agvs)
        # Arrival times as the trace shows them: the last time each came to rest at its
        # goal (not when the maneuver as a whole ended).
        dt = cfg.dt_s * cfg.execute_steps
        for aid, g in goal_cell.items():
            k = len(trace)
            while k > 0 and trace[k - 1][aid] == g:
                k -= 1
            # trace[k] is after cycle k + 1: it came to rest during that cycle
            assert k * dt < sim.last_arrival[aid] <= (k + 1) * dt + 1e-9, aid


def test_an_agv_pushed_out_of_its_goal_again_and_again_counts_the_time_away():
    plant = corridor(5, None)
    cells = CellGraph(plant, GRID.cell_length_m)
    sim = Simulator(plant, cells, GRID, make_controller("greedy", plant, cells, GRID),
                    starts={"a": "c2"}, tasks=OneShot({"a": "c2"}),
                    detours=DetourPolicy(maneuver_after_steps=10))
    a = sim.agvs[0]
    n = cells.node_cell
    assert a.done

    def away(k):
        a.done, a.aside = False, True
        a.follow((n["c1"], n["c2"]))
        for _ in range(k):
            sim.manager.coordinator._track_progress()

    def home(k):
        a.done, a.aside = True, False
        a.follow((n["c2"],))
        for _ in range(k):
            sim.manager.coordinator._track_progress()

    home(1)
    away(4)
    assert a.stale_steps == 4
    home(3)  # back for a moment only
    away(4)
    assert a.stale_steps == 8
    home(10)  # stayed home: the count starts again
    assert a.stale_steps == 0
    away(2)
    assert a.stale_steps == 2
