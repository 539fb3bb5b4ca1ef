"""Plant files: loading, validation errors that name file/field/value, MovingAI maps."""

from __future__ import annotations

import copy

import pytest
import yaml

from agv_fleet_manager.core import CellGraph, PlantFileError, load_plant, plant_from_dict
from agv_fleet_manager.core.movingai import load_movingai_map, movingai_node
from agv_fleet_manager.core.plant_files import find_plant

from .conftest import PAPER, SHARED

BASE = {
    "name": "tiny",
    "nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 10, "y": 0},
              {"id": "c", "x": 10, "y": 10}],
    "lanes": [{"from": "a", "to": "b"}, {"from": "b", "to": "c"}, {"from": "c", "to": "a"}],
    "stations": [{"id": "s1", "node": "a"}, {"id": "s2", "node": "c"}],
    "routes": [{"id": "r", "nodes": ["a", "b", "c"]}],
    "fleet": [{"id": "agv1", "route": "r", "start": "a"}],
}


def test_paper_plant_matches_the_paper(paper_plant):
    assert len(paper_plant.fleet) == 10
    assert len(paper_plant.routes) == 4
    assert paper_plant.params.speed_mps == 0.5
    lengths = {d["length_m"] for _, _, d in paper_plant.graph.edges(data=True)}
    assert lengths == {10.0}
    circ = [r for r in paper_plant.routes.values() if r.priority]
    assert len(circ) == 1
    # the circumference visits every node on the plant's outer boundary
    xs = [paper_plant.xy(n)[0] for n in paper_plant.graph]
    ys = [paper_plant.xy(n)[1] for n in paper_plant.graph]
    boundary = {n for n in paper_plant.graph
                if paper_plant.xy(n)[0] in (min(xs), max(xs))
                or paper_plant.xy(n)[1] in (min(ys), max(ys))}
    assert boundary == set(circ[0].nodes)
    assert "RECONSTRUCTED" in PAPER.read_text()


def test_valid_tiny_plant_loads():
    p = plant_from_dict(copy.deepcopy(BASE), "tiny.yaml")
    assert p.graph.number_of_edges() == 3
    assert p.graph.edges["a", "b"]["length_m"] == 10.0


def _broken(mutate):
    d = copy.deepcopy(BASE)
    mutate(d)
    return d


@pytest.mark.parametrize(
    "mutate, where, words",
    [
        (lambda d: d["lanes"].append({"from": "a", "to": "zz"}), "lanes[3].to",
         "unknown node 'zz'"),
        (lambda d: d["nodes"].append({"id": "a", "x": 5, "y": 5}), "nodes[3].id", "duplicate"),
        (lambda d: d["nodes"].append({"id": "d", "x": 0, "y": 0}) or d["lanes"].append(
            {"from": "a", "to": "d"}), "lanes[3]", "zero-length"),
        (lambda d: d["nodes"][1].update(x="ten"), "nodes[1].x", "'ten'"),
        (lambda d: d["lanes"].append({"from": "a", "to": "b"}), "lanes[3]", "duplicate lane"),
        (lambda d: d["lanes"].append({"from": "b", "to": "b"}), "lanes[3]", "to itself"),
        (lambda d: d["routes"].append({"id": "q", "nodes": ["a", "c", "b"]}), "routes[1].nodes[0]",
         "no lane from 'a' to 'c'"),
        (lambda d: d["fleet"].append({"id": "agv2", "route": "nope", "start": "a"}),
         "fleet[1].route", "unknown route"),
        (lambda d: d["fleet"].append({"id": "agv1", "route": "r", "start": "b"}), "fleet[1].id",
         "duplicate AGV"),
        (lambda d: d["stations"].append({"id": "s3", "node": "q"}), "stations[2].node",
         "unknown node"),
        (lambda d: d.update(colour="red"), "top level", "unknown key"),
        (lambda d: d["lanes"].__setitem__(0, {"from": "a", "to": "b", "length_m": 3}),
         "lanes[0].length_m", "shorter than the straight distance"),
    ],
)
def test_bad_plant_errors_name_field_and_value(mutate, where, words):
    with pytest.raises(PlantFileError) as e:
        plant_from_dict(_broken(mutate), "bad.yaml")
    msg = str(e.value)
    assert msg.startswith("bad.yaml: ")
    assert where in msg
    assert words in msg


def test_unreachable_station():
    def mutate(d):
        d["nodes"].append({"id": "far", "x": 50, "y": 0})
        d["lanes"].append({"from": "b", "to": "far"})
        d["stations"].append({"id": "island", "node": "far"})

    with pytest.raises(PlantFileError, match="unreachable station"):
        plant_from_dict(_broken(mutate), "bad.yaml")


def test_lanes_crossing_without_a_node_are_rejected():
    d = {
        "nodes": [{"id": "w", "x": 0, "y": 5}, {"id": "e", "x": 10, "y": 5},
                  {"id": "s", "x": 5, "y": 0}, {"id": "n", "x": 5, "y": 10}],
        "lanes": [{"from": "w", "to": "e", "two_way": True},
                  {"from": "s", "to": "n", "two_way": True}],
    }
    with pytest.raises(PlantFileError, match="cross without a shared node"):
        plant_from_dict(d, "x.yaml")


def test_file_errors(tmp_path):
    with pytest.raises(PlantFileError, match="does not exist"):
        load_plant(tmp_path / "missing.yaml")
    bad = tmp_path / "broken.yaml"
    bad.write_text("nodes: [ {id: a, x: 0\n")
    with pytest.raises(PlantFileError, match="cannot parse"):
        load_plant(bad)
    ok = tmp_path / "ok.yaml"
    ok.write_text(yaml.safe_dump(BASE))
    assert load_plant(ok).name == "tiny"


def test_lane_not_a_whole_number_of_cells():
    d = copy.deepcopy(BASE)
    d["nodes"][1]["x"] = 10.2
    d["nodes"][2]["x"] = 10.2
    p = plant_from_dict(d, "odd.yaml")
    with pytest.raises(PlantFileError, match="whole number of cells"):
        CellGraph(p, 0.5)


def test_movingai_map(tmp_path):
    f = tmp_path / "t.map"
    f.write_text("type octile\nheight 3\nwidth 4\nmap\n..@.\n....\n@...\n")
    p = load_movingai_map(f)
    assert p.graph.number_of_nodes() == 10
    assert p.graph.has_edge(movingai_node(0, 0), movingai_node(1, 0))
    assert p.graph.has_edge(movingai_node(1, 0), movingai_node(0, 0))
    assert not p.graph.has_node(movingai_node(2, 0))
    assert p.graph.edges[movingai_node(0, 1), movingai_node(0, 0)]["length_m"] == 1.0
    bad = tmp_path / "bad.map"
    bad.write_text("type octile\nheight 3\nwidth 4\nmap\n....\n")
    with pytest.raises(PlantFileError, match="header says 3 rows"):
        load_movingai_map(bad)


@pytest.mark.skipif(not (SHARED / "movingai/random-32-32-10.map").exists(),
                    reason="shared MovingAI maps not present")
def test_movingai_benchmark_map_loads():
    p = load_plant(SHARED / "movingai/random-32-32-10.map")
    free = sum(row.count(".") for row in
               (SHARED / "movingai/random-32-32-10.map").read_text().splitlines()[4:])
    assert p.graph.number_of_nodes() == free


def test_find_plant_paths_and_shipped_names(tmp_path, monkeypatch):
    """A path is returned as given (YAML or .map); a shipped name in any of its spellings is
    the shipped file; anything else is a PlantFileError naming it."""
    monkeypatch.chdir(tmp_path)  # a name must not resolve through the working directory
    m = tmp_path / "t.map"
    m.write_text("type octile\nheight 1\nwidth 2\nmap\n..\n")
    assert find_plant(str(m)) == m
    assert find_plant(str(PAPER)) == PAPER
    for name in ("paper", "paper_plant", "paper_plant.yaml"):
        f = find_plant(name)
        assert f.resolve() == PAPER.resolve(), name
        assert load_plant(f).name == "paper_plant"
    with pytest.raises(PlantFileError, match="warp: file: .*not a shipped plant name"):
        find_plant("warp")


def test_nearest_cell_with_a_hint_is_the_trees_answer(paper_cells):
    """The hint (a cell the point is likely near) only saves the tree query: the same cell
    and distance for points near the hint, far from it, on a cell, half-way between two
    (a tie, which the tree decides) and off the plant."""
    import numpy as np

    rng = np.random.default_rng(3)
    xy = paper_cells.xy
    n = 3000
    base = rng.integers(0, len(xy), n)
    pts = xy[base] + rng.normal(0.0, 0.4, (n, 2))
    pts[::5] = xy[base[::5]]  # on a cell
    nb = [int(paper_cells.neighbours(int(c))[0]) for c in base[1::5]]
    pts[1::5] = 0.5 * (xy[base[1::5]] + xy[nb])  # half-way to a neighbour
    pts[2::5] += 30.0  # off the plant
    hints = np.where(rng.random(n) < 0.7, base, rng.integers(0, len(xy), n))
    hits = 0
    for (x, y), h in zip(pts, hints):
        want = paper_cells.nearest_cell(float(x), float(y))
        assert paper_cells.nearest_cell(float(x), float(y), int(h)) == want
        hits += paper_cells._nearest_around(float(x), float(y), int(h)) is not None
    assert hits > n // 3  # the hint answers most of those near it
