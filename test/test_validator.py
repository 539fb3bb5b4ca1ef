"""The independent validator catches what it must and accepts what is safe."""

from __future__ import annotations

import numpy as np
import pytest

from agv_fleet_manager.core import AgvSnapshot, FleetSnapshot, PlanValidator, RouteDatabase


@pytest.fixture(scope="module")
def setup(paper_cells, config):
    v = PlanValidator(paper_cells, config.safety_distance_m, config.speed_mps, config.dt_s)
    loop = RouteDatabase(paper_cells).loop("circumference")
    return v, loop


def _snap(*paths):
    return FleetSnapshot(tuple(AgvSnapshot(f"a{i}", tuple(p)) for i, p in enumerate(paths)))


def test_following_at_the_safety_distance_is_ok(setup):
    v, loop = setup
    traj = np.array([loop[10:16], loop[7:13]])
    r = v.validate(_snap(loop[10:20], loop[7:20]), traj)
    assert r.ok, r.summary()
    assert r.min_distance_m == pytest.approx(1.5)


def test_closing_in_is_caught(setup):
    v, loop = setup
    traj = np.array([[loop[10]] * 6, loop[5:11]])  # leader holds, follower drives into it
    r = v.validate(_snap(loop[10:20], loop[5:20]), traj)
    assert not r.ok
    assert r.violations[0].kind == "separation"
    assert set(r.violations[0].agvs) == {"a0", "a1"}


def test_swap_is_caught_at_the_half_step(paper_cells, config):
    # a two-way aisle on a tiny plant: two AGVs swap adjacent cells (separation 1 cell)
    from agv_fleet_manager.core import CellGraph, PlanningConfig, plant_from_dict

    plant = plant_from_dict({
        "nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 2, "y": 0}],
        "lanes": [{"from": "a", "to": "b", "two_way": True}],
        "params": {"safety_distance_m": 0.4, "agv_length_m": 0.3},  # bodies fit 0.4 m
    })
    cfg = PlanningConfig(safety_distance_m=0.4)
    cells = CellGraph(plant, cfg.cell_length_m)
    v = PlanValidator(cells, cfg.safety_distance_m, cfg.speed_mps, cfg.dt_s)
    ab, ba = cells.lane_cells[("a", "b")], cells.lane_cells[("b", "a")]
    snap = FleetSnapshot((AgvSnapshot("x", ab[1:]), AgvSnapshot("y", ba[2:])))
    traj = np.array([[ab[1], ab[2]], [ab[2], ab[1]]])
    r = v.validate(snap, traj)
    assert not r.ok and r.violations[0].step == 0.5


def test_moves_must_follow_lanes_and_speed(setup):
    v, loop = setup
    skip = np.array([[loop[0], loop[2], loop[2]]])
    assert v.validate(_snap(loop[:10]), skip).violations[0].kind == "move"
    backwards = np.array([[loop[5], loop[4]]])
    assert v.validate(_snap(loop[5:10]), backwards).violations[0].kind == "move"
    wrong_start = np.array([[loop[6], loop[6]]])
    assert v.validate(_snap(loop[5:10]), wrong_start).violations[0].kind == "start"


def test_inactive_agv_must_hold(setup):
    v, loop = setup
    snap = FleetSnapshot((AgvSnapshot("a", tuple(loop[:10]), active=False),))
    assert not v.validate(snap, np.array([loop[0:3]])).ok
    assert v.validate(snap, np.array([[loop[0]] * 3])).ok


def test_crossing_at_an_intersection_is_measured_in_the_plane(paper_cells, config):
    """Two AGVs on different lanes 0.5 m from the same node are 1.0 m apart along lanes and
    at most that in the plane (0.71 m on perpendicular lanes)."""
    v = PlanValidator(paper_cells, config.safety_distance_m, config.speed_mps, config.dt_s)
    g = paper_cells.plant.graph
    node = next(n for n in g.nodes if g.in_degree(n) >= 2)
    u1, u2 = list(g.predecessors(node))[:2]
    c1 = paper_cells.lane_cells[(u1, node)][-2]
    c2 = paper_cells.lane_cells[(u2, node)][-2]
    plane = float(np.hypot(*(paper_cells.xy[c1] - paper_cells.xy[c2])))
    r = v.validate(FleetSnapshot((AgvSnapshot("a", (c1,)), AgvSnapshot("b", (c2,)))),
                   np.array([[c1, c1], [c2, c2]]))
    assert not r.ok and r.violations[0].kind == "separation"
    assert r.min_distance_m == pytest.approx(plane) and plane <= 1.0 + 1e-9
