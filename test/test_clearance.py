"""Safety in the plane (issue 14): footprints in the plant file, conflicts from geometry in the
plane, the validator and the independent measurement.

Hand-built corners, crossings, merges and double lanes where the old rule (distance along the
lanes) passes and the plane rule refuses, in the validator and in the problem builder; the
rectangle tests against an independent polygon clipping; every backend's plans on random
plants measured by the simulator's measurement (not the validator).
"""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from agv_fleet_manager.control.conventional import ConventionalController
from agv_fleet_manager.core import (
    AgvSnapshot,
    CellGraph,
    FleetSnapshot,
    PlanningConfig,
    PlantFileError,
    PlanValidator,
    UnsafeSnapshotError,
    build_problem,
    plant_from_dict,
)
from agv_fleet_manager.core.clearance import plane_conflicts
from agv_fleet_manager.core.conflicts import check_separated
from agv_fleet_manager.core.plant import check_fleet_starts
from agv_fleet_manager.core.plant_model import Footprint, required_centre_distance
from agv_fleet_manager.sim.measure import PlaneMeter, corners, gaps, overlapping
from agv_fleet_manager.solvers import availability, backend_names, get_backend

from .conftest import random_instance
from .test_sim import overlap_area, rectangle

CFG = PlanningConfig()  # 0.5 m cells, 1.5 m safety distance, horizon 5 steps


def _plant(nodes: dict, lanes: list, **extra):
    return plant_from_dict({
        "nodes": [{"id": k, "x": x, "y": y} for k, (x, y) in nodes.items()],
        "lanes": [{"from": a, "to": b} for a, b in lanes], **extra})


def along_lanes_m(cells: CellGraph, a: int, b: int) -> float:
    """The old rule's distance: along the lanes (cell graph, each step its length)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    rows = np.repeat(np.arange(cells.num_cells), np.diff(cells.adj_indptr))
    w = np.hypot(*(cells.xy[cells.adj_indices] - cells.xy[rows]).T)
    g = csr_matrix((w, cells.adj_indices, cells.adj_indptr), shape=(cells.num_cells,) * 2)
    return float(dijkstra(g, directed=False, indices=a)[b])


def plane_m(cells, a, b) -> float:
    return float(np.hypot(*(cells.xy[a] - cells.xy[b])))


def _hold(cells, cfg, *agvs):
    """(snapshot, trajectories) of AGVs holding at the given cells."""
    snap = FleetSnapshot(tuple(AgvSnapshot(f"a{i}", (c,)) for i, c in enumerate(agvs)))
    return snap, np.repeat(np.array(agvs)[:, None], cfg.horizon_steps + 1, axis=1)


def _candidate(p, agv: int, advance: int) -> int:
    return int(p.agv_ptr[agv] + advance)


def _old_rule_conflict(cells, p, a: int, b: int, cfg) -> bool:
    """The old rule: closer than the safety distance along the lanes at some step."""
    return any(along_lanes_m(cells, int(p.positions[a, t]), int(p.positions[b, t]))
               < cfg.safety_distance_m - 1e-6 for t in range(1, cfg.horizon_steps + 1))


# -- corners, crossings, merges, double lanes ------------------------------------------------


def corner():
    """A 90° corner: east along y = 0 into c, then north."""
    p = _plant({"w": (-10, 0), "c": (0, 0), "n": (0, 10)}, [("w", "c"), ("c", "n")])
    return p, CellGraph(p, CFG.cell_length_m)


def test_corner_the_old_rule_passes_and_the_plane_rule_refuses():
    plant, cells = corner()
    into, out = cells.lane_cells[("w", "c")], cells.lane_cells[("c", "n")]
    a, b = into[-3], out[1]  # 1.0 m before the corner node, 0.5 m past it
    assert along_lanes_m(cells, a, b) == pytest.approx(1.5)  # the old rule: exactly safe
    assert plane_m(cells, a, b) == pytest.approx(math.hypot(1.0, 0.5))  # 1.12 m
    v = PlanValidator(cells, CFG.safety_distance_m, CFG.speed_mps, CFG.dt_s)
    r = v.validate(*_hold(cells, CFG, a, b))
    assert not r.ok and r.violations[0].kind == "separation"
    with pytest.raises(UnsafeSnapshotError, match="a0/a1"):
        check_separated(cells, np.array([a, b]), CFG.safety_distance_m, ("a0", "a1"))
    # In the problem: the follower 2 m before the node, the leader on it. The follower's
    # "advance 2" and the leader's "advance 1" end 1.0 m before / 0.5 m past the node.
    snap = FleetSnapshot((AgvSnapshot("f", tuple(into[-5:]) + out[1:]),
                          AgvSnapshot("l", out)))
    p = build_problem(cells, snap, CFG)
    pair = (_candidate(p, 0, 2), _candidate(p, 1, 1))
    assert not _old_rule_conflict(cells, p, *pair, CFG)
    assert pair in {tuple(x) for x in p.conflicts.tolist()}


def test_crossing_the_old_rule_passes_and_the_plane_rule_refuses():
    plant = _plant({"w": (-10, 0), "x": (0, 0), "e": (10, 0), "s": (0, -10), "n": (0, 10)},
                   [("w", "x"), ("x", "e"), ("s", "x"), ("x", "n")])
    cells = CellGraph(plant, CFG.cell_length_m)
    a, b = cells.lane_cells[("w", "x")][-3], cells.lane_cells[("s", "x")][-3]  # 1 m before
    assert along_lanes_m(cells, a, b) == pytest.approx(2.0)
    assert plane_m(cells, a, b) == pytest.approx(math.sqrt(2.0))
    v = PlanValidator(cells, CFG.safety_distance_m, CFG.speed_mps, CFG.dt_s)
    assert not v.validate(*_hold(cells, CFG, a, b)).ok
    cfg = PlanningConfig(merge_zones=False)  # the zone rule would keep them apart anyway
    wx, sx = cells.lane_cells[("w", "x")], cells.lane_cells[("s", "x")]
    snap = FleetSnapshot((AgvSnapshot("a", tuple(wx[-6:])), AgvSnapshot("b", tuple(sx[-6:]))))
    p = build_problem(cells, snap, cfg)  # each 2.5 m before; "advance 3": 1.0 m before
    pair = (_candidate(p, 0, 3), _candidate(p, 1, 3))
    assert not _old_rule_conflict(cells, p, *pair, cfg)
    assert pair in {tuple(x) for x in p.conflicts.tolist()}


def test_merge_at_an_acute_angle_the_old_rule_passes_and_the_plane_rule_refuses():
    # lanes into m from the west and from (-4, -3) (36.9° apart), out to the east
    plant = _plant({"w": (-10, 0), "d": (-4, -3), "m": (0, 0), "e": (10, 0)},
                   [("w", "m"), ("d", "m"), ("m", "e")])
    cells = CellGraph(plant, CFG.cell_length_m)
    a, b = cells.lane_cells[("w", "m")][-4], cells.lane_cells[("d", "m")][-4]  # 1.5 m before
    assert along_lanes_m(cells, a, b) == pytest.approx(3.0)
    assert plane_m(cells, a, b) == pytest.approx(math.hypot(1.5 - 1.2, 0.9))  # 0.95 m
    v = PlanValidator(cells, CFG.safety_distance_m, CFG.speed_mps, CFG.dt_s)
    assert not v.validate(*_hold(cells, CFG, a, b)).ok
    cfg = PlanningConfig(merge_zones=False)
    wm, dm = cells.lane_cells[("w", "m")], cells.lane_cells[("d", "m")]
    snap = FleetSnapshot((AgvSnapshot("a", tuple(wm[-8:])), AgvSnapshot("b", tuple(dm[-8:]))))
    p = build_problem(cells, snap, cfg)  # 3.5 m before; "advance 4": 1.5 m before
    pair = (_candidate(p, 0, 4), _candidate(p, 1, 4))
    assert not _old_rule_conflict(cells, p, *pair, cfg)
    assert pair in {tuple(x) for x in p.conflicts.tolist()}


def double_lane(offset_m: float):
    """Two opposite one-way lanes ``offset_m`` apart (east at y = 0, west above), joined at
    their ends: AGVs on them are far apart along the lanes, close in the plane."""
    p = _plant({"a0": (0, 0), "b0": (10, 0), "b1": (10, offset_m), "a1": (0, offset_m)},
               [("a0", "b0"), ("b0", "b1"), ("b1", "a1"), ("a1", "a0")])
    return p, CellGraph(p, CFG.cell_length_m)


def test_double_lane_the_old_rule_passes_and_the_plane_rule_refuses():
    plant, cells = double_lane(1.0)
    east, west = cells.lane_cells[("a0", "b0")], cells.lane_cells[("b1", "a1")]
    a, b = east[10], west[10]  # x = 5.0 and x = 5.0: side by side, 1.0 m apart
    assert along_lanes_m(cells, a, b) > 5.0
    assert plane_m(cells, a, b) == pytest.approx(1.0)
    v = PlanValidator(cells, CFG.safety_distance_m, CFG.speed_mps, CFG.dt_s)
    assert not v.validate(*_hold(cells, CFG, a, b)).ok
    snap = FleetSnapshot((AgvSnapshot("a", tuple(east[6:])), AgvSnapshot("b", tuple(west[6:]))))
    p = build_problem(cells, snap, CFG)  # x = 3 and x = 7, heading towards each other
    pair = (_candidate(p, 0, 4), _candidate(p, 1, 4))  # both at x = 5 at step 4
    assert not _old_rule_conflict(cells, p, *pair, CFG)
    assert pair in {tuple(x) for x in p.conflicts.tolist()}


def test_a_double_lane_between_the_same_two_nodes():
    """Two opposite one-way lanes between a and b, the westbound one 1.5 m to the right of
    its direction (``offset_m``): AGVs meeting on it pass each other without waiting, at
    the safety distance, and the plant file names the lanes' own nodes."""
    plant = plant_from_dict({
        "nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 10, "y": 0}],
        "lanes": [{"from": "a", "to": "b"}, {"from": "b", "to": "a", "offset_m": 1.5}],
        "routes": [{"id": "r", "nodes": ["a", "b"]}]})
    assert plant.xy("b~a#1") == (10.0, 1.5) and plant.xy("b~a#2") == (0.0, 1.5)
    assert plant.routes["r"].nodes == ("a", "b", "b~a#1", "b~a#2")
    cells = CellGraph(plant, CFG.cell_length_m)
    east = cells.lane_cells[("a", "b")]
    west = cells.lane_cells[("b~a#1", "b~a#2")]
    snap = FleetSnapshot((AgvSnapshot("e", tuple(east[6:])), AgvSnapshot("w", tuple(west[6:]))))
    p = build_problem(cells, snap, CFG)  # x = 3 eastbound and x = 7 westbound, 1.5 m apart
    best = get_backend("highs").solve(p, time_limit_s=5, seed=0)
    assert list(p.cand_advance[best.choice]) == [5, 5]  # both drive on, passing at x = 5
    v = PlanValidator(cells, CFG.safety_distance_m, CFG.speed_mps, CFG.dt_s)
    r = v.validate(snap, p.trajectories(best.choice))
    assert r.ok and r.min_distance_m == pytest.approx(1.5)
    with pytest.raises(PlantFileError, match=r"lanes\[1\]\.offset_m: 1\.5 m on a two-way"):
        plant_from_dict({"nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 10, "y": 0}],
                         "lanes": [{"from": "a", "to": "b", "two_way": True}]
                         + [{"from": "b", "to": "a", "offset_m": 1.5, "two_way": True}]})
    with pytest.raises(PlantFileError, match="duplicate lane 'b' -> 'a'"):
        plant_from_dict({"nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 10, "y": 0}],
                         "lanes": [{"from": "b", "to": "a"}, {"from": "b", "to": "a",
                                                              "offset_m": 1.5}]})


def test_double_lane_passing_is_caught_between_steps():
    """Lanes 1.45 m apart, AGVs passing half a cell out of phase: 1.53 m apart at every step,
    1.45 m at the half step in between (the move cliques)."""
    plant, cells = double_lane(1.45)
    east, west = cells.lane_cells[("a0", "b0")], cells.lane_cells[("b1", "a1")]
    ia = [k for k in range(len(east)) if abs(cells.xy[east[k], 0] - 4.5) < 1e-9][0]
    ib = [k for k in range(len(west)) if abs(cells.xy[west[k], 0] - 5.0) < 1e-9][0]
    traj = np.array([[east[ia], east[ia + 1]], [west[ib], west[ib + 1]]])  # 4.5->5, 5->4.5
    for t in (0, 1):
        assert plane_m(cells, traj[0, t], traj[1, t]) >= CFG.safety_distance_m
    snap = FleetSnapshot((AgvSnapshot("a", tuple(east[ia:])), AgvSnapshot("b", tuple(west[ib:]))))
    v = PlanValidator(cells, CFG.safety_distance_m, CFG.speed_mps, CFG.dt_s)
    r = v.validate(snap, traj)
    assert not r.ok and r.violations[0].step == 0.5
    assert r.min_distance_m == pytest.approx(1.45)
    p = build_problem(cells, snap, CFG)
    assert plane_conflicts(cells, CFG.safety_distance_m).move_cliques > 0
    pair = (_candidate(p, 0, 1), _candidate(p, 1, 1))
    assert pair in {tuple(x) for x in p.conflicts.tolist()}
    # and the measurement sees it too, between the steps only
    meter = PlaneMeter(CFG.safety_distance_m, [plant.params.footprint] * 2)
    xy = cells.xy
    mid = 0.5 * (xy[traj[:, 0]] + xy[traj[:, 1]])
    assert meter.measure(mid, np.array([0.0, math.pi])).near == {(0, 1)}
    assert not meter.measure(xy[traj[:, 1]], np.array([0.0, math.pi])).near


def test_turning_through_a_node_is_caught_between_steps():
    """1 m cells, 1 m safety distance (the MovingAI setting): one AGV enters a node from the
    west as another leaves it northwards. 1 m apart at both steps, 0.71 m halfway: the old
    rule (distinct lane steps) allowed it."""
    cfg = PlanningConfig(speed_mps=1.0, safety_distance_m=1.0, merge_zones=False)
    plant = _plant({"w": (-1, 0), "c": (0, 0), "n": (0, 1), "s": (0, -1)},
                   [("w", "c"), ("c", "n"), ("s", "c")],
                   params={"speed_mps": 1.0, "safety_distance_m": 1.0, "agv_length_m": 0.5})
    cells = CellGraph(plant, cfg.cell_length_m)
    w, c, n = (cells.node_cell[k] for k in ("w", "c", "n"))
    snap = FleetSnapshot((AgvSnapshot("a", (w, c, n)), AgvSnapshot("b", (c, n))))
    v = PlanValidator(cells, cfg.safety_distance_m, cfg.speed_mps, cfg.dt_s)
    r = v.validate(snap, np.array([[w, c], [c, n]]))
    assert not r.ok and r.violations[0].step == 0.5
    assert r.min_distance_m == pytest.approx(math.sqrt(0.5))
    p = build_problem(cells, snap, cfg)
    assert (_candidate(p, 0, 1), _candidate(p, 1, 1)) in {tuple(x) for x in p.conflicts.tolist()}
    # straight on is fine: following one cell behind
    snap2 = FleetSnapshot((AgvSnapshot("a", (cells.node_cell["s"], c, n)),
                           AgvSnapshot("b", (c, n))))
    assert v.validate(snap2, np.array([[cells.node_cell["s"], c], [c, n]])).ok


def test_the_index_is_exact_on_the_hand_built_plants():
    """Index conflicts equal the brute-force plane rule (every instant, sampled at 1/240 of a
    step) for every candidate pair of a crowded snapshot on each plant above."""
    from .test_problem import brute_force_conflicts

    plants = [corner()[0], double_lane(1.45)[0], double_lane(1.0)[0],
              _plant({"w": (-10, 0), "d": (-4, -3), "m": (0, 0), "e": (10, 0)},
                     [("w", "m"), ("d", "m"), ("m", "e")])]
    cfg = PlanningConfig(merge_zones=False)
    rng = random.Random(1)
    checked = 0
    for plant in plants:
        cells = CellGraph(plant, cfg.cell_length_m)
        lanes = list(cells.lane_cells.values())
        for _ in range(6):
            agvs = []
            for k in range(3):
                lane = rng.choice(lanes)
                i = rng.randrange(len(lane) - 1)
                agvs.append(AgvSnapshot(f"a{k}", tuple(lane[i:])))
            try:
                p = build_problem(cells, FleetSnapshot(tuple(agvs)), cfg)
            except (UnsafeSnapshotError, ValueError):
                continue
            got = {tuple(x) for x in p.conflicts.tolist()}
            assert got == brute_force_conflicts(p, cfg)
            checked += 1
    assert checked >= 8


# -- rectangles ------------------------------------------------------------------------------


def _random_bodies(rng, n):
    xy = rng.uniform(-1.5, 1.5, size=(n, 2, 2))
    h = rng.uniform(-math.pi, math.pi, size=(n, 2))
    size = rng.uniform(0.2, 1.2, size=(n, 2, 2))
    return xy, h, size


def test_overlap_and_gap_against_polygon_clipping_and_sampling():
    rng = np.random.default_rng(0)
    n = 200
    xy, h, size = _random_bodies(rng, n)
    ca = corners(xy[:, 0], h[:, 0], 0.5 * size[:, 0])
    cb = corners(xy[:, 1], h[:, 1], 0.5 * size[:, 1])
    ov = overlapping(ca, cb)
    gap = gaps(ca, cb)
    hits = 0
    for k in range(n):
        ra = rectangle(xy[k, 0], h[k, 0], *size[k, 0])
        rb = rectangle(xy[k, 1], h[k, 1], *size[k, 1])
        area = overlap_area(ra, rb)
        if area > 1e-6:
            assert ov[k] and gap[k] == 0.0, k
            hits += 1
        elif area == 0.0:
            assert not ov[k], k
            # the gap against points sampled densely on both outlines (2 mm apart)
            pa, pb = _outline(ra, 0.002), _outline(rb, 0.002)
            from scipy.spatial import cKDTree

            d = float(cKDTree(pb).query(pa)[0].min())
            assert gap[k] == pytest.approx(d, abs=3e-3), k
    assert 25 < hits < n - 25  # both kinds well represented


def _outline(poly, step):
    pts = []
    for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1]):
        m = max(2, int(math.hypot(x1 - x0, y1 - y0) / step))
        s = np.linspace(0, 1, m, endpoint=False)[:, None]
        pts.append(np.array([x0, y0]) + s * np.array([x1 - x0, y1 - y0]))
    return np.concatenate(pts)


def test_validator_collision_against_polygon_clipping():
    """The validator's own rectangle test (not the measurement's) on two AGVs on one lane
    at random offsets: a collision exactly when the bodies' intersection has an area."""
    plant = _plant({"a": (0, 0), "b": (10, 0)}, [("a", "b")],
                   params={"safety_distance_m": 0.6, "agv_length_m": 0.5, "agv_width_m": 0.3})
    cells = CellGraph(plant, 0.1)
    v = PlanValidator(cells, 0.6, 0.1, 1.0)
    lane = cells.lane_cells[("a", "b")]
    for gap_cells in range(1, 9):
        a, b = lane[20], lane[20 + gap_cells]
        snap = FleetSnapshot((AgvSnapshot("x", tuple(lane[20:])),
                              AgvSnapshot("y", tuple(lane[20 + gap_cells:]))))
        r = v.validate(snap, np.array([[a, a], [b, b]]))
        area = overlap_area(rectangle(cells.xy[a], 0.0, 0.5, 0.3),
                            rectangle(cells.xy[b], 0.0, 0.5, 0.3))
        kinds = {x.kind for x in r.violations}
        assert ("collision" in kinds) == (area > 1e-9), gap_cells
        assert ("separation" in kinds) == (gap_cells * 0.1 < 0.6 - 1e-6)


def test_the_corner_of_the_issue():
    """Issue 14: two 1.0 x 0.6 m AGVs 0.75 m from a 90° node on its two lanes (mid-move):
    1.5 m apart along the lanes, 1.06 m in the plane, bodies overlapping by a 5 x 5 cm
    corner."""
    meter = PlaneMeter(1.5, [Footprint(1.0, 0.6)] * 2)
    m = meter.measure(np.array([[-0.75, 0.0], [0.0, 0.75]]), np.array([0.0, math.pi / 2]))
    assert m.min_centre_m == pytest.approx(0.75 * math.sqrt(2))
    assert m.contact == {(0, 1)} and m.near == {(0, 1)}
    ra = rectangle((-0.75, 0.0), 0.0, 1.0, 0.6)
    rb = rectangle((0.0, 0.75), math.pi / 2, 1.0, 0.6)
    assert overlap_area(ra, rb) == pytest.approx(0.05 * 0.05)


# -- plant files -----------------------------------------------------------------------------


def _fleet_plant(params=None, fleet=None):
    d = {"nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 10, "y": 0},
                   {"id": "c", "x": 10, "y": 10}],
         "lanes": [{"from": "a", "to": "b"}, {"from": "b", "to": "c"}, {"from": "c", "to": "a",
                                                                       "length_m": 15.0}],
         "routes": [{"id": "r", "nodes": ["a", "b", "c"]}],
         "fleet": fleet or [{"id": "agv1", "route": "r", "start": "a"}]}
    if params is not None:
        d["params"] = params
    return plant_from_dict(d, source="f.yaml")


def test_footprints_in_the_plant_file():
    p = _fleet_plant()
    assert p.params.agv_width_m == pytest.approx(0.6)  # default: 0.6 x the length
    assert p.footprint("agv1") == Footprint(1.0, 0.6) == p.footprint("not-in-the-fleet")
    p = _fleet_plant({"agv_length_m": 0.8, "agv_width_m": 0.5, "safety_distance_m": 1.4},
                     [{"id": "big", "route": "r", "start": "a", "agv_length_m": 1.2,
                       "agv_width_m": 0.8},
                      {"id": "long", "route": "r", "start": "b", "agv_length_m": 1.0}])
    assert p.footprint("big") == Footprint(1.2, 0.8)
    assert p.footprint("long") == Footprint(1.0, 0.6)  # its own length, the default ratio
    assert p.footprint("other") == Footprint(0.8, 0.5)
    assert required_centre_distance(p.footprint("big"), p.footprint("other")) == \
        pytest.approx(0.5 * (math.hypot(1.2, 0.8) + math.hypot(0.8, 0.5)))


def test_a_safety_distance_below_what_the_bodies_need_is_refused():
    with pytest.raises(PlantFileError, match=r"f\.yaml: params\.safety_distance_m: 1\.1 m is "
                       r"below the 1\.166 m .*raise safety_distance_m to at least 1\.166 m"):
        _fleet_plant({"safety_distance_m": 1.1})
    _fleet_plant({"safety_distance_m": 1.17})  # above the diagonal of 1.0 x 0.6
    # one big AGV in the fleet: the pair it forms with the plant's default body
    with pytest.raises(PlantFileError, match=r"fleet\[0\]"):
        _fleet_plant({"safety_distance_m": 1.2},
                     [{"id": "big", "route": "r", "start": "a", "agv_length_m": 1.5}])
    with pytest.raises(PlantFileError, match=r"fleet\[0\]\.agv_width_m: must be > 0"):
        _fleet_plant(None, [{"id": "x", "route": "r", "start": "a", "agv_width_m": 0}])
    with pytest.raises(PlantFileError, match=r"fleet\[0\]: unknown key\(s\) \['agv_lenght_m'\]"):
        _fleet_plant(None, [{"id": "x", "route": "r", "start": "a", "agv_lenght_m": 1.0}])


def test_starts_that_cannot_be_safe_are_reported(tmp_path):
    p = _fleet_plant(None, [{"id": "x", "route": "r", "start": "a"},
                            {"id": "y", "route": "r", "start": "a"}])
    (e,) = check_fleet_starts(p)
    assert e.where == "fleet[1].start" and "'y' starts on node 'a', where AGV 'x'" in str(e)
    assert not check_fleet_starts(_fleet_plant(None, [{"id": "x", "route": "r", "start": "a"},
                                                      {"id": "y", "route": "r", "start": "b"}]))
    close = plant_from_dict({
        "nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 1, "y": 0},
                  {"id": "c", "x": 1, "y": 5}],
        "lanes": [{"from": "a", "to": "b"}, {"from": "b", "to": "c"},
                  {"from": "c", "to": "a", "length_m": 5.5}],
        "routes": [{"id": "r", "nodes": ["a", "b", "c"]}],
        "fleet": [{"id": "x", "route": "r", "start": "a"}, {"id": "y", "route": "r",
                                                           "start": "b"}]}, source="c.yaml")
    (e,) = check_fleet_starts(close)
    assert str(e).startswith("c.yaml: fleet[1].start: AGV 'y' starts on node 'b', 1.000 m")
    from agv_fleet_manager.sim.simulator import Simulator

    with pytest.raises(ValueError, match="cannot start safely"):
        Simulator(close, CellGraph(close, 0.5), CFG, object())
    # the command line refuses it with file, field and value
    import yaml

    from agv_fleet_manager.cli import main

    f = tmp_path / "close.yaml"
    f.write_text(yaml.safe_dump({
        "nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 1, "y": 0},
                  {"id": "c", "x": 1, "y": 5}],
        "lanes": [{"from": "a", "to": "b"}, {"from": "b", "to": "c"},
                  {"from": "c", "to": "a", "length_m": 5.5}],
        "routes": [{"id": "r", "nodes": ["a", "b", "c"]}],
        "fleet": [{"id": "x", "route": "r", "start": "a"},
                  {"id": "y", "route": "r", "start": "b"}]}))
    assert main(["plants", "check", str(f)]) == 1


def test_mid_lane_starts():
    """``start_offset_m``: an AGV starts that far along its route after its start node; the
    start check measures in the plane from there, the simulator places it there."""
    fleet = [{"id": "x", "route": "r", "start": "a", "start_offset_m": 2.0},
             {"id": "y", "route": "r", "start": "a", "start_offset_m": 4.0},
             {"id": "z", "route": "r", "start": "b", "start_offset_m": 12.5}]  # round c
    p = _fleet_plant(None, fleet)
    assert [p.start_xy(f) for f in p.fleet[:2]] == [(2.0, 0.0), (4.0, 0.0)]
    # 10 m to c, then 2.5 m of the 15 m lane c -> a (straight from (10, 10) to (0, 0))
    assert p.start_xy(p.fleet[2]) == pytest.approx((10 - 10 / 6, 10 - 10 / 6))
    assert not check_fleet_starts(p)
    cells = CellGraph(p, CFG.cell_length_m)
    from agv_fleet_manager.control.factory import make_controller
    from agv_fleet_manager.sim.simulator import Simulator

    sim = Simulator(p, cells, CFG, make_controller("highs", p, cells, CFG))
    got = [tuple(cells.xy[v.cell]) for v in sim.agvs]
    assert got[:2] == [(2.0, 0.0), (4.0, 0.0)]
    assert got[2] == pytest.approx(p.start_xy(p.fleet[2]))
    # the ROS mock AGVs start where the simulator does (CellGraph.cell_along)
    starts = [cells.cell_along(p.route_hops(f.route, f.start), f.start_offset_m)
              for f in p.fleet]
    assert starts == [v.cell for v in sim.agvs]
    r = sim.run(60)
    assert r.collisions == 0 and r.near_misses == 0 and r.working_rate > 0.5
    # too close in the plane, or off the route, or between cells
    (e,) = check_fleet_starts(_fleet_plant(None, [fleet[0], {**fleet[1], "start_offset_m": 3.0}]))
    assert "'y' starts on node 'a' + 3 m, 1.000 m in the plane from the start (node 'a' + 2 m)" \
        in str(e)
    with pytest.raises(PlantFileError, match=r"fleet\[0\]\.start_offset_m: 40.0 m is not on "
                       r"route 'r' after node 'a' \(35 m round\)"):
        _fleet_plant(None, [{**fleet[0], "start_offset_m": 40.0}])
    with pytest.raises(PlantFileError, match="1.2 m is not on a cell"):
        Simulator(_fleet_plant(None, [{**fleet[0], "start_offset_m": 1.2}]), cells, CFG,
                  make_controller("highs", p, cells, CFG))


def test_plants_check_prints_the_clearance(capsys):
    from agv_fleet_manager.cli import main

    from .conftest import PAPER

    assert main(["plants", "check", str(PAPER)]) == 0
    out = capsys.readouterr().out
    assert "AGV bodies 1 x 0.6 m; safety distance 1.5 m between centres in the plane: bodies " \
        "at least 0.33 m apart in any headings, 0.50 m nose to tail" in out


# -- the conventional controller -------------------------------------------------------------


def test_conventional_follows_round_a_corner_in_the_plane():
    """The leader stands 0.5 m past a corner; the follower, 2 m before it, may come to 1.5 m
    before the node (1.58 m in the plane) but not to 1.0 m (1.12 m; 1.5 m along lanes,
    which the old car-following allowed)."""
    plant, cells = corner()
    into, out = cells.lane_cells[("w", "c")], cells.lane_cells[("c", "n")]
    snap = FleetSnapshot((AgvSnapshot("f", tuple(into[-5:]) + out[1:]),
                          AgvSnapshot("l", tuple(out[1:]), active=False)))
    plan = ConventionalController(cells, CFG).plan(snap)
    assert plan.trajectory("f") == (into[-5], into[-4]) + (into[-4],) * 4
    v = PlanValidator(cells, CFG.safety_distance_m, CFG.speed_mps, CFG.dt_s)
    assert v.validate(snap, plan.trajectories).ok


# -- every backend, measured by the simulator's measurement ------------------------------------


BACKENDS = [b for b in backend_names() if b != "neal" and availability(b)]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_agvs=st.integers(2, 5), size=st.integers(2, 4))
def test_no_backend_brings_bodies_closer_than_the_safety_distance(seed, n_agvs, size):
    """Every backend's plan, played as motion (24 points per step) through the simulator's
    own measurement in the plane: centres never closer than the safety distance, bodies
    never overlapping."""
    inst = random_instance(seed, n_agvs=n_agvs, cols=size, rows=size)
    assume(inst is not None)
    cells, snap, cfg = inst
    p = build_problem(cells, snap, cfg)
    ids = [a.agv_id for a in snap.agvs]
    meter = PlaneMeter(cfg.safety_distance_m, [cells.plant.footprint(i) for i in ids])
    xy = cells.xy
    for name in BACKENDS:
        if name == "exact" and np.bincount(p.components[p.cand_agv]).max() > 20:
            continue
        res = get_backend(name).solve(p, time_limit_s=2, seed=seed)
        assert res.feasible, name
        traj = p.trajectories(res.choice)
        heading = np.zeros(len(ids))
        for t in range(traj.shape[1] - 1):
            a, b = xy[traj[:, t]], xy[traj[:, t + 1]]
            d = b - a
            heading = np.where(np.hypot(*d.T) > 0, np.arctan2(d[:, 1], d[:, 0]), heading)
            for f in np.linspace(0.0, 1.0, 25):
                m = meter.measure(a + f * d, heading)
                assert not m.near and not m.contact, (name, t, f, m.centre_m)
                assert m.min_centre_m >= cfg.safety_distance_m - 1e-6, name


def test_random_plants_have_corner_conflicts_for_the_property_test():
    """The random plants of the property test do exercise the plane rule: conflicting cell
    pairs far apart along the lanes that the lane balls miss."""
    seen = 0
    for seed in range(5):
        inst = random_instance(seed, n_agvs=2)
        if inst is None:
            continue
        cells, _, cfg = inst
        seen += plane_conflicts(cells, cfg.safety_distance_m).uncovered_cell_pairs
    assert seen > 0


def test_the_cliques_are_cliques_and_cover_every_conflicting_pair():
    """On the paper plant: each cell clique is a set of cells pairwise closer than the safety
    distance (nothing safe forbidden), and every such pair shares a lane ball or a clique
    (nothing unsafe allowed)."""
    from agv_fleet_manager.core import load_plant

    from .conftest import PAPER

    plant = load_plant(PAPER)
    cells = CellGraph(plant, CFG.cell_length_m)
    rule = plane_conflicts(cells, CFG.safety_distance_m)
    members: dict[int, list[int]] = {}
    for c in range(cells.num_cells):
        for q in rule.cell_clique[rule.cell_ptr[c]:rule.cell_ptr[c + 1]]:
            members.setdefault(int(q), []).append(c)
    assert len(members) == rule.cell_cliques > 0
    for ms in members.values():
        for a, b in itertools.combinations(ms, 2):
            assert plane_m(cells, a, b) < CFG.safety_distance_m
    bptr, bidx = cells.balls(rule.ball_radius)
    share = set()
    for x in range(cells.num_cells):
        ball = bidx[bptr[x]:bptr[x + 1]].tolist()
        share.update((min(a, b), max(a, b)) for a, b in itertools.combinations(ball, 2))
    for ms in members.values():
        share.update(itertools.combinations(sorted(ms), 2))
    for a in range(cells.num_cells):
        for b in range(a + 1, cells.num_cells):
            if plane_m(cells, a, b) < CFG.safety_distance_m - 1e-9:
                assert (a, b) in share, (a, b)
