"""Blocks: finding aisles and spurs, checking plants, and the block table's allocation rules.

Expected cells are worked out by hand from the plants' coordinates (cells every 0.5 m along a
lane), not from the code under test.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest

from agv_fleet_manager.control.blocks import BlockTable
from agv_fleet_manager.core import (
    AgvSnapshot,
    CellGraph,
    FleetSnapshot,
    PlanningConfig,
    load_plant,
    plant_from_dict,
)
from agv_fleet_manager.core.blocks import BlockMap, check_blocks, find_blocks, visit_conflict

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
PLANTS = ROOT / "config/plants"
CFG = PlanningConfig()  # 0.5 m cells, 1.5 m = 3 cells separation, horizon 5
SEP = 3


def _plant(nodes, lanes, routes=(), fleet=(), stations=()):
    return plant_from_dict({
        "name": "t",
        "nodes": [{"id": n, "x": x, "y": y} for n, (x, y) in nodes.items()],
        "lanes": [{"from": u, "to": v, "two_way": two} for u, v, two in lanes],
        "stations": [{"id": s, "node": n} for s, n in stations],
        "routes": [{"id": r, "nodes": list(ns)} for r, ns in routes],
        "fleet": [{"id": a, "route": r, "start": s} for a, r, s in fleet],
    }, source="t.yaml")


def _cells_at(cells: CellGraph, points) -> tuple[int, ...]:
    """The cells whose centres are at ``points`` (x, y), in that order."""
    out = []
    for x, y in points:
        c, d = cells.nearest_cell(x, y)
        assert d < 1e-9, f"no cell at ({x}, {y})"
        out.append(c)
    return tuple(out)


# Two counter-clockwise loops sharing the two-way aisle a (4,0) - b (4,5): 5 m, 9 cells inside.
AISLE_NODES = {"w0": (0, 0), "a": (4, 0), "b": (4, 5), "w1": (0, 5), "e0": (8, 0), "e1": (8, 5)}
AISLE_LANES = [("w0", "a", False), ("a", "b", True), ("b", "w1", False), ("w1", "w0", False),
               ("a", "e0", False), ("e0", "e1", False), ("e1", "b", False)]
AISLE_ROUTES = [("west", ("w0", "a", "b", "w1")), ("east", ("a", "e0", "e1", "b"))]
# A 4 m square loop n0 n1 n2 n3 with a 3 m two-way spur from n1 (4,0) down to s (4,-3).
SPUR_NODES = {"n0": (0, 0), "n1": (4, 0), "n2": (4, 4), "n3": (0, 4), "s": (4, -3)}
SPUR_LANES = [("n0", "n1", False), ("n1", "n2", False), ("n2", "n3", False), ("n3", "n0", False),
              ("n1", "s", True)]


def aisle_plant(fleet=()):
    return _plant(AISLE_NODES, AISLE_LANES, AISLE_ROUTES, fleet)


def spur_plant(routes=(("r", ("n0", "n1", "s", "n1", "n2", "n3")),), fleet=(), stations=()):
    return _plant(SPUR_NODES, SPUR_LANES, routes, fleet, stations)


# ---------------------------------------------------------------------------------------------
# find_blocks


def test_aisle_between_two_loops():
    p = aisle_plant()
    cells = CellGraph(p, 0.5)
    blocks = find_blocks(cells)
    assert len(blocks) == 1
    b = blocks[0]
    assert b.kind == "aisle" and b.name == "aisle a..b" and not b.ring
    assert b.cells == _cells_at(cells, [(4, 0.5 * k) for k in range(1, 10)])
    assert b.entries == (cells.node_cell["a"], cells.node_cell["b"])
    assert b.entry_nodes == ("a", "b") and b.nodes == () and b.lanes == (("a", "b"),)
    assert b.ends == (b.cells[0], b.cells[-1])
    # 9 cells, 3 apart: AGVs at cells 0, 3, 6 (the next would be at 9, past the end)
    assert b.capacity == 3


def test_spur_includes_its_dead_end():
    p = spur_plant()
    cells = CellGraph(p, 0.5)
    (b,) = find_blocks(cells)
    assert b.kind == "spur" and b.name == "spur n1..s"
    assert b.cells == _cells_at(cells, [(4, -0.5 * k) for k in range(1, 7)])  # s at (4,-3)
    assert b.cells[-1] == cells.node_cell["s"]
    assert b.entries == (cells.node_cell["n1"], None) and b.nodes == ("s",)
    assert b.capacity == 2  # 6 cells: AGVs at 0 and 3; 5 is only 2 from 3
    assert not b.closed


def test_spur_through_a_pass_through_node():
    nodes = dict(SPUR_NODES, s=(4, -4), m=(4, -2))
    lanes = SPUR_LANES[:4] + [("n1", "m", True), ("m", "s", True)]
    p = _plant(nodes, lanes)
    cells = CellGraph(p, 0.5)
    (b,) = find_blocks(cells)
    assert b.kind == "spur" and b.nodes == ("m", "s") and b.lanes == (("n1", "m"), ("m", "s"))
    assert b.cells == _cells_at(cells, [(4, -0.5 * k) for k in range(1, 9)])
    assert b.capacity == 3  # 8 cells: 0, 3, 6


def test_branch_node_splits_an_aisle_and_belongs_to_no_block():
    # a (0,0) <-> m (3,0) <-> b (6,0), and m -> c (3,3) one-way: m is a branch (3 lanes)
    nodes = {"a": (0, 0), "m": (3, 0), "b": (6, 0), "c": (3, 3), "d": (0, 3), "e": (6, 3)}
    lanes = [("a", "m", True), ("m", "b", True), ("m", "c", False), ("c", "d", False),
             ("d", "a", False), ("c", "e", False), ("e", "b", False)]
    cells = CellGraph(_plant(nodes, lanes), 0.5)
    blocks = find_blocks(cells)
    assert [b.name for b in blocks] == ["aisle a..m", "aisle b..m"]
    am, bm = blocks
    assert am.cells == _cells_at(cells, [(0.5 * k, 0) for k in range(1, 6)])
    assert bm.cells == _cells_at(cells, [(6 - 0.5 * k, 0) for k in range(1, 6)])
    m = cells.node_cell["m"]
    assert m not in am.cells and m not in bm.cells
    assert am.entries == (cells.node_cell["a"], m) and bm.entries == (cells.node_cell["b"], m)


def test_one_way_lane_ends_a_chain_and_is_never_a_block():
    # x -> y one-way, y <-> z two-way; y has two lanes but one is one-way: the chain ends at y
    nodes = {"x": (0, 0), "y": (2, 0), "z": (4, 0), "q": (4, 2), "r": (0, 2)}
    lanes = [("x", "y", False), ("y", "z", True), ("z", "q", False), ("q", "r", False),
             ("r", "x", False)]
    cells = CellGraph(_plant(nodes, lanes), 0.5)
    (b,) = find_blocks(cells)
    assert b.name == "aisle y..z" and b.entry_nodes == ("y", "z")
    assert b.cells == _cells_at(cells, [(2.5, 0), (3, 0), (3.5, 0)])


def test_no_blocks_in_the_paper_plant():
    p = load_plant(PLANTS / "paper_plant.yaml")
    cells = CellGraph(p, 0.5)
    assert find_blocks(cells) == []
    assert check_blocks(p, cells, CFG) == []


def test_ring_and_closed_corridor():
    ring = _plant({"x": (0, 0), "y": (2, 0), "z": (2, 2), "w": (0, 2)},
                  [("x", "y", True), ("y", "z", True), ("z", "w", True), ("w", "x", True)])
    cells = CellGraph(ring, 0.5)
    (b,) = find_blocks(cells)
    assert b.ring and b.kind == "aisle" and b.closed
    assert len(b.cells) == cells.num_cells  # every cell of the plant
    assert b.capacity == len(b.cells) // SEP
    corridor = _plant({"x": (0, 0), "y": (3, 0)}, [("x", "y", True)])
    cells = CellGraph(corridor, 0.5)
    (b,) = find_blocks(cells)
    assert b.kind == "spur" and b.closed and b.name == "closed spur x..y"
    assert b.cells == _cells_at(cells, [(0.5 * k, 0) for k in range(7)])


def test_one_cell_two_way_lane_between_branches_is_no_block():
    nodes = {"a": (0, 0), "b": (0.5, 0), "c": (0, 2), "d": (0.5, 2), "e": (0, -2), "f": (0.5, -2)}
    lanes = [("a", "b", True), ("b", "d", False), ("d", "c", False), ("c", "a", False),
             ("a", "e", False), ("e", "f", False), ("f", "b", False)]
    routes = [("up", ("a", "b", "d", "c")), ("down", ("b", "a", "e", "f"))]
    p = _plant(nodes, lanes, routes)
    cells = CellGraph(p, 0.5)
    assert find_blocks(cells) == []
    (f,) = check_blocks(p, cells, CFG)
    assert f.level == "warning" and f.place == ("lane a-b",) and "both ways" in f.reason


def test_shipped_test_plants():
    p = load_plant(PLANTS / "two_way_aisle.yaml")
    cells = CellGraph(p, 0.5)
    (b,) = find_blocks(cells)
    assert (b.name, b.kind, len(b.cells), b.capacity) == ("aisle a..b", "aisle", 19, 7)
    assert b.cells == _cells_at(cells, [(10, 0.5 * k) for k in range(1, 20)])
    p = load_plant(PLANTS / "station_spur.yaml")
    cells = CellGraph(p, 0.5)
    blocks = find_blocks(cells)
    assert [(b.name, len(b.cells), b.capacity) for b in blocks] == [
        ("spur n1..s1", 16, 6), ("spur n4..s2", 16, 6)]
    assert blocks[0].cells == _cells_at(cells, [(10, -0.5 * k) for k in range(1, 17)])


def test_find_blocks_rejects_a_bad_separation():
    cells = CellGraph(aisle_plant(), 0.5)
    with pytest.raises(ValueError, match="separation must be a whole number"):
        find_blocks(cells, 0)
    assert find_blocks(cells, 1)[0].capacity == 9


def test_visits_directions():
    p = spur_plant()
    cells = CellGraph(p, 0.5)
    blocks = find_blocks(cells)
    bmap = BlockMap(blocks, cells.num_cells)
    path = cells.path_cells(["n0", "n1", "s", "n1", "n2"])
    (v,) = bmap.visits(path)
    assert v.direction == "turn" and v.deepest == 5 and v.first == 9 and v.last == 19
    out = path[path.index(cells.node_cell["s"]):]
    (v,) = bmap.visits(out)
    assert v.direction == "backward" and v.first == 0 and v.start_pos == 5 and v.leaves
    (v,) = bmap.visits(out[:1])
    assert v.direction == "still" and not v.leaves


# ---------------------------------------------------------------------------------------------
# check_blocks


def test_check_warns_on_an_aisle_driven_both_ways():
    p = aisle_plant()
    (f,) = check_blocks(p, CellGraph(p, 0.5), CFG)
    assert f.level == "warning"
    assert f.place[:2] == ("aisle a..b", "a-b") and {"west", "east"} <= set(f.place)
    assert "opposite directions" in f.reason and "west (a->b)" in f.reason
    assert "east (b->a)" in f.reason and f.fix
    assert str(f).startswith("WARNING aisle a..b")


def test_check_error_when_the_fleet_starts_head_on_in_an_aisle():
    # the aisle a..b runs through m1 (4,2) and m2 (4,4); west climbs it, east comes down
    nodes = dict(AISLE_NODES, b=(4, 6), w1=(0, 6), e1=(8, 6), m1=(4, 2), m2=(4, 4))
    lanes = [ln for ln in AISLE_LANES if ln[:2] != ("a", "b")]
    lanes += [("a", "m1", True), ("m1", "m2", True), ("m2", "b", True)]
    routes = [("west", ("w0", "a", "m1", "m2", "b", "w1")),
              ("east", ("a", "e0", "e1", "b", "m2", "m1"))]
    p = _plant(nodes, lanes, routes, fleet=[("agv1", "west", "m1"), ("agv2", "east", "m2")])
    findings = check_blocks(p, CellGraph(p, 0.5), CFG)
    errors = [f for f in findings if f.level == "error"]
    assert len(errors) == 1
    e = errors[0]
    assert e.place[0] == "aisle a..b" and "agv1" in e.place and "agv2" in e.place
    assert "head-on" in e.reason and "agv1" in e.reason and "agv2" in e.reason
    # the same AGVs both climbing it are followers: no error
    p = _plant(nodes, lanes, routes, fleet=[("agv1", "west", "m1"), ("agv2", "west", "m2")])
    assert not [f for f in check_blocks(p, CellGraph(p, 0.5), CFG) if f.level == "error"]


def test_check_error_when_the_fleet_overfills_a_spur():
    # spur n1 - m1 - m2 - s, 1 m lanes: 6 cells, holds 2 at 1.5 m; 3 AGVs start in it
    nodes = dict(SPUR_NODES, m1=(4, -1), m2=(4, -2))
    lanes = SPUR_LANES[:4] + [("n1", "m1", True), ("m1", "m2", True), ("m2", "s", True)]
    route = ("n0", "n1", "m1", "m2", "s", "m2", "m1", "n1", "n2", "n3")
    p = _plant(nodes, lanes, [("r", route)],
               fleet=[("agv1", "r", "s"), ("agv2", "r", "m2"), ("agv3", "r", "m1")])
    errors = [f for f in check_blocks(p, CellGraph(p, 0.5), CFG) if f.level == "error"]
    assert len(errors) == 1
    assert errors[0].place[0] == "spur n1..s"
    assert "3 AGVs (agv1, agv2, agv3)" in errors[0].reason and "holds 2" in errors[0].reason
    # one at the dead end coming out, one behind it going in: head-on
    p = _plant(nodes, lanes, [("r", route)], fleet=[("agv1", "r", "s"), ("agv2", "r", "m1")])
    (e,) = [f for f in check_blocks(p, CellGraph(p, 0.5), CFG) if f.level == "error"]
    assert "agv2" in e.reason and "agv1" in e.reason and "head-on" in e.reason


def test_check_warns_on_a_spur_station_on_several_loops():
    routes = [("r1", ("n0", "n1", "s", "n1", "n2", "n3")),
              ("r2", ("n3", "n0", "n1", "s", "n1", "n2"))]
    p = _plant(SPUR_NODES, SPUR_LANES, routes, fleet=[("agv1", "r1", "n3")],
               stations=[("dock", "s"), ("home", "n0")])
    findings = check_blocks(p, CellGraph(p, 0.5), CFG)
    (f,) = findings
    assert f.level == "warning" and f.place[0] == "spur n1..s"
    assert {"r1", "r2"} <= set(f.place) and "station dock" in f.reason


def test_check_errors_for_closed_corridor_and_two_way_ring():
    corridor = _plant({"x": (0, 0), "y": (3, 0)}, [("x", "y", True)],
                      [("r", ("x", "y"))], fleet=[("agv1", "r", "x"), ("agv2", "r", "y")])
    errors = [f for f in check_blocks(corridor, CellGraph(corridor, 0.5), CFG)
              if f.level == "error"]
    assert any("dead ends at both ends" in f.reason and f.place[0] == "closed spur x..y"
               for f in errors)
    ring = _plant({"x": (0, 0), "y": (2, 0), "z": (2, 2), "w": (0, 2)},
                  [("x", "y", True), ("y", "z", True), ("z", "w", True), ("w", "x", True)],
                  [("cw", ("x", "w", "z", "y")), ("ccw", ("x", "y", "z", "w"))],
                  fleet=[("agv1", "cw", "x"), ("agv2", "ccw", "y")])
    errors = [f for f in check_blocks(ring, CellGraph(ring, 0.5), CFG) if f.level == "error"]
    assert any("never pass each other" in f.reason and f.place[0] == "ring x" for f in errors)


def test_check_warns_on_a_station_inside_an_aisle():
    nodes = dict(AISLE_NODES, b=(4, 6), w1=(0, 6), e1=(8, 6), m=(4, 3))
    lanes = [ln for ln in AISLE_LANES if ln[:2] != ("a", "b")]
    lanes += [("a", "m", True), ("m", "b", True)]
    routes = [("west", ("w0", "a", "m", "b", "w1"))]
    p = _plant(nodes, lanes, routes, stations=[("mid", "m"), ("home", "w0")])
    findings = check_blocks(p, CellGraph(p, 0.5), CFG)
    assert [f.place for f in findings] == [("aisle a..b", "a-m", "m-b", "station mid", "m")]


def test_check_shipped_test_plants():
    for name, kind in (("two_way_aisle", "aisle"), ("station_spur", "spur")):
        p = load_plant(PLANTS / f"{name}.yaml")
        findings = check_blocks(p, CellGraph(p, 0.5), CFG)
        assert findings and all(f.level == "warning" for f in findings)
        assert all(f.place[0].startswith(kind) for f in findings)


def test_visit_conflict_names_the_agvs():
    p = aisle_plant()
    cells = CellGraph(p, 0.5)
    (b,) = find_blocks(cells)
    bmap = BlockMap([b], cells.num_cells)
    up = bmap.visits(cells.path_cells(["a", "b"]))[0]
    down = bmap.visits(cells.path_cells(["b", "a"]))[0]
    assert visit_conflict(b, {"x": up, "y": up}) is None
    why = visit_conflict(b, {"x": up, "y": down})
    assert "x (a->b)" in why and "y (b->a)" in why
    assert "4 AGVs" in visit_conflict(b, {k: up for k in "wxyz"})


# ---------------------------------------------------------------------------------------------
# BlockTable


def _table(plant, **kw):
    cells = CellGraph(plant, 0.5)
    return BlockTable(find_blocks(cells, CFG.min_separation_cells), cells, CFG, **kw), cells


def _agv(aid, cells, nodes, skip=0, active=True, n=None):
    path = cells.path_cells(nodes)[skip:]
    return AgvSnapshot(aid, tuple(path[:n] if n else path), active=active)


def test_opposite_approaches_one_is_granted_the_other_stops_at_the_stop_line():
    table, cells = _table(aisle_plant())
    # up: 1 cell before a (w0 a is 8 steps), then the aisle; down: 2 cells before b
    up = _agv("up", cells, ["w0", "a", "b", "w1"], skip=7)
    down = _agv("down", cells, ["e1", "b", "a", "e0"], skip=6)
    alloc = table.update([up, down])
    assert alloc.holders == {0: ("up",)} and alloc.granted == (("up", 0),)
    assert alloc.allowed_cells["up"] == len(up.path_ahead)
    # down's first aisle cell is at index 3 (its cell, 1 more, b, then the aisle): it may use
    # cells 0..(3 - 1 - 3): none beyond its own, so 1
    assert alloc.allowed_cells["down"] == 1
    assert alloc.waits["down"].kind == "busy" and "up (a->b)" in alloc.waits["down"].reason
    assert "1 cell(s) past the stop line" in alloc.waits["down"].reason
    # the priority order swaps it when both ask in the same cycle
    table2, _ = _table(aisle_plant())
    alloc2 = table2.update([up, down], priority=["down"])
    assert alloc2.holders == {0: ("down",)}
    assert alloc2.allowed_cells["up"] == 1  # up's aisle starts at index 2
    assert table2.update([up, down], priority=["down"]).holders == {0: ("down",)}


def test_stop_line_is_separation_before_the_entry_node():
    table, cells = _table(aisle_plant())
    blocker = _agv("down", cells, ["b", "a", "e0"], skip=2)  # inside, going down
    far = _agv("up", cells, ["w0", "a", "b", "w1"], skip=0)  # a is at index 8, aisle at 9
    alloc = table.update([blocker, far])
    assert alloc.holders == {0: ("down",)}
    # up waits 3 cells (1.5 m) before a: it may use indices 0..5
    assert alloc.allowed_cells["up"] == 6
    assert cells.xy[far.path_ahead[5]].tolist() == [2.5, 0.0]


def test_followers_share_an_aisle_up_to_its_capacity():
    table, cells = _table(aisle_plant(), patience_cycles=0)
    # four AGVs climbing a..b (capacity 3): three inside at 0.5, 2.0, 3.5 m, one outside
    route = ["w0", "a", "b", "w1"]
    agvs = [_agv(f"f{k}", cells, route, skip=9 + 3 * k) for k in (2, 1, 0)]
    agvs.append(_agv("late", cells, route, skip=6))
    alloc = table.update(agvs)
    assert set(alloc.holders[0]) == {"f0", "f1", "f2"}
    assert "3 at the safety separation" in alloc.waits["late"].reason
    # once the front one has left, the late one is granted
    agvs[0] = _agv("f2", cells, route, skip=19)
    alloc = table.update(agvs)
    assert "late" in alloc.holders[0] and ("f2", 0) in alloc.released


@pytest.mark.parametrize("patience, joins", [(10, True), (0, False)])
def test_followers_join_a_stream_while_the_other_side_has_not_waited_long(patience, joins):
    table, cells = _table(aisle_plant(), patience_cycles=patience)
    route = ["w0", "a", "b", "w1"]
    lead = _agv("lead", cells, route, skip=12)  # inside, climbing
    down = _agv("down", cells, ["e1", "b", "a", "e0"], skip=4)
    table.update([lead, down])  # down waits since cycle 1
    follower = _agv("f", cells, route, skip=6)
    alloc = table.update([lead, down, follower])
    assert ("f" in alloc.holders[0]) == joins
    if not joins:
        assert alloc.waits["f"].kind == "yield" and "gives way to down" in alloc.waits["f"].reason
    assert alloc.waits["down"].kind == "busy"
    # after patience cycles the next follower gives way in any case
    for _ in range(patience):
        alloc = table.update([lead, down, follower])
    late = _agv("late", cells, route, skip=6)
    alloc = table.update([lead, down, follower, late])
    assert alloc.waits["late"].kind in ("yield", "busy")


def test_spur_is_granted_to_one_at_a_time_and_held_until_left():
    table, cells = _table(spur_plant())
    route = ["n0", "n1", "s", "n1", "n2", "n3"]
    first = _agv("first", cells, route, skip=7)
    second = _agv("second", cells, route, skip=3)
    alloc = table.update([first, second])
    assert alloc.holders == {0: ("first",)}
    assert alloc.waits["second"].kind == "busy"
    # second's spur starts at index 9 - 3 = 6: it may go to index 2 (3 cells before n1)
    assert alloc.allowed_cells["second"] == 3
    for skip in (12, 14, 17, 19):  # going in, at the dead end s, coming out
        first = _agv("first", cells, route, skip=skip)
        alloc = table.update([first, second])
        assert alloc.holders == {0: ("first",)}
    first = _agv("first", cells, route, skip=20)  # at n1 again: it has left
    alloc = table.update([first, second])
    assert alloc.holders == {0: ("second",)} and ("first", 0) in alloc.released


def test_exit_blocked_by_a_parked_agv():
    table, cells = _table(aisle_plant())
    up = _agv("up", cells, ["w0", "a", "b", "w1"], skip=6)
    # parked 1 m past b on b -> w1: within 1.5 m of the cells up needs after the aisle
    parked = _agv("parked", cells, ["b", "w1"], skip=2, active=False)
    alloc = table.update([up, parked])
    assert alloc.holders == {}
    w = alloc.waits["up"]
    assert w.kind == "blocked" and "parked" in w.reason
    # 2 m past b it is out of the way (b + 3 cells is 1.5 m from it)
    parked = _agv("parked", cells, ["b", "w1"], skip=7, active=False)
    assert table.update([up, parked]).holders == {0: ("up",)}


def test_restart_with_agvs_head_on_inside_grants_nobody_new():
    table, cells = _table(aisle_plant())
    up = _agv("up", cells, ["a", "b", "w1"], skip=2)
    down = _agv("down", cells, ["b", "a", "e0"], skip=3)
    newcomer = _agv("new", cells, ["w0", "a", "b", "w1"], skip=5)
    alloc = table.update([up, down, newcomer])
    assert set(alloc.found_inside) == {("up", 0), ("down", 0)}
    (c,) = alloc.conflicts
    assert c.block_id == 0 and set(c.agv_ids) == {"up", "down"} and "head-on" in c.reason
    assert alloc.waits["new"].kind == "conflict"
    assert set(alloc.holders[0]) == {"up", "down"}
    # neither is offered cells outside the aisle it does not hold; each keeps its path
    assert alloc.allowed_cells["up"] == len(up.path_ahead)
    # once down has gone, the conflict clears and the newcomer (going up too) may follow
    down = _agv("down", cells, ["b", "a", "e0"], skip=12)
    alloc = table.update([up, down, newcomer])
    assert alloc.conflicts == () and "new" in alloc.holders[0]


def test_aisle_and_spur_with_no_room_between_are_one_run():
    # an aisle a..b (b a branch), and a spur from b: a path into the spur and back is one run
    nodes = {"w0": (0, 0), "a": (4, 0), "b": (4, 3), "s": (4, 6), "w1": (0, 3)}
    lanes = [("w0", "a", False), ("a", "b", True), ("b", "s", True), ("b", "w1", False),
             ("w1", "w0", False), ("a", "w1", False)]
    p = _plant(nodes, lanes)
    table, cells = _table(p)
    names = [b.name for b in table.blocks]
    assert names == ["aisle a..b", "spur b..s"]
    route = ["w0", "a", "b", "s", "b", "a", "w1"]
    trip = _agv("trip", cells, route, skip=4)
    other = _agv("other", cells, ["w1", "w0", "a", "b", "w1"], skip=9)
    alloc = table.update([trip, other])
    assert alloc.held["trip"] == (0, 1) and alloc.waits["other"].kind == "busy"
    # while trip is in the spur it still holds the aisle: it comes back through it
    trip = _agv("trip", cells, route, skip=20)
    alloc = table.update([trip, other])
    assert alloc.held["trip"] == (0, 1)
    assert "other" not in alloc.holders.get(0, ())


def test_restrict_and_prefix():
    table, cells = _table(aisle_plant())
    up = _agv("up", cells, ["w0", "a", "b", "w1"], skip=7)
    down = _agv("down", cells, ["e1", "b", "a", "e0"], skip=6)
    snap = FleetSnapshot((up, down), time_s=3.0, cycle=1)
    alloc = table.update(snap.agvs)
    cut = table.restrict(snap, alloc)
    assert cut.agvs[0].path_ahead == up.path_ahead
    assert cut.agvs[1].path_ahead == down.path_ahead[:1] == alloc.prefix("down", down.path_ahead)
    assert (cut.time_s, cut.cycle) == (3.0, 1)


def test_table_input_errors():
    p = aisle_plant()
    cells = CellGraph(p, 0.5)
    with pytest.raises(ValueError, match="find_blocks\\(cells, config.min_separation_cells\\)"):
        BlockTable(find_blocks(cells, 2), cells, CFG)
    with pytest.raises(ValueError, match="stop_cells must be an integer >= the separation"):
        BlockTable(find_blocks(cells), cells, CFG, stop_cells=2)
    with pytest.raises(ValueError, match="request_cells"):
        BlockTable(find_blocks(cells), cells, CFG, request_cells=-1)
    table = BlockTable(find_blocks(cells), cells, CFG)
    a = _agv("x", cells, ["w0", "a"])
    with pytest.raises(ValueError, match="duplicate AGV id"):
        table.update([a, a])


# ---------------------------------------------------------------------------------------------
# Properties on random paths


def _random_walk(plant, rng, start, hops):
    """Plant nodes from ``start``, each hop along a lane, no U-turn except at a dead end."""
    g = plant.graph
    nodes = [start]
    for _ in range(hops):
        nxt = sorted(g.successors(nodes[-1]))
        if len(nodes) > 1 and len(nxt) > 1 and nodes[-2] in nxt:
            nxt.remove(nodes[-2])
        nodes.append(rng.choice(nxt))
    return nodes


def _grid_with_aisles(rng):
    """A 4x3 grid of nodes 3 m apart: a counter-clockwise one-way ring round the edge, inner
    lanes one-way or (often) two-way at random, and two 2.5 m dead-end spurs."""
    nodes = {f"{x}_{y}": (3 * x, 3 * y) for x in range(4) for y in range(3)}
    lanes = []
    for x in range(4):
        for y in range(3):
            for dx, dy in ((1, 0), (0, 1)):
                if x + dx > 3 or y + dy > 2:
                    continue
                a, b = f"{x}_{y}", f"{x + dx}_{y + dy}"
                if (dy == 0 and y in (0, 2)) or (dx == 0 and x in (0, 3)):
                    ccw = (dy == 0 and y == 0) or (dx == 0 and x == 3)
                    lanes.append((a, b, False) if ccw else (b, a, False))
                elif rng.random() < 0.6:
                    lanes.append((a, b, True))
                else:
                    lanes.append((a, b, False) if rng.random() < 0.5 else (b, a, False))
    nodes.update({"s0": (1.5, -2.5), "s1": (9, 8.5), "c0": (1.5, 0)})
    lanes = [ln for ln in lanes if ln[:2] != ("0_0", "1_0")]
    lanes += [("0_0", "c0", False), ("c0", "1_0", False), ("c0", "s0", True),
              ("3_2", "s1", True)]
    return _plant(nodes, lanes)


def _physical_direction(block, path):
    """+1 / -1: which way along ``block.cells`` the path first moves in or into the block;
    0 if it never does (worked out from the cells, not from the code under test)."""
    pos = {c: k for k, c in enumerate(block.cells)}
    for a, b in zip(path, path[1:]):
        if b in pos and a in pos:
            return 1 if pos[b] > pos[a] else -1
        if b in pos:  # entering from outside
            return 1 if a == block.entries[0] else -1
        if a in pos:  # leaving
            return -1 if b == block.entries[0] else 1
    return 0


PLANT_MAKERS = [
    lambda rng: load_plant(PLANTS / "two_way_aisle.yaml"),
    lambda rng: load_plant(PLANTS / "station_spur.yaml"),
    _grid_with_aisles,
]


@pytest.mark.parametrize("seed", range(12))
def test_block_table_properties_on_random_paths(seed):
    rng = random.Random(seed)
    plant = PLANT_MAKERS[seed % len(PLANT_MAKERS)](rng)
    cells = CellGraph(plant, 0.5)
    blocks = find_blocks(cells, SEP)
    if not blocks:
        pytest.skip("no blocks drawn")
    table = BlockTable(blocks, cells, CFG, patience_cycles=rng.choice([0, 10]))
    cell_block = {c: b.block_id for b in blocks for c in b.cells}
    outside = [n for n in plant.graph if cells.node_cell[n] not in cell_block]
    n_agvs = rng.randint(3, 7)
    cycles = 120
    routes = {f"agv{i}": cells.path_cells(_random_walk(plant, rng, rng.choice(outside), 300))
              for i in range(n_agvs)}
    index = dict.fromkeys(routes, 0)
    parked: dict[str, int] = {}  # AGV -> cycles left parked
    look = table.lookahead_cells + 40
    prev_held: dict[str, frozenset] = {}
    prev_path: dict[str, tuple] = {}
    moved: dict[str, int] = {}
    grants_seen = 0
    for _ in range(cycles):
        agvs = []
        for aid, route in routes.items():
            path = tuple(route[index[aid] : index[aid] + look])
            agvs.append(AgvSnapshot(aid, path, active=aid not in parked))
        order = list(routes)
        rng.shuffle(order)
        alloc = table.update(agvs, priority=order[: rng.randint(0, n_agvs)])
        assert alloc.conflicts == ()  # everyone started outside the blocks
        grants_seen += len(alloc.granted)
        for a in agvs:
            held = set(alloc.held[a.agv_id])
            # never offered a cell of a block it does not hold
            for c in a.path_ahead[: alloc.allowed_cells[a.agv_id]]:
                if c in cell_block:
                    assert cell_block[c] in held, (a.agv_id, c)
            # a grant is kept until the AGV has left: it was inside and is still inside, or
            # had not reached the block and moved no further than up to it
            for b in prev_held.get(a.agv_id, ()):
                cells_b = set(blocks[b].cells)
                old = prev_path[a.agv_id]
                went = old[: moved[a.agv_id] + 1]
                still_inside = a.path_ahead[0] in cells_b
                not_reached = not any(c in cells_b for c in went)
                if still_inside or not_reached:
                    assert b in held, (a.agv_id, b, "dropped before it left")
        for b, holders in alloc.holders.items():
            block = blocks[b]
            assert len(holders) <= block.capacity
            if block.kind == "spur":
                assert len(holders) == 1
            else:
                paths = {a.agv_id: a.path_ahead for a in agvs}
                dirs = {_physical_direction(block, paths[h]) for h in holders}
                assert not {1, -1} <= dirs, (b, holders)
        prev_held = {a: frozenset(h) for a, h in alloc.held.items()}
        prev_path = {a.agv_id: a.path_ahead for a in agvs}
        # move: each active AGV some cells within what it was offered
        for a in agvs:
            k = 0
            if a.agv_id not in parked:
                k = rng.randint(0, min(3, alloc.allowed_cells[a.agv_id] - 1))
            index[a.agv_id] += k
            moved[a.agv_id] = k
        for aid in list(parked):
            parked[aid] -= 1
            if parked[aid] <= 0:
                del parked[aid]
        if rng.random() < 0.05:
            parked[rng.choice(list(routes))] = rng.randint(1, 6)
    assert grants_seen > 0


def test_block_table_is_deterministic():
    def run():
        rng = random.Random(5)
        plant = load_plant(PLANTS / "two_way_aisle.yaml")
        cells = CellGraph(plant, 0.5)
        table = BlockTable(find_blocks(cells), cells, CFG)
        routes = [cells.path_cells(_random_walk(plant, rng, n, 200)) for n in ("w0", "e0", "e1")]
        index = [0, 0, 0]
        out = []
        for _ in range(60):
            agvs = [AgvSnapshot(f"agv{i}", tuple(r[index[i] : index[i] + 60]))
                    for i, r in enumerate(routes)]
            alloc = table.update(agvs)
            out.append((dict(alloc.allowed_cells), alloc.holders, alloc.granted))
            for i in range(3):
                index[i] += min(3, alloc.allowed_cells[f"agv{i}"] - 1)
        return out

    assert run() == run()


def test_lookahead_covers_a_spur_visit():
    table, cells = _table(spur_plant())
    spur = table.blocks[0]
    assert table.lookahead_cells >= table.request_cells + table.stop + 2 * len(spur.cells)
    assert np.all(table.map.block_of[list(spur.cells)] == 0)
