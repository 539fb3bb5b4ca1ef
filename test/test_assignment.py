"""Transport orders (issue 16 item 4): travel times against networkx, the matching against
brute force (itertools.permutations), the age rule, unreachable orders, ties, the round on a
task board, 100 AGVs x 1000 orders, and a short simulated run through the real
FleetManager (``sim`` layer, marked here)."""

from __future__ import annotations

import itertools
import math
import random
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from agv_fleet_manager.control.assignment import (
    AssignmentPolicy,
    FreeAgv,
    Order,
    TransportAssigner,
    TravelTimes,
    min_cost_matching,
)
from agv_fleet_manager.control.messages import TaskSpec
from agv_fleet_manager.control.task_board import TaskBoard, TaskCatalog, TaskState
from agv_fleet_manager.core import CellGraph, PlanningConfig, plant_from_dict
from agv_fleet_manager.core.generators import warehouse_plant

from .conftest import grid_plant_dict

ROOT = Path(__file__).resolve().parents[1]
CFG = PlanningConfig()
SPEED = CFG.speed_mps


def nx_travel_s(plant, cells: CellGraph, cell: int, node) -> float:
    """Independent travel time: networkx on the plant graph, a lane cell added as a node."""
    g = plant.graph
    loc = cells.locations[cell]
    if loc.v is None:
        src, h = loc.u, g
    else:
        h, src = nx.DiGraph(g), ("cell", cell)
        length = (g.edges[loc.u, loc.v] if g.has_edge(loc.u, loc.v)
                  else g.edges[loc.v, loc.u])["length_m"]
        if g.has_edge(loc.u, loc.v):
            h.add_edge(src, loc.v, length_m=length - loc.offset_m)
        if g.has_edge(loc.v, loc.u):
            h.add_edge(src, loc.u, length_m=loc.offset_m)
    try:
        return nx.shortest_path_length(h, src, node, weight="length_m") / SPEED
    except nx.NetworkXNoPath:
        return math.inf


def brute_force(cost: np.ndarray) -> tuple[int, float]:
    """(most finite pairs, least total cost among those) over every injective matching."""
    n, m = cost.shape
    best = (0, 0.0)
    rows, cols = (range(n), range(m)) if n <= m else (range(m), range(n))
    for perm in itertools.permutations(cols, len(rows)):
        pairs = [(i, j) for i, j in zip(rows, perm)] if n <= m else list(zip(perm, rows))
        vals = [cost[i, j] for i, j in pairs if math.isfinite(cost[i, j])]
        key = (len(vals), sum(vals))
        if key[0] > best[0] or (key[0] == best[0] and key[1] < best[1]):
            best = key
    return best


def random_grid(seed: int):
    plant = plant_from_dict(grid_plant_dict(3, 3, 2.0, random.Random(seed)),
                            source=f"grid{seed}")
    return plant, CellGraph(plant, CFG.cell_length_m)


@pytest.fixture(scope="module")
def warehouse():
    plant = warehouse_plant(6, 6, 8, 3)
    return plant, CellGraph(plant, CFG.cell_length_m)


def test_travel_times_equal_networkx_on_a_warehouse_and_random_grids(warehouse):
    rng = random.Random(0)
    for plant, cells in [warehouse] + [random_grid(s) for s in range(5)]:
        tt = TravelTimes(cells, SPEED)
        nodes = list(plant.graph.nodes)
        origins = rng.sample(range(cells.num_cells), 25)
        targets = rng.sample(nodes, 8)
        got = tt.from_cells(origins, targets)
        assert got.shape == (25, 8)
        for i, c in enumerate(origins):
            for j, n in enumerate(targets):
                want = nx_travel_s(plant, cells, c, n)
                assert got[i, j] == pytest.approx(want) if math.isfinite(want) \
                    else math.isinf(got[i, j]), (c, n)
        a, b = targets[:2]
        assert tt.between(a, b) == pytest.approx(nx_travel_s(plant, cells,
                                                             cells.node_cell[a], b))


def test_some_random_grid_pairs_are_unreachable():
    # the grids of the other tests are not strongly connected: inf is exercised
    plant, cells = random_grid(1)
    tt = TravelTimes(cells, SPEED)
    got = tt.from_cells(range(cells.num_cells), list(plant.graph.nodes))
    assert np.isinf(got).any() and np.isfinite(got).any()


@pytest.mark.parametrize("seed", range(40))
def test_matching_is_the_brute_force_optimum(seed):
    rng = np.random.default_rng(seed)
    n, m = rng.integers(1, 6, size=2)
    scale = [1.0, 1e3, 1e6][seed % 3]  # big costs too: "never chosen" must stay above them
    cost = rng.integers(0, 20, size=(n, m)) * scale
    cost[rng.random((n, m)) < 0.3] = np.inf
    pairs = min_cost_matching(cost)
    assert len({i for i, _ in pairs}) == len({j for _, j in pairs}) == len(pairs)
    assert all(math.isfinite(cost[i, j]) for i, j in pairs)
    count, total = brute_force(cost)
    assert len(pairs) == count
    assert sum(cost[i, j] for i, j in pairs) == pytest.approx(total)


@pytest.mark.parametrize("seed", range(25))
def test_a_round_on_a_plant_is_the_brute_force_optimum(seed):
    rng = random.Random(seed)
    plant, cells = random_grid(seed)
    nodes = list(plant.graph.nodes)
    n_orders, n_agvs = rng.randint(1, 5), rng.randint(1, 5)
    orders = [Order(f"o{k}", rng.choice(nodes), k) for k in range(n_orders)]
    agvs = [FreeAgv(f"a{k}", rng.randrange(cells.num_cells)) for k in range(n_agvs)]
    asg = TransportAssigner(cells, SPEED, AssignmentPolicy(window_factor=math.inf))
    res = asg.solve(orders, agvs)
    cost = np.array([[nx_travel_s(plant, cells, a.cell, o.pickup) for a in agvs]
                     for o in orders])
    count, total = brute_force(cost)
    assert len(res.pairs) == count
    assert res.total_travel_s == pytest.approx(total)
    col = {a.agv_id: j for j, a in enumerate(agvs)}
    for p in res.pairs:
        assert p.travel_s == pytest.approx(cost[int(p.task_id[1:]), col[p.agv_id]])
    unreachable = {o.task_id for o, row in zip(orders, cost) if np.isinf(row).all()}
    assert set(res.unreachable) == unreachable


def line_plant(n: int):
    """A one-way line of ``n`` nodes 1 m apart (0 -> 1 -> ... -> n-1)."""
    d = {"name": "line", "nodes": [{"id": f"n{i}", "x": float(i), "y": 0.0} for i in range(n)],
         "lanes": [{"from": f"n{i}", "to": f"n{i + 1}"} for i in range(n - 1)]}
    plant = plant_from_dict(d, source="line")
    return plant, CellGraph(plant, CFG.cell_length_m)


def test_oldest_orders_first_when_there_are_more_orders_than_agvs():
    plant, cells = line_plant(10)
    at = cells.node_cell
    agvs = [FreeAgv("a", at["n0"]), FreeAgv("b", at["n1"])]
    # the youngest orders are the nearest, the oldest the farthest
    orders = [Order(f"o{k}", f"n{9 - k}", k) for k in range(8)]
    res = TransportAssigner(cells, SPEED).solve(orders, agvs)
    assert {p.task_id for p in res.pairs} == {"o0", "o1"}
    res = TransportAssigner(cells, SPEED, AssignmentPolicy(window_factor=math.inf)).solve(
        orders, agvs)
    assert {p.task_id for p in res.pairs} == {"o6", "o7"}  # pure least travel
    # an old order no free AGV can reach does not hold the others back
    orders[0] = Order("o0", "n0", 0)  # behind both AGVs: the lanes run east
    agvs = [FreeAgv("a", at["n1"]), FreeAgv("b", at["n2"])]
    res = TransportAssigner(cells, SPEED).solve(orders, agvs)
    assert res.unreachable == ("o0",)
    assert {p.task_id for p in res.pairs} == {"o1", "o2"}


def test_an_agv_left_over_by_contention_takes_the_next_order():
    plant, cells = line_plant(6)
    at = cells.node_cell
    agvs = [FreeAgv("a", at["n0"]), FreeAgv("b", at["n4"])]
    # o0 and o1 are reachable only from n0 ("a"); o2 from both
    orders = [Order("o0", "n1", 0), Order("o1", "n2", 1), Order("o2", "n5", 2)]
    res = TransportAssigner(cells, SPEED).solve(orders, agvs)
    assert sorted((p.task_id, p.agv_id) for p in res.pairs) == [("o0", "a"), ("o2", "b")]


def test_ties_do_not_depend_on_the_order_the_host_lists_things(warehouse):
    plant, cells = warehouse
    rng = random.Random(4)
    stations = sorted(plant.stations.values())
    orders = [Order(f"o{k:02d}", rng.choice(stations), k) for k in range(30)]
    same = cells.node_cell[stations[0]]
    agvs = [FreeAgv(f"a{k:02d}", same if k < 6 else rng.randrange(cells.num_cells))
            for k in range(12)]  # six AGVs on one cell: many ties
    asg = TransportAssigner(cells, SPEED)
    first = asg.solve(orders, agvs)
    for _ in range(5):
        rng.shuffle(orders)
        rng.shuffle(agvs)
        assert asg.solve(orders, agvs) == first
    assert [p.task_id for p in first.pairs] == sorted(p.task_id for p in first.pairs)
    with pytest.raises(ValueError, match="listed twice"):
        asg.solve(orders, agvs + agvs[:1])


def board_for(plant, agv_ids):
    return TaskBoard(TaskCatalog.of_plant(plant, agv_ids))


def test_a_round_on_the_board_assigns_reports_and_skips_busy_agvs(warehouse):
    plant, cells = warehouse
    ids = ["a0", "a1", "a2"]
    board = board_for(plant, ids)
    st = sorted(plant.stations)
    for k in range(5):
        board.submit(TaskSpec(f"t{k}", "", (st[k], st[k + 1]), loop=False), 0.0)
    board.drain_events()
    asg = TransportAssigner(cells, SPEED)
    free = [FreeAgv(a, cells.node_cell[plant.stations[st[k]]]) for k, a in enumerate(ids)]
    d = asg.dispatch(board, free, 1.0)
    assert sorted(a.task_id for a in d.assignments) == ["t0", "t1", "t2"]
    for a in d.assignments:
        assert a.spec.agv_id == a.agv_id and a.spec.stations == board.get(a.task_id).spec.stations
        assert board.get(a.task_id).state == TaskState.ASSIGNED
    assert list(d.events) == board.drain_events()
    d2 = asg.dispatch(board, free, 2.0)  # all three hold a task now
    assert d2.assignments == () and d2.events == ()
    board.start("t0", 2.0)
    board.finish("t0", 3.0)
    agv = board.get("t0").agv_id
    (a,) = asg.dispatch(board, free, 4.0).assignments
    assert (a.task_id, a.agv_id) == ("t3", agv)
    with pytest.raises(ValueError, match="not in the board's fleet"):
        asg.dispatch(board, [FreeAgv("zz", 0)], 5.0)


def test_a_task_naming_its_agv_is_handed_out_and_supersedes_its_old_task(warehouse):
    plant, cells = warehouse
    board = board_for(plant, ["a0"])
    board.submit(TaskSpec("order", "", ("in0", "out0"), loop=False), 0.0)
    asg = TransportAssigner(cells, SPEED)
    asg.dispatch(board, [FreeAgv("a0", cells.node_cell[plant.stations["in0"]])], 1.0)
    board.start("order", 1.0)
    board.submit(TaskSpec("mine", "a0", ("out1",), loop=False), 2.0)
    board.drain_events()
    d = asg.dispatch(board, [], 3.0)  # not free, but the task names it
    assert [(a.task_id, a.agv_id) for a in d.assignments] == [("mine", "a0")]
    assert math.isnan(d.assignments[0].travel_s)
    old = board.get("order")
    assert old.state == TaskState.CANCELLED and old.reason.startswith("superseded: ")
    assert [e.state for e in d.events] == [TaskState.CANCELLED, TaskState.ASSIGNED]


def test_unreachable_orders_wait_then_fail_and_disconnected_stations_fail_at_once():
    plant, cells = line_plant(6)
    plant = plant.__class__(**{**plant.__dict__, "stations": {
        "first": "n0", "mid": "n3", "last": "n5"}})
    cells = CellGraph(plant, CFG.cell_length_m)
    board = board_for(plant, ["a"])
    board.submit(TaskSpec("back", "", ("last", "first"), loop=False), 0.0)  # lanes run east
    board.submit(TaskSpec("behind", "", ("first",), loop=False), 0.0)
    asg = TransportAssigner(cells, SPEED, AssignmentPolicy(unreachable_timeout_s=30.0))
    free = [FreeAgv("a", cells.node_cell["n3"])]
    d = asg.dispatch(board, free, 0.0)
    assert board.get("back").state == TaskState.FAILED
    assert board.get("back").reason.startswith("no route: ") and "'last'" in board.get(
        "back").reason
    assert d.assignments == ()
    asg.dispatch(board, free, 20.0)
    asg.dispatch(board, [], 40.0)  # no free AGV: the clock neither starts nor resets
    assert board.get("behind").state == TaskState.ACCEPTED
    asg.dispatch(board, [FreeAgv("a", cells.node_cell["n0"])], 45.0)  # reachable: reset
    assert board.get("behind").state == TaskState.ASSIGNED
    board.requeue("behind", "its AGV gave it up", 46.0)
    asg.dispatch(board, free, 50.0)
    asg.dispatch(board, free, 79.0)
    assert board.get("behind").state == TaskState.ACCEPTED
    asg.dispatch(board, free, 80.0)
    rec = board.get("behind")
    assert rec.state == TaskState.FAILED and rec.reason.startswith("unreachable: ")
    assert "'first'" in rec.reason and "30.0 s" in rec.reason


def test_a_hundred_agvs_and_a_thousand_orders_in_one_round():
    plant = warehouse_plant(10, 10, 8, 3)
    rng = random.Random(7)
    picks = sorted(n for n, d in plant.graph.nodes(data=True) if d["pick"])
    stations = {f"s{k}": n for k, n in enumerate(rng.sample(picks, 100))}
    plant = plant.__class__(**{**plant.__dict__, "stations": stations})
    cells = CellGraph(plant, CFG.cell_length_m)
    ids = [f"a{k:03d}" for k in range(100)]
    board = board_for(plant, ids)
    names = sorted(stations)
    answers = board.submit_many([TaskSpec(f"t{k:04d}", "", tuple(rng.sample(names, 2)),
                                          loop=False) for k in range(1000)], 0.0)
    assert all(a.state == TaskState.ACCEPTED for a in answers)
    free = [FreeAgv(a, rng.randrange(cells.num_cells)) for a in ids]
    asg = TransportAssigner(cells, SPEED)
    d = asg.dispatch(board, free, 1.0)
    assert len(d.assignments) == 100 and len({a.agv_id for a in d.assignments}) == 100
    assert {a.task_id for a in d.assignments} == {f"t{k:04d}" for k in range(100)}  # oldest
    cell = {f.agv_id: f.cell for f in free}
    for a in d.assignments[::10]:
        want = nx_travel_s(plant, cells, cell[a.agv_id], stations[a.spec.stations[0]])
        assert a.travel_s == pytest.approx(want)
    assert len(board.queued_orders()) == 900


@pytest.mark.parametrize("kw", [{"window_factor": 0.5}, {"window_factor": "2"},
                                {"unreachable_timeout_s": -1.0}])
def test_policy_is_checked(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        AssignmentPolicy(**kw)


@pytest.mark.sim
def test_simulated_orders_through_the_fleet_manager_all_end_none_lost():
    sys.path.insert(0, str(ROOT))
    from benchmarks.transport_orders import run

    from .test_task_board import replay

    s, events, specs = run(agvs=8, orders=30, stations=8, aisles=4, unreachable=2, cancel=3,
                           seed=1, max_time_s=3000.0, active_timeout_s=900.0)
    assert s["answered"] == s["accepted"] == len(specs) == 32
    assert s["lost"] == 0 and s["open_at_end"] == 0
    assert s["done"] + s["failed"] + s["cancelled"] == len(specs)
    assert s["done_without_visiting_its_stations_in_order"] == 0 and s["collisions"] == 0
    assert s["failed_by_reason"].get("no route") == 1
    assert s["failed_by_reason"].get("unreachable") == 1
    assert s["done"] >= 20
    state = replay(events)
    assert set(state) == {t.task_id for t in specs}
    assert all(v in ("done", "failed", "cancelled") for v in state.values())
    assert s["legs_done_by_fleet_manager"] >= 2 * s["done"]
