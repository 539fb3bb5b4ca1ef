"""Block rule deadlocks found by the soak (benchmarks/soak.py) on routes the rule binds
(fixed loop routes and looping station tours), each reduced to the rule that made it.

Soak seed 872745308 (station_spur, routes, 5 AGVs, greedy): agv03 was granted the spur
n4..s2 and waited at its stop line; agv00, ignoring its hold (a motion fault), drove into the
spur past it and was found inside. The spur was then in conflict, but agv03 kept its grant,
followed agv00 in and met it head-on there when agv00 came back from the dead end: both
still for good, and the three AGVs queued for the spur behind them. A grant to an AGV that
has not entered its run yet is now taken back when a block of the run is in conflict.

Expected cells are worked out by hand from the plants' coordinates (cells every 0.5 m along a
lane), as in test_blocks.py.
"""

from __future__ import annotations

import pytest

from agv_fleet_manager.control.blocks import BlockTable
from agv_fleet_manager.core import (
    AgvSnapshot,
    CellGraph,
    FleetSnapshot,
    PlanningConfig,
    plant_from_dict,
)
from agv_fleet_manager.core.blocks import find_blocks

from .conftest import greedy_manager

pytestmark = pytest.mark.unit

CFG = PlanningConfig()  # 0.5 m cells, 1.5 m = 3 cells separation, horizon 5


def _plant(nodes, lanes, routes):
    return plant_from_dict({
        "name": "t",
        "nodes": [{"id": n, "x": x, "y": y} for n, (x, y) in nodes.items()],
        "lanes": [{"from": u, "to": v, "two_way": two} for u, v, two in lanes],
        "stations": [],
        "routes": [{"id": r, "nodes": list(ns)} for r, ns in routes],
        "fleet": [],
    }, source="t.yaml")


# A 4 m square loop n0 n1 n2 n3 with a 3 m two-way spur from n1 (4,0) down to s (4,-3).
SPUR = _plant({"n0": (0, 0), "n1": (4, 0), "n2": (4, 4), "n3": (0, 4), "s": (4, -3)},
              [("n0", "n1", False), ("n1", "n2", False), ("n2", "n3", False),
               ("n3", "n0", False), ("n1", "s", True)],
              [("r", ("n0", "n1", "s", "n1", "n2", "n3"))])
SPUR_ROUTE = ["n0", "n1", "s", "n1", "n2", "n3"]
# Two loops sharing the two-way aisle a (4,0) - b (4,5): 5 m, 9 cells inside.
AISLE = _plant({"w0": (0, 0), "a": (4, 0), "b": (4, 5), "w1": (0, 5), "e0": (8, 0),
                "e1": (8, 5)},
               [("w0", "a", False), ("a", "b", True), ("b", "w1", False),
                ("w1", "w0", False), ("a", "e0", False), ("e0", "e1", False),
                ("e1", "b", False)],
               [("west", ("w0", "a", "b", "w1")), ("east", ("a", "e0", "e1", "b"))])


def _table(plant):
    cells = CellGraph(plant, 0.5)
    return BlockTable(find_blocks(cells, CFG.min_separation_cells), cells, CFG), cells


def _agv(aid, cells, nodes, skip=0, active=True):
    return AgvSnapshot(aid, tuple(cells.path_cells(nodes)[skip:]), active=active)


def test_grant_is_taken_back_from_a_waiter_when_an_intruder_is_found_in_the_spur():
    table, cells = _table(SPUR)
    # granted: 4 cells before n1 (n1 is at index 8 of the route, the spur from 9)
    waiter = _agv("waiter", cells, SPUR_ROUTE, skip=4)
    alloc = table.update([waiter])
    assert alloc.holders == {0: ("waiter",)} and alloc.granted == (("waiter", 0),)
    assert alloc.allowed_cells["waiter"] == len(waiter.path_ahead)
    # the intruder drove past its stop line on its own: found 1 m into the spur, going in
    intruder = _agv("intruder", cells, SPUR_ROUTE, skip=11)
    alloc = table.update([waiter, intruder])
    assert ("intruder", 0) in alloc.found_inside
    # the waiter has not entered: its grant is withdrawn, it waits at the stop line
    assert alloc.withdrawn == (("waiter", 0),) and ("waiter", 0) in alloc.released
    assert alloc.holders == {0: ("intruder",)} and alloc.conflicts == ()
    assert table.held("waiter") == frozenset()
    assert alloc.waits["waiter"].kind == "busy"
    # the spur starts at index 5 of the waiter's path: it may use indices 0..1
    assert alloc.allowed_cells["waiter"] == 5 - 3
    assert alloc.allowed_cells["intruder"] == len(intruder.path_ahead)
    # it is not granted again while the intruder is in (deeper, at the dead end, coming out)
    for skip in (14, 16, 19):
        intruder = _agv("intruder", cells, SPUR_ROUTE, skip=skip)
        alloc = table.update([waiter, intruder])
        assert alloc.holders == {0: ("intruder",)} and alloc.waits["waiter"].kind == "busy"
        assert alloc.withdrawn == ()
    # once the intruder has left the spur, the waiter is granted again
    intruder = _agv("intruder", cells, SPUR_ROUTE, skip=21)
    alloc = table.update([waiter, intruder])
    assert alloc.holders == {0: ("waiter",)} and ("waiter", 0) in alloc.granted


def test_head_on_intruder_in_an_aisle_takes_the_grant_from_the_one_outside():
    table, cells = _table(AISLE)
    up = _agv("up", cells, ["w0", "a", "b", "w1"], skip=4)  # granted, before the stop line
    assert table.update([up]).holders == {0: ("up",)}
    down = _agv("down", cells, ["e1", "b", "a", "e0"], skip=12)  # found inside, going down
    alloc = table.update([up, down])
    assert alloc.withdrawn == (("up", 0),) and alloc.holders == {0: ("down",)}
    assert alloc.waits["up"].kind == "busy" and "head-on" in alloc.waits["up"].reason
    assert alloc.allowed_cells["up"] == 9 - 4 - 3  # the aisle from index 5: 0..1


def test_holders_inside_keep_their_grants_in_a_conflict():
    table, cells = _table(AISLE)
    up = _agv("up", cells, ["w0", "a", "b", "w1"], skip=4)
    table.update([up])
    up = _agv("up", cells, ["w0", "a", "b", "w1"], skip=11)  # now inside, climbing
    down = _agv("down", cells, ["e1", "b", "a", "e0"], skip=12)  # found inside: head-on
    alloc = table.update([up, down])
    assert alloc.withdrawn == ()
    (c,) = alloc.conflicts
    assert set(c.agv_ids) == {"up", "down"} and "head-on" in c.reason
    assert alloc.allowed_cells["up"] == len(up.path_ahead)


def test_withdrawn_waiter_past_its_stop_line_waits_where_it_is():
    table, cells = _table(SPUR)
    waiter = _agv("waiter", cells, SPUR_ROUTE, skip=4)
    table.update([waiter])
    waiter = _agv("waiter", cells, SPUR_ROUTE, skip=7)  # 1 cell before n1: past the line
    intruder = _agv("intruder", cells, SPUR_ROUTE, skip=12)
    alloc = table.update([waiter, intruder])
    assert alloc.withdrawn == (("waiter", 0),)
    assert alloc.allowed_cells["waiter"] == 1
    assert "past the stop line" in alloc.waits["waiter"].reason


# Soak seed 813429542 (station_spur, tours, 4 AGVs, highs+split): agv01 waited for the spur
# n4..s2 at its stop line with agv02 queued behind it on the same lane. A fault parked agv01
# (off-plant pose) and its request was forgotten; agv02's went on ageing. When agv01 drove
# again both asked in the same cycle, agv02's request was the older one and agv02 was
# granted the spur, which it could not reach past agv01, while agv01 waited for the spur
# held behind it: both still for good. An AGV ahead on the same way into the block now goes
# first (parked, or asking), whatever the age of the requests.


def test_parked_agv_on_the_way_to_the_spur_blocks_the_grant_to_the_one_behind():
    table, cells = _table(SPUR)
    ahead = _agv("ahead", cells, SPUR_ROUTE, skip=5, active=False)  # parked 3 cells before n1
    behind = _agv("behind", cells, SPUR_ROUTE, skip=1)
    alloc = table.update([ahead, behind])
    assert alloc.holders == {}
    w = alloc.waits["behind"]
    assert w.kind == "blocked" and "ahead, parked at cell" in w.reason and "way to" in w.reason


def test_agv_ahead_on_the_way_into_the_spur_goes_first_whatever_the_request_age():
    table, cells = _table(SPUR)
    first = _agv("first", cells, SPUR_ROUTE, skip=13)  # inside: the spur is busy
    behind = _agv("behind", cells, SPUR_ROUTE, skip=1)
    table.update([first, behind])  # behind asks (since cycle 1); ahead is parked
    ahead = _agv("ahead", cells, SPUR_ROUTE, skip=5, active=False)
    alloc = table.update([first, ahead, behind])
    assert alloc.waits["behind"].kind == "busy"
    # first has left; ahead drives again and asks now, later than behind
    first = _agv("first", cells, SPUR_ROUTE, skip=21)
    ahead = _agv("ahead", cells, SPUR_ROUTE, skip=5)
    alloc = table.update([first, ahead, behind], priority=["behind"])
    assert alloc.waits["behind"].since_cycle < alloc.cycle
    assert alloc.holders == {0: ("ahead",)}
    w = alloc.waits["behind"]
    assert w.kind in ("blocked", "busy")
    # with ahead out of the way (and the spur free again), behind is granted
    ahead = _agv("ahead", cells, SPUR_ROUTE, skip=21)
    alloc = table.update([first, ahead, behind])
    assert alloc.holders == {0: ("behind",)}


def test_agv_ahead_that_leaves_the_branch_node_does_not_block():
    table, cells = _table(SPUR)
    out = _agv("out", cells, SPUR_ROUTE, skip=20)  # at n1 again, out of the spur, leaving
    nxt = _agv("next", cells, SPUR_ROUTE, skip=3)
    alloc = table.update([out, nxt])
    assert alloc.holders == {0: ("next",)}


# Soak seed 1418186270 (grid5x4, tours, 10 AGVs, greedy): agv07 held a run of two aisles (in
# the first, on to a station at the far end of the second and back) when a report fault made
# it inactive. The fleet manager showed it to the table as its cell only, so the table
# released the second aisle; agv08, behind it in the first, was granted the run, and agv07,
# driving again, waited at the end of the first aisle for the second, held by agv08, which
# could not pass it: both still for good (and agv06 behind them). The table now sees an
# inactive AGV along its route, and keeps the grants of the run it stands in.


def _run_manager():
    # a 10 m aisle a..b (b a branch) and a 3 m spur b..s, no room between them: one run
    plant = plant_from_dict({
        "name": "aisle_spur",
        "nodes": [{"id": k, "x": x, "y": y} for k, (x, y) in
                  {"w0": (0, 0), "a": (4, 0), "b": (4, 10), "s": (4, 13), "w1": (0, 10)}.items()],
        "lanes": [{"from": u, "to": v, "two_way": two} for u, v, two in
                  [("w0", "a", False), ("a", "b", True), ("b", "s", True),
                   ("b", "w1", False), ("w1", "w0", False)]],
        "stations": [],
        "routes": [{"id": "trip", "nodes": ["w0", "a", "b", "s", "b", "w1"]}],
        "fleet": [],
    }, source="test_block_deadlocks")
    ids = ["trip"]
    fm, cells = greedy_manager(plant, ids)
    assert fm.block_table is not None
    assert [b.name for b in fm.block_table.blocks] == ["aisle a..b", "spur b..s"]
    fm.place_on_route("trip", "trip", "w0")
    return fm, cells


def test_inactive_agv_inside_a_run_keeps_the_grant_of_the_rest_of_it():
    fm, cells = _run_manager()
    v = fm.vehicles[fm.by_id["trip"]]

    def snap(active):
        path = (tuple(v.cell_at(v.index + k) for k in range(fm.lookahead)) if active
                else (v.cell,))
        return FleetSnapshot((AgvSnapshot("trip", path, active=active),), time_s=0.0, cycle=0)

    v.index = v.path.index(cells.node_cell["a"]) - 4  # before the aisle: asks for the run
    v.cell = v.cell_at(v.index)
    fm._blocks(snap(True))
    assert fm.last_allocation.held["trip"] == (0, 1)
    v.index += 6  # 1 m into the aisle
    v.cell = v.cell_at(v.index)
    fm._blocks(snap(True))
    assert fm.last_allocation.held["trip"] == (0, 1)
    # a fault: inactive, an obstacle at its cell; it keeps the whole run
    fm._blocks(snap(False))
    alloc = fm.last_allocation
    assert alloc.held["trip"] == (0, 1) and alloc.released == ()
    fm._blocks(snap(True))
    assert fm.last_allocation.held["trip"] == (0, 1)
