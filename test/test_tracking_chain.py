"""Route progress and prediction over long silences and out-and-back tours: the two tracker
bugs the soak found (benchmarks/soak.py).

* A: a silent AGV is predicted along its whole chain of commands, however many were sent
  since its last state, not only the few the tracker keeps to judge states by.
* B: on a tour that comes back over the same cells (a dead-end spur), the index along the
  route never jumps to the way back while the AGV is still on the way out.
* A state stamped ahead of its arrival (an AGV whose clock runs fast: the soak's future_s
  breaches) is taken as of its arrival while the planner's clock runs on.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_fleet_manager.control import tracking
from agv_fleet_manager.control.messages import CommandSpec, StateReport, TaskSpec, WaypointSpec
from agv_fleet_manager.control.tracking import FleetTracker
from agv_fleet_manager.core import (
    CellGraph,
    PlanningConfig,
    RouteDatabase,
    load_plant,
    plant_from_dict,
)

from .conftest import ROOT

SPUR = ROOT / "config/plants/station_spur.yaml"


def cmd(cells, seq, t0, plan_id, agv="agv01", valid=5.0):
    wps = tuple(WaypointSpec(t0 + k, float(cells.xy[c, 0]), float(cells.xy[c, 1]), int(c))
                for k, c in enumerate(seq))
    return CommandSpec(agv, plan_id, t0, wps, valid, len(set(seq)) == 1)


def at(agv, t, xy):
    return StateReport(agv, t, float(xy[0]), float(xy[1]))


@pytest.fixture()
def circumference(paper_plant, paper_cells, config):
    tr = FleetTracker(paper_cells, RouteDatabase(paper_cells), ["agv01"], config, 0.5)
    assert tr.set_task(TaskSpec("t", "agv01", (), True, "circumference")) is None
    route = RouteDatabase(paper_cells).loop("circumference")
    i0 = route.index(paper_cells.node_cell["n0_0"])
    return tr, [route[(i0 + k) % len(route)] for k in range(60)]


@pytest.mark.parametrize("n_commands", [1, tracking.COMMAND_HISTORY,
                                        tracking.COMMAND_HISTORY + 1, 20])
def test_a_silent_agv_is_predicted_along_every_command_since(circumference, paper_cells,
                                                              n_commands):
    """One state at 0 s, then a command a second, each going on from where the one before
    put the AGV (one cell a second): wherever the chain ends, the snapshot puts it there,
    a fixed obstacle once its state is stale."""
    tr, cells_ahead = circumference
    tr.update_state(at("agv01", 0.0, paper_cells.xy[cells_ahead[0]]))
    for k in range(n_commands):
        tr.note_commands([cmd(paper_cells, cells_ahead[k:k + 6], float(k), k + 1)])
    now = n_commands + 0.5  # between the last command's second and third waypoints
    res = tr.snapshot(now, n_commands, stale_after_s=1.0)
    a = res.snapshot.agvs[0]
    assert a.cell == cells_ahead[n_commands], (n_commands, a, res.notes)
    assert not a.active and "agv01" in res.stale
    # it may have stopped anywhere since its state: every cell from where it reported itself
    # to where it is planned is kept clear of, even those of commands long forgotten
    assert res.regions["agv01"] == frozenset(cells_ahead[:n_commands]), res.regions


def test_a_chain_that_breaks_long_ago_is_not_followed(circumference, paper_cells):
    """A command that does not go on from where the one before put the AGV breaks the
    chain, even once it has left the history: the AGV then stands where it was seen."""
    tr, cells_ahead = circumference
    tr.update_state(at("agv01", 0.0, paper_cells.xy[cells_ahead[0]]))
    tr.note_commands([cmd(paper_cells, cells_ahead[0:6], 0.0, 1)])
    tr.note_commands([cmd(paper_cells, cells_ahead[3:9], 1.0, 2)])  # a jump: not a chain
    for k in range(2, 2 + 2 * tracking.COMMAND_HISTORY):
        tr.note_commands([cmd(paper_cells, cells_ahead[k + 2:k + 8], float(k), k + 1)])
    assert tr.tracks["agv01"].chain_broken
    a = tr.snapshot(12.0, 12, stale_after_s=1.0).snapshot.agvs[0]
    assert a.cell == cells_ahead[0]
    # a fresh state starts the chain again
    tr.update_state(at("agv01", 12.0, paper_cells.xy[cells_ahead[12]]))
    assert not tr.tracks["agv01"].chain_broken


def test_the_chain_passes_over_a_command_replaced_before_it_began(circumference, paper_cells):
    """Plan 2 is replaced (plan 3 starts no later) before it begins: plan 3 goes on from
    plan 1, and the chain holds through many commands after."""
    tr, cells_ahead = circumference
    tr.update_state(at("agv01", 0.0, paper_cells.xy[cells_ahead[0]]))
    tr.note_commands([cmd(paper_cells, cells_ahead[0:6], 0.0, 1)])
    tr.note_commands([cmd(paper_cells, [cells_ahead[4]] * 6, 1.0, 2)])  # would be a jump
    tr.note_commands([cmd(paper_cells, cells_ahead[1:7], 1.0, 3)])
    for k in range(2, 12):
        tr.note_commands([cmd(paper_cells, cells_ahead[k:k + 6], float(k), k + 2)])
    assert not tr.tracks["agv01"].chain_broken
    assert tr.snapshot(12.0, 12, stale_after_s=1.0).snapshot.agvs[0].cell == cells_ahead[12]


def spur_tracker():
    plant = load_plant(SPUR)
    cfg = PlanningConfig()
    cells = CellGraph(plant, cfg.cell_length_m)
    tr = FleetTracker(cells, RouteDatabase(cells), ["agv1"], cfg, 0.5)
    return tr, cells


@pytest.mark.parametrize("per_cell", [2, 3, 5, 10])
def test_index_never_jumps_to_the_way_back_on_a_spur(per_cell):
    """An AGV touring home and dock1 (the dock at the end of a two-way spur) reports
    ``per_cell`` times per cell, between cell centres: the tracker's index is always the
    cell it is nearest along the route, on the way in and on the way out."""
    tr, cells = spur_tracker()
    tr.update_state(at("agv1", 0.0, cells.xy[cells.node_cell["n0"]]))
    assert tr.set_task(TaskSpec("tour", "agv1", ("dock1", "home"), True)) is None
    v = tr.tracks["agv1"]
    path = v.path
    spur = cells.lane_cells[("n1", "s1")]
    assert len(set(spur) & set(path)) == len(spur)  # it goes down the spur and back
    t = 0.0
    for i in range(2 * len(path)):  # two laps
        a, b = cells.xy[v.cell_at(i)], cells.xy[v.cell_at(i + 1)]
        for j in range(1, per_cell + 1):
            f = j / per_cell
            t += 0.1
            assert tr.update_state(at("agv1", t, a + f * (b - a))) is None
            want = i + (1 if f > 0.5 + 1e-9 else 0)
            assert v.index == want, (i, f, v.index, want)


def test_index_follows_an_agv_a_little_behind_its_rounded_cell():
    """Localisation noise: just past half a segment, then a little behind half: the index
    stays (it does not drive backwards, nor jump to the way back over the same cells)."""
    tr, cells = spur_tracker()
    tr.update_state(at("agv1", 0.0, cells.xy[cells.node_cell["n0"]]))
    tr.set_task(TaskSpec("tour", "agv1", ("dock1", "home"), True))
    v = tr.tracks["agv1"]
    s1 = v.path.index(cells.node_cell["s1"])
    i = s1 - 3  # down the spur, three cells before the dock
    for k in range(i + 1):
        tr.update_state(at("agv1", 0.1 * (k + 1), cells.xy[v.path[k]]))
    a, b = cells.xy[v.path[i]], cells.xy[v.path[i + 1]]
    tr.update_state(at("agv1", 5.0, a + 0.6 * (b - a)))
    assert v.index == i + 1
    tr.update_state(at("agv1", 5.1, a + 0.45 * (b - a)))
    assert v.index == i + 1
    assert math.isclose(float(np.hypot(*(cells.xy[v.cell] - cells.xy[v.path[i + 1]]))), 0.0)


@pytest.mark.parametrize("clock_runs", [True, False])
def test_a_state_stamped_ahead_of_its_arrival(circumference, paper_cells, clock_runs):
    """While the clock runs on (wall time), a state cannot come from the future: stamped
    2 s ahead of its arrival, it is taken as of its arrival (the AGV's clock is fast; it was
    there then). While the clock stands still (lockstep) it keeps its stamp. Farther ahead
    than the tolerance, it is refused as a future stamp either way."""
    tr, cells_ahead = circumference
    tr.clock_runs = clock_runs
    assert tr.update_state(at("agv01", 12.0, paper_cells.xy[cells_ahead[0]]), now_s=10.0) is None
    assert tr.tracks["agv01"].stamp_s == (10.0 if clock_runs else 12.0)
    p = tr.update_state(at("agv01", 30.0, paper_cells.xy[cells_ahead[1]]), now_s=10.5)
    assert p is not None and p.kind == "future_stamp" and "30.000" in p.detail
    assert tr.tracks["agv01"].cell == cells_ahead[0]


def test_a_segment_that_only_passes_near_does_not_locate_the_agv():
    """A loop whose way back runs 0.5 m beside the way out (the off-plant tolerance): an
    AGV seen on a cell of the way back, further on than the segments searched first, is
    located there, not on the way out's segment that passes 0.5 m from it (it stood on one
    cell, the tracker had it on another, and every command was refused)."""
    plant = plant_from_dict({
        "name": "hairpin", "params": {"safety_distance_m": 0.4, "agv_length_m": 0.3,
                                      "agv_width_m": 0.2},
        "nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 20, "y": 0},
                  {"id": "c", "x": 20, "y": 0.5}, {"id": "d", "x": 0, "y": 0.5}],
        "lanes": [{"from": "a", "to": "b"}, {"from": "b", "to": "c"},
                  {"from": "c", "to": "d"}, {"from": "d", "to": "a"}],
        "routes": [{"id": "loop", "nodes": ["a", "b", "c", "d"]}],
        "fleet": [{"id": "r1", "route": "loop", "start": "a"}]}, "hairpin")
    cfg = PlanningConfig()
    cells = CellGraph(plant, cfg.cell_length_m)
    tr = FleetTracker(cells, RouteDatabase(cells), ["r1"], cfg, 0.5)
    tr.set_task(TaskSpec("t", "r1", (), True, "loop"))
    assert tr.update_state(at("r1", 0.0, cells.xy[cells.node_cell["a"]])) is None
    back = cells.lane_cells[("c", "d")]
    target = next(c for c in back if abs(cells.xy[c, 0] - 10.0) < 0.3)
    assert tr.update_state(at("r1", 1.0, cells.xy[target])) is None
    v = tr.tracks["r1"]
    assert v.cell == target, (v.cell, cells.xy[v.cell], cells.xy[target])
