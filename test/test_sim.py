"""Simulator and metrics: safety is measured independently and can fail."""

from __future__ import annotations

import numpy as np
import pytest

from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.core import Plan
from agv_fleet_manager.sim.figures import waiting_map
from agv_fleet_manager.sim.simulator import Simulator


@pytest.mark.parametrize("name", ["conventional", "highs", "sa"])
def test_short_run_is_safe_and_measured(paper_plant, paper_cells, config, name):
    ctl = make_controller(name, paper_plant, paper_cells, config, seed=0)
    r = Simulator(paper_plant, paper_cells, config, ctl).run(120)
    assert r.collisions == 0 and r.near_misses == 0
    assert r.validator_rejections == 0
    assert 0.0 <= r.waiting_rate <= 1.0
    assert r.working_rate == pytest.approx(1 - r.waiting_rate)
    assert r.cycles == 40
    assert r.distance_m > 0
    assert r.latency_ms["p50"] <= r.latency_ms["p99"] <= r.latency_ms["max"]
    assert r.waiting_s_per_cell.sum() == pytest.approx(r.waiting_rate * 10 * 120)


class Reckless:
    """Drives every AGV at full speed whatever is ahead, never validated: a controller the
    simulator must catch."""

    name = "reckless"

    def __init__(self, K):
        self.K = K

    def plan(self, snap):
        traj = np.array([list(a.path_ahead[: self.K + 1]) for a in snap.agvs])
        return Plan(snap.cycle, tuple(a.agv_id for a in snap.agvs), traj,
                    np.full(len(traj), self.K), 0.0, self.name, "", None, {"total": 0.0})


def test_simulator_detects_collisions_it_did_not_cause(paper_plant, paper_cells, config):
    r = Simulator(paper_plant, paper_cells, config, Reckless(config.horizon_steps)).run(300)
    assert r.collisions > 0
    assert r.near_misses > 0
    assert r.min_distance_m < paper_plant.params.agv_length_m


def test_deadlock_counting(paper_plant, paper_cells, config):
    class Frozen(Reckless):
        name = "frozen"

        def plan(self, snap):
            traj = np.array([[a.cell] * (self.K + 1) for a in snap.agvs])
            return Plan(snap.cycle, tuple(a.agv_id for a in snap.agvs), traj,
                        np.zeros(len(traj), int), 0.0, self.name, "", None, {"total": 0.0})

    r = Simulator(paper_plant, paper_cells, config, Frozen(config.horizon_steps),
                  deadlock_timeout_s=30).run(90)
    assert r.deadlocks == 10
    assert r.waiting_rate == 1.0


def test_waiting_map_png(tmp_path, paper_plant, paper_cells, config):
    ctl = make_controller("conventional", paper_plant, paper_cells, config)
    r = Simulator(paper_plant, paper_cells, config, ctl).run(60)
    out = waiting_map(paper_cells, r.waiting_s_per_cell, tmp_path / "w.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
