"""Generated warehouses, start placement, MovingAI scenarios and task-route simulation."""

from __future__ import annotations

import networkx as nx
import pytest

from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.core import CellGraph, PlanningConfig, PlantFileError
from agv_fleet_manager.core.generators import warehouse_plant
from agv_fleet_manager.sim.scenarios import load_scen, separated_starts
from agv_fleet_manager.sim.simulator import OneShot, RandomGoals, Simulator

from .conftest import SHARED


def test_warehouse_is_strongly_connected_one_way():
    p = warehouse_plant(4, 6, 5, 2)
    assert nx.is_strongly_connected(p.graph)
    assert not any(p.graph.has_edge(v, u) for u, v in p.graph.edges)  # no head-on lanes
    assert any(d["pick"] for _, d in p.graph.nodes(data=True))
    assert {"in0", "out0"} <= set(p.stations)
    with pytest.raises(ValueError, match="must be even"):
        warehouse_plant(3, 4)


def test_separated_starts():
    p = warehouse_plant(4, 4, 4, 2)
    s = separated_starts(p, 20, 2.0, seed=1)
    xy = [p.xy(n) for n in s.values()]
    d = min(((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2) ** 0.5
            for i, a in enumerate(xy) for b in xy[i + 1:])
    assert d >= 2.0 - 1e-9
    with pytest.raises(ValueError, match="holds only"):
        separated_starts(p, 10_000, 2.0)


@pytest.mark.parametrize("name", ["greedy", "highs+split"])
def test_lifelong_and_one_shot(name):
    p = warehouse_plant(4, 4, 4, 2)
    cfg = PlanningConfig()
    cells = CellGraph(p, cfg.cell_length_m)
    picks = sorted(n for n, d in p.graph.nodes(data=True) if d["pick"])
    starts = separated_starts(p, 8, 2.0, seed=2)
    sim = Simulator(p, cells, cfg, make_controller(name, p, cells, cfg), starts=starts,
                    tasks=RandomGoals(picks, 0))
    r = sim.run(300)
    assert r.collisions == 0 and r.near_misses == 0
    assert r.tasks_done > 8
    goals = dict(zip(starts, reversed(list(starts.values()))))
    sim = Simulator(p, cells, cfg, make_controller(name, p, cells, cfg), starts=starts,
                    tasks=OneShot(goals))
    r = sim.run(600)
    assert r.collisions == 0 and r.near_misses == 0
    # Without detours (opt-in: Simulator(detours=DetourPolicy()), test_detours.py) parked AGVs
    # are fixed obstacles: some AGVs whose only path runs through a parked one cannot finish.
    # Those that finish are done.
    assert 0 < r.tasks_done <= len(starts)
    assert sum(a.done for a in sim.agvs) == r.tasks_done


def test_scen_loader(tmp_path):
    f = tmp_path / "x.scen"
    f.write_text("version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\t5.0\n0\tm.map\t4\t3\t1\t0\t2\t2\t3\n")
    assert load_scen(f, 2) == [("0,0", "3,2"), ("1,0", "2,2")]
    with pytest.raises(PlantFileError, match="has 2 agents"):
        load_scen(f, 3)
    bad = tmp_path / "bad.scen"
    bad.write_text("hello\n")
    with pytest.raises(PlantFileError, match="version 1"):
        load_scen(bad, 1)


@pytest.mark.skipif(not (SHARED / "movingai/warehouse-10-20-10-2-1-random-1.scen").exists(),
                    reason="shared MovingAI files not present")
def test_shared_scen_matches_its_map():
    from agv_fleet_manager.core import load_plant

    p = load_plant(SHARED / "movingai/warehouse-10-20-10-2-1.map")
    pairs = load_scen(SHARED / "movingai/warehouse-10-20-10-2-1-random-1.scen", 50)
    assert all(s in p.graph and g in p.graph for s, g in pairs)
