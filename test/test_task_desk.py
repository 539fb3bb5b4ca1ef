"""The task desk (control/task_desk.py): every task answered, transport orders assigned and
driven leg by leg, cancels, and the lifecycle checked against an independent trace of where
each AGV really was (the simulator's cells, recorded step by step outside the desk)."""

from __future__ import annotations

import numpy as np
import pytest

from agv_fleet_manager.control.detours import DetourPolicy
from agv_fleet_manager.control.factory import make_controller
from agv_fleet_manager.control.messages import TaskSpec
from agv_fleet_manager.control.task_board import TaskState, TransitionError
from agv_fleet_manager.control.task_desk import TaskDesk
from agv_fleet_manager.control.tasks import TaskSource
from agv_fleet_manager.core import CellGraph, PlanningConfig
from agv_fleet_manager.core.generators import warehouse_plant
from agv_fleet_manager.sim.scenarios import separated_starts
from agv_fleet_manager.sim.simulator import Simulator

S = TaskState
CFG = PlanningConfig()


class Parks(TaskSource):
    """No goals of its own: an AGV that arrives parks (the desk gives the tasks)."""

    def next_goal(self, agv_id, at_node):
        return None


class Run:
    """A simulator hosting the fleet manager, with the desk stepped after every cycle and
    every AGV's cell recorded at every time step (the independent trace)."""

    def __init__(self, n_agvs=8, n_stations=16, seed=0, detours=True, backend="greedy"):
        plant = warehouse_plant(4, 4, 6, 2)
        picks = sorted(n for n, d in plant.graph.nodes(data=True) if d["pick"])
        rng = np.random.default_rng(seed)
        chosen = sorted(rng.choice(len(picks), size=n_stations, replace=False))
        plant.stations.update({f"s{k:02d}": picks[i] for k, i in enumerate(chosen)})
        self.plant, self.cells = plant, CellGraph(plant, CFG.cell_length_m)
        starts = separated_starts(plant, n_agvs, 2.0, seed)
        self.sim = Simulator(plant, self.cells, CFG,
                             make_controller(backend, plant, self.cells, CFG, seed=seed),
                             starts=starts, tasks=Parks(),
                             detours=DetourPolicy() if detours else None)
        self.fm = self.sim.manager
        self.desk = TaskDesk(self.fm)
        self.events = []
        self.trace: dict[str, list[tuple[float, int]]] = {a: [] for a in starts}
        self.cycles = 0
        observe = self.fm.observe_step

        def recording(cells_now, time_s):
            for v, c in zip(self.fm.vehicles, cells_now):
                self.trace[v.agv_id].append((time_s, int(c)))
            return observe(cells_now, time_s)

        self.fm.observe_step = recording
        self.actions = {}  # cycle -> callable run before that cycle's desk step
        self.each_cycle = None  # callable run after every cycle's desk step
        self.before_step = None  # callable run before it (what the AGV reports)

    def now(self):
        return self.cycles * CFG.period_s

    def step(self):
        self.desk.step(self.now())
        self.events += self.desk.drain_events()

    def run(self, max_s=3000.0):
        self.step()

        def after():
            self.cycles += 1
            act = self.actions.pop(self.cycles, None)
            if act is not None:
                act()
            if self.before_step is not None:
                self.before_step()
            self.step()
            if self.each_cycle is not None:
                self.each_cycle()
                self.events += self.desk.drain_events()
            c = self.desk.board.counts()
            return c[S.ACCEPTED] + c[S.ASSIGNED] + c[S.ACTIVE] == 0 and not self.actions

        return self.sim.run(max_s, until=after)

    def finals(self):
        out = {}
        for ev in self.events:
            if ev.state in (S.DONE, S.FAILED, S.CANCELLED):
                assert ev.task_id not in out, f"{ev.task_id} finished twice"
                out[ev.task_id] = ev
        return out

    def visited_in_order(self, agv, stations, t0, t1) -> bool:
        """The trace shows ``agv`` at each station's cell in order, between t0 and t1."""
        want = [self.cells.node_cell[self.plant.stations[s]] for s in stations]
        k = 0
        for t, c in self.trace[agv]:
            if t0 - 1e-9 <= t <= t1 + 1e-9 and k < len(want) and c == want[k]:
                k += 1
        return k == len(want)


def _orders(run, n, seed=1):
    rng = np.random.default_rng(seed)
    names = sorted(s for s in run.plant.stations if s.startswith("s"))
    out = []
    for k in range(n):
        a, b = rng.choice(len(names), size=2, replace=False)
        out.append(TaskSpec(f"o{k:03d}", "", (names[a], names[b]), loop=False))
    return out


def _lifecycles(events):
    by = {}
    for ev in events:
        by.setdefault(ev.task_id, []).append(ev)
    return by


def test_transport_orders_are_all_assigned_and_done_at_their_stations_in_order():
    run = Run()
    orders = _orders(run, 30)
    answers = run.desk.submit_many(orders, 0.0)
    assert [a.state for a in answers] == [S.ACCEPTED] * 30
    res = run.run()
    assert res.collisions == 0
    finals = run.finals()
    assert set(finals) == {o.task_id for o in orders}  # none lost
    assert all(ev.state == S.DONE for ev in finals.values()), \
        [(t, ev.state, ev.reason) for t, ev in finals.items() if ev.state != S.DONE]
    life = _lifecycles(run.events)
    for o in orders:
        evs = life[o.task_id]
        assert [e.state for e in evs] == [S.ACCEPTED, S.ASSIGNED, S.ACTIVE, S.DONE]
        agv = evs[1].agv_id
        assert agv and evs[2].agv_id == agv == evs[3].agv_id
        # independent: the AGV was at the pickup, then at the drop, while it held the order
        assert run.visited_in_order(agv, o.stations, evs[2].stamp_s, evs[3].stamp_s), o
    # the orders were spread over the fleet (the assignment, not one AGV doing all)
    assert len({life[o.task_id][1].agv_id for o in orders}) == len(run.fm.vehicles)


def test_a_detour_past_the_last_station_does_not_finish_a_multi_station_task():
    """A direct task with three stations, with detours on: done only after all three, in
    order, in the trace (the fleet manager alone counted a task route as arrived wherever it
    passed its last station); the other AGVs park where they started, some beside its way,
    and are asked to move when they stand in it."""
    run = Run(n_agvs=4)
    agv = run.fm.vehicles[0].agv_id
    names = sorted(s for s in run.plant.stations if s.startswith("s"))
    tasks = [TaskSpec(f"d{k}", agv, (names[k], names[k + 5], names[k]), loop=False)
             for k in range(3)]
    todo = list(tasks)

    def next_when_idle():  # the next task once the previous one is done
        if todo and run.desk.board.busy_agvs() == frozenset():
            run.desk.submit(todo.pop(0), run.now())
    run.each_cycle = next_when_idle
    next_when_idle()
    run.run(max_s=1500)
    life = _lifecycles(run.events)
    assert [life[t.task_id][-1].state for t in tasks] == [S.DONE] * 3, run.events
    for t in tasks:
        evs = life[t.task_id]
        assert run.visited_in_order(agv, t.stations, evs[0].stamp_s, evs[-1].stamp_s), t


def test_answers_name_the_bad_value_and_nothing_is_half_kept():
    run = Run(n_agvs=2)
    a0 = run.fm.vehicles[0].agv_id
    ans = run.desk.submit_many([
        TaskSpec("ok", "", ("s00", "s01"), loop=False),
        TaskSpec("mars", "", ("s00", "mars"), loop=False),
        TaskSpec("ghost", "agv99", ("s00",), loop=False),
        TaskSpec("", a0, ("s00",), loop=False),
        TaskSpec("ok", "", ("s00", "s02"), loop=False),  # same id, other content
        TaskSpec("ok", "", ("s00", "s01"), loop=False),  # same again: its state
    ], 0.0)
    assert [a.state for a in ans] == [S.ACCEPTED, S.REJECTED, S.REJECTED, S.REJECTED,
                                      S.REJECTED, S.ACCEPTED]
    assert "mars" in ans[1].reason and "agv99" in ans[2].reason
    assert "task_id" in ans[3].reason and "duplicate id" in ans[4].reason
    assert ans[5].reason.startswith("duplicate:")
    assert run.desk.counts()["accepted"] == 1


def test_cancel_a_queued_and_an_active_order():
    run = Run(n_agvs=1)
    agv = run.fm.vehicles[0].agv_id
    o = _orders(run, 3, seed=4)
    run.desk.submit_many(o, 0.0)
    run.step()  # the single AGV takes the oldest order
    life = _lifecycles(run.events)
    assert life[o[0].task_id][-1].state == S.ACTIVE and life[o[0].task_id][-1].agv_id == agv
    run.desk.cancel(o[1].task_id, 0.0, reason="not needed")  # queued
    run.actions[3] = lambda: run.desk.cancel(o[0].task_id, run.now())  # active
    run.run(max_s=1500)
    life = _lifecycles(run.events)
    assert [e.state for e in life[o[1].task_id]] == [S.ACCEPTED, S.CANCELLED]
    assert life[o[1].task_id][-1].reason == "not needed"
    assert life[o[0].task_id][-1].state == S.CANCELLED
    # the AGV finished the leg it was on, then took the last order and did it
    assert life[o[2].task_id][-1].state == S.DONE
    with pytest.raises(TransitionError):
        run.desk.cancel(o[2].task_id, run.now())  # done already: refused with the reason


def test_ten_thousand_tasks_at_once_get_ten_thousand_answers():
    run = Run(n_agvs=4)
    names = sorted(s for s in run.plant.stations if s.startswith("s"))
    specs = [TaskSpec(f"t{k:05d}", "", (names[k % 16], names[(k + 3) % 16]), loop=False)
             for k in range(10_000)]
    ans = run.desk.submit_many(specs, 0.0)
    assert len(ans) == 10_000 and all(a.state == S.ACCEPTED for a in ans)
    assert [a.task_id for a in ans] == [s.task_id for s in specs]
    run.step()
    c = run.desk.counts()
    assert c["active"] == 4 and c["accepted"] == 10_000 - 4
    assert len(run.desk.drain_events()) == 0  # all were taken by step()
    assert sum(e.state == S.ACCEPTED for e in run.events) == 10_000


def test_the_next_leg_waits_while_the_agv_works_at_its_station():
    """An AGV that reports STATUS_WORKING (a pick) at its station gets its next leg only
    once it stops working."""
    run = Run(n_agvs=1)
    v = run.fm.vehicles[0]
    t = TaskSpec("pd", v.agv_id, ("s00", "s07"), loop=False)
    run.desk.submit(t, 0.0)
    pick = run.cells.node_cell[run.plant.stations["s00"]]
    seen = []  # (cycle, cell, leg station) while it works
    work = {"left": 4}

    def at_station():
        leg = run.desk._legs.get(v.agv_id)
        if v.cell == pick and work["left"] > 0:
            v.working = True  # as the tracker sets it from the AGV's report
            work["left"] -= 1
            seen.append((run.cycles, leg.leg.stations if leg else None))
        else:
            v.working = False
    run.before_step = at_station
    run.run(max_s=600)
    assert len(seen) == 4 and all(st == ("s00",) for _, st in seen), seen
    life = _lifecycles(run.events)
    assert life["pd"][-1].state == S.DONE
    assert run.visited_in_order(v.agv_id, t.stations, 0.0, life["pd"][-1].stamp_s)
