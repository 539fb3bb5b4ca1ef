"""Deadlocks of looping station tours with the block rule (control/tour_yield.py), found by
the soak (benchmarks/soak.py) on grid plants and reduced to small hand-made plants.

* **A tour that stays** (soak seed 173879092, grid3x3): agv01's tour between two stations at
  the ends of a corridor of two-way aisles shuttled inside it for good; the block rule never
  let the AGVs waiting at the corridor's mouth in. The holder now leaves the run at its
  nearest exit and comes back through a mouth, where it waits its turn.
* **A waiter in the way** (soak seed 642313784, grid4x3): a motion fault drove agv03 past
  its stop line to 0.5 m before the branch node g1_1, where agv04, holding the aisle, had to
  come out: neither could move. The waiter now drives on through the branch node by another
  way out, round, and back to its tour.

Each test drives the fleet manager in lockstep (snapshot, plan, every AGV moved along its
plan; the simulator's loop), checks that the AGVs stay apart and that no block ever has
holders that cannot all finish, and fails on the code before the rule: the AGVs there stand
still for good.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_fleet_manager.control.messages import TaskSpec
from agv_fleet_manager.control.tour_yield import TourShape, tour_shape
from agv_fleet_manager.core import plant_from_dict

from .conftest import greedy_manager

pytestmark = pytest.mark.sim


def _plant(name, nodes, lanes, stations):
    return plant_from_dict({
        "name": name,
        "nodes": [{"id": k, "x": x, "y": y} for k, (x, y) in nodes.items()],
        "lanes": [{"from": u, "to": v, "two_way": two} for u, v, two in lanes],
        "stations": [{"id": s, "node": n} for s, n in stations.items()],
        "routes": [], "fleet": [],
    }, source=f"test_tour_deadlocks {name}")


def _manager(plant, tours, starts):
    """Fleet manager (greedy, planner defaults) with a looping tour per AGV, each standing
    at its start node when the tour is resolved."""
    ids = list(tours)
    fm, cells = greedy_manager(plant, ids)
    for a in ids:
        fm.tracker.tracks[a].cell = cells.node_cell[starts[a]]
        assert fm.set_task(TaskSpec(f"tour-{a}", a, stations=tours[a], loop=True)) is None
    return fm, cells


def _place(fm, agv, node, cells_before):
    """Put ``agv`` on its tour ``cells_before`` cells before its first pass of ``node``."""
    v = fm.vehicles[fm.by_id[agv]]
    k = v.path.index(fm.cells.node_cell[node], v.loop_start)
    v.index = k - cells_before
    v.cell = v.cell_at(v.index)
    return v


class Lockstep:
    """The simulator's loop over a fleet manager: per cycle a snapshot, a plan, and every AGV
    moved along the plan's first ``execute_steps`` cells; the AGVs' cells are checked for
    the safety distance at every step, and the block table for conflicts every cycle."""

    def __init__(self, fm, cells):
        self.fm, self.cells = fm, cells
        self.t, self.cycle = 0.0, 0
        self.visits: dict[str, list[int]] = {v.agv_id: [] for v in fm.vehicles}
        self.yields = []

    def run(self, seconds):
        fm, cfg = self.fm, self.fm.config
        while self.t < seconds - 1e-9:
            out = fm.decide(fm.snapshot(self.cycle, self.t))
            assert out.validation_ok, out.notes
            alloc = fm.last_allocation
            assert alloc is None or not alloc.conflicts, alloc.conflicts
            self.yields += list(fm.last_yields)
            traj = np.asarray(out.plan.trajectories)
            for s in range(1, cfg.execute_steps + 1):
                self.t += cfg.dt_s
                fm.observe_step(traj[:, s], self.t)
                self._check()
            self.cycle += 1
        return self

    def _check(self):
        xy = self.cells.xy[[v.cell for v in self.fm.vehicles]]
        for i in range(len(xy)):
            for j in range(i + 1, len(xy)):
                d = math.dist(xy[i], xy[j])
                assert d >= self.fm.config.safety_distance_m - 1e-6, (
                    f"t={self.t}: {self.fm.vehicles[i].agv_id} and "
                    f"{self.fm.vehicles[j].agv_id} {d:.2f} m apart")
        for v in self.fm.vehicles:
            node = self.fm._cell_node.get(v.cell)
            if node is not None and (not self.visits[v.agv_id]
                                     or self.visits[v.agv_id][-1] != node):
                self.visits[v.agv_id].append(node)

    def stops(self, agv, node):
        """How many times ``agv`` came to ``node``."""
        return self.visits[agv].count(node)


# -- a tour that stays ------------------------------------------------------------------------

# A 20 m two-way aisle a <-> c (39 cells inside: one block), entered from the one-way lane
# d -> a and left by the one-way lane c -> e; e -> d closes the loop. The shuttle's tour
# [sa, sc] goes through the aisle and back (40 m; round by e and d is 60 m): it never leaves
# the aisle. The through tour [sd, sc] enters at a and leaves at c, like agv00 and agv02 at
# g0_0 in soak seed 173879092.
CORRIDOR = _plant(
    "corridor",
    {"a": (0.0, 0.0), "c": (20.0, 0.0), "e": (20.0, -10.0), "d": (0.0, -10.0)},
    [("a", "c", True), ("c", "e", False), ("e", "d", False), ("d", "a", False)],
    {"sa": "a", "sc": "c", "sd": "d"},
)


def _corridor():
    fm, cells = _manager(CORRIDOR, {"shuttle": ("sa", "sc"), "through": ("sd", "sc")},
                         {"shuttle": "a", "through": "d"})
    assert [b.name for b in fm.block_table.blocks] == ["aisle a..c"]
    _place(fm, "shuttle", "c", 20)  # in the aisle, half way to c
    _place(fm, "through", "a", 12)  # 6 m before a, on its way in
    return fm, cells


def test_shuttle_that_stays_in_the_aisle_lets_the_waiting_tour_through():
    fm, cells = _corridor()
    sim = Lockstep(fm, cells).run(240.0)
    # without the yield, "through" waited at a's stop line for good and never reached c
    assert sim.stops("through", "c") >= 2, sim.visits["through"]
    assert sim.stops("shuttle", "c") >= 2 and sim.stops("shuttle", "a") >= 2
    ys = [y for y in sim.yields if y.agv_id == "shuttle"]
    assert ys and all(y.kind == "stays" and y.waiters == ("through",) for y in ys)
    assert ys[0].exit_node == "c" and ys[0].via == ("e",) and ys[0].rejoin == "a"


def test_the_shuttle_yields_on_its_route_and_keeps_every_station():
    fm, cells = _corridor()
    v = fm.vehicles[fm.by_id["shuttle"]]
    old = v.path_ahead(60)
    sim = Lockstep(fm, cells)
    while not sim.yields:
        sim.run(sim.t + fm.config.period_s)
        assert sim.t < 60.0, "the shuttle did not yield"
    y = sim.yields[0]
    assert "gives way to through" in y.reason and "leaves its route at c" in y.reason
    # the new route is the old one up to c (every cell it may have been told), then out by
    # e and d back to station a, where the tour goes on as before
    new = v.path_ahead(200)
    c, a = cells.node_cell["c"], cells.node_cell["a"]
    k = new.index(c)
    assert new[: k + 1] == old[old.index(new[0]):][: k + 1]
    out = [fm._cell_node[x] for x in new[k:] if x in fm._cell_node][:4]
    assert out == ["c", "e", "d", "a"]
    shape = fm.tour_yields._shapes["shuttle"]
    assert isinstance(shape, TourShape)
    stops = {fm._cell_node[shape.cell_at(i)] for i in range(len(shape.path) + shape.lap)
             if shape.is_stop(i)}
    assert stops == {"a", "c"}
    assert v.cell_at(v.loop_start) == a  # the loop restarts at station a


def test_no_yield_while_nobody_waits():
    fm, cells = _manager(CORRIDOR, {"shuttle": ("sa", "sc")}, {"shuttle": "a"})
    sim = Lockstep(fm, cells).run(180.0)
    assert sim.yields == [] and sim.stops("shuttle", "c") >= 2


def test_tour_shape_names_the_stations_of_the_tracker_route():
    fm, cells = _corridor()
    v = fm.vehicles[fm.by_id["through"]]
    shape = tour_shape(v, cells, fm.routes)
    assert shape is not None and shape.path == v.path
    assert {fm._cell_node[v.path[i]] for i in shape.stops} == {"d", "c"}
    v.task = TaskSpec("x", "through", stations=("sa", "sc"), loop=True)  # not its route
    assert tour_shape(v, cells, fm.routes) is None


# -- a waiter in the way ----------------------------------------------------------------------

# A 10 m two-way aisle m <-> n between two branch nodes. The "holder" tour [sm_, se] goes
# through the aisle from m to n and out at n -> e, round by f and g back to m. The "waiter"
# tour [sp, sq] comes up p -> n, goes through the aisle the other way to m and out at
# m -> q, and back to p. The waiter stands 0.5 m before n (past its stop line, as agv03
# after its fault in soak seed 642313784) while the holder is in the aisle, heading for n:
# the holder cannot come out within the safety distance of the waiter, and the waiter is
# refused the aisle (head-on): both still for good, until the waiter drives on out of the
# way by n -> e, round by f and g, and back to its tour at q.
JUNCTION = _plant(
    "junction",
    {"m": (0.0, 0.0), "n": (10.0, 0.0), "e": (20.0, 0.0), "f": (20.0, 10.0),
     "g": (0.0, 10.0), "q": (0.0, -10.0), "p": (10.0, -10.0)},
    [("m", "n", True), ("n", "e", False), ("e", "f", False), ("f", "g", False),
     ("g", "m", False), ("m", "q", False), ("q", "p", False), ("p", "n", False)],
    {"sm_": "m", "se": "e", "sp": "p", "sq": "q"},
)


def _junction():
    fm, cells = _manager(JUNCTION, {"holder": ("sm_", "se"), "waiter": ("sp", "sq")},
                         {"holder": "m", "waiter": "p"})
    assert [b.name for b in fm.block_table.blocks] == ["aisle m..n"]
    _place(fm, "holder", "n", 14)  # 7 m before n: in the aisle, 3 m past m
    _place(fm, "waiter", "n", 1)  # 0.5 m before n: past its stop line (1.5 m)
    return fm, cells


def test_waiter_past_its_stop_line_gets_out_of_the_holders_way():
    fm, cells = _junction()
    sim = Lockstep(fm, cells).run(200.0)
    # without the yield both stood still for good: the holder 1.5 m before n, the waiter
    # 0.5 m before it
    assert sim.stops("holder", "e") >= 2, sim.visits["holder"]
    assert sim.stops("waiter", "q") >= 1, sim.visits["waiter"]
    ys = [y for y in sim.yields if y.agv_id == "waiter"]
    assert ys and ys[0].kind == "in_the_way" and ys[0].waiters == ("holder",)
    assert ys[0].exit_node == "n" and ys[0].via[0] == "e" and ys[0].rejoin == "q"
    assert all(y.agv_id == "waiter" for y in sim.yields)  # the holder never yields


def test_waiter_at_its_stop_line_waits_and_does_not_yield():
    fm, cells = _junction()
    _place(fm, "waiter", "n", 3)  # at its stop line: the holder comes out past it
    sim = Lockstep(fm, cells).run(120.0)
    assert sim.yields == []
    assert sim.stops("holder", "e") >= 1 and sim.stops("waiter", "q") >= 1
