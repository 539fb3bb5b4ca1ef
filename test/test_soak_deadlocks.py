"""Deadlocks the soak found (benchmarks/soak.py, issue 15), reduced to the rule that made them.

The block rule (control/blocks.py) judges each AGV on its route as the fleet manager shows it
to the table (``FleetManager._block_view``). On soak seeds 173879092, 642313784 and 1911213317
an AGV on a looping station tour drove into a two-way aisle to a station at its far end and
turned back there; the table had seen only the first part of that visit (the table's
``lookahead_cells`` cover one pass through one block, and a lagging AGV, planned where its
command puts it, was shown with the snapshot's cells only), took it for a pass, and granted a
follower the aisle behind it: the two met head-on in the aisle for good (the table never
takes a grant back, and the coordination rules leave loop routes alone).
"""

from __future__ import annotations

import pytest

from agv_fleet_manager.control.messages import TaskSpec
from agv_fleet_manager.core import AgvSnapshot, FleetSnapshot, plant_from_dict

from .conftest import greedy_manager

pytestmark = pytest.mark.unit

# w (0,0) -> a (4,0) one-way; a <-> b (14,0) a two-way 10 m aisle (19 cells inside at 0.5 m)
# between two junctions; a -> n (4,4) -> m (0,4) -> w and b -> c (18,0) -> d (18,8) -> e (0,8)
# -> w one-way. Station tour [w, b]: w -> a -> aisle -> b and back through the aisle (22 m;
# 38 m round by c) -> a -> n -> m -> w: it turns back at b, the aisle's far end, as the soak's
# tours did at a station on a grid junction.
NODES = {"w": (0.0, 0.0), "a": (4.0, 0.0), "b": (14.0, 0.0), "n": (4.0, 4.0), "m": (0.0, 4.0),
         "c": (18.0, 0.0), "d": (18.0, 8.0), "e": (0.0, 8.0)}
LANES = [("w", "a", False), ("a", "b", True), ("a", "n", False), ("n", "m", False),
         ("m", "w", False), ("b", "c", False), ("c", "d", False), ("d", "e", False),
         ("e", "w", False)]


def _manager():
    plant = plant_from_dict({
        "name": "turn_back_aisle",
        "nodes": [{"id": k, "x": x, "y": y} for k, (x, y) in NODES.items()],
        "lanes": [{"from": u, "to": v, "two_way": two} for u, v, two in LANES],
        "stations": [{"id": "sw", "node": "w"}, {"id": "sb", "node": "b"},
                     {"id": "sc", "node": "c"}],
        "routes": [], "fleet": [],
    }, source="test_soak_deadlocks")
    ids = ["lead", "follower"]
    fm, cells = greedy_manager(plant, ids)
    assert fm.block_table is not None
    assert [b.kind for b in fm.block_table.blocks] == ["aisle"]
    # the lead turns back at b; the follower passes through the aisle to c
    for a, stations in zip(ids, (("sw", "sb"), ("sw", "sc"))):
        fm.tracker.tracks[a].cell = cells.node_cell["w"]
        assert fm.set_task(TaskSpec(f"tour-{a}", a, stations=stations, loop=True)) is None
    return fm, cells


def _snapshot(fm, offsets=None):
    """Every AGV at its route index (plus ``offsets[agv]`` cells: planned where its command
    puts it, ahead of its last reported cell), its path the snapshot's lookahead."""
    agvs = []
    for v in fm.vehicles:
        j = (offsets or {}).get(v.agv_id, 0)
        path = tuple(v.cell_at(v.index + j + k) for k in range(fm.lookahead))
        agvs.append(AgvSnapshot(v.agv_id, path, active=True))
    return FleetSnapshot(tuple(agvs), time_s=0.0, cycle=0)


def _at(fm, agv, cells_before_a):
    """Put ``agv`` on its tour ``cells_before_a`` cells before node a (the aisle's entry)."""
    v = fm.vehicles[fm.by_id[agv]]
    k = v.path.index(fm.cells.node_cell["a"])
    v.index = k - cells_before_a + (len(v.path) if k < cells_before_a else 0)  # (a lap on)
    v.cell = v.cell_at(v.index)
    return v


@pytest.mark.parametrize("lagging", [False, True])
def test_block_view_shows_the_turn_at_the_aisles_far_end(lagging):
    fm, cells = _manager()
    table = fm.block_table
    lead = _at(fm, "lead", 8)  # asks for the aisle: its stop line is 5 cells ahead
    _at(fm, "follower", 30)
    offsets = {"lead": 2} if lagging else {}
    seen = {a.agv_id: a for a in fm._block_view(_snapshot(fm, offsets), table.lookahead_cells,
                                                table)}
    path = seen["lead"].path_ahead
    assert path[0] == lead.cell_at(lead.index + offsets.get("lead", 0))
    assert cells.node_cell["b"] in path  # the far end, where it turns
    visit = table._view(0, seen["lead"]).first[0]  # its visit as the table merges it
    assert visit.direction == "turn" and visit.leaves


def test_no_follower_is_granted_the_aisle_behind_an_agv_that_turns_back_in_it():
    """Seed 173879092 reduced: the lead asks for the aisle and gets it (the follower is still
    far behind); cycles later the follower reaches its stop line while the lead is inside.
    The follower must wait (the lead comes back the way it went in), and the two are never
    both granted the aisle."""
    fm, cells = _manager()
    lead = _at(fm, "lead", 8)
    follower = _at(fm, "follower", 13)  # close behind it, going through
    # the lead lags (a slow reporter, planned 2 cells on along its command), as in the soak
    for step in range(40):
        fm._blocks(_snapshot(fm, {"lead": 2}))
        alloc = fm.last_allocation
        assert not alloc.conflicts, f"step {step}: {alloc.conflicts}"
        for v in (lead, follower):  # both drive on where the table lets them
            if alloc.allowed_cells[v.agv_id] > 1:
                v.index += 1
                v.cell = v.cell_at(v.index)
    assert alloc.held["lead"] == (0,)  # inside, on its way back out
    assert alloc.held.get("follower", ()) == ()
    assert alloc.waits["follower"].kind == "busy"
