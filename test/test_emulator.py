"""The AGV emulator's logic without DDS (:mod:`agv_fleet_manager.sim.emulator`, its faults and
metrics, and the node's parameter table :mod:`agv_fleet_manager.ros.emulator_config`):
report rates, jitter and phases; what each fault changes in what is sent or how the AGV
drives; checked fault values; twins and jumps; a hold behind the AGV counted. The mock AGV's
motion (:class:`~agv_fleet_manager.ros.mock_vehicle.MockAgv`, pure Python) drives it, as in
the node. The emulator against the real planner node is ``test/test_faults.py``.
"""

from __future__ import annotations

import math
import re

import pytest

from .conftest import PAPER

IDS = [f"agv{i:02d}" for i in range(1, 11)]


def _emulator(rate_hz=5.0, jitter=0.2, seed=3):
    from agv_fleet_manager.core import CellGraph, load_plant
    from agv_fleet_manager.ros.mock_vehicle import MockAgv
    from agv_fleet_manager.sim.emulator import Emulator

    plant = load_plant(PAPER)
    cells = CellGraph(plant, plant.params.speed_mps * 1.0)
    starts = {f.agv_id: cells.nearest_cell(*plant.start_xy(f))[0] for f in plant.fleet}
    return cells, Emulator(cells, starts, plant.params.speed_mps, MockAgv,
                           dict.fromkeys(starts, rate_hz), jitter,
                           plant.params.safety_distance_m,
                           {a: plant.footprint(a) for a in starts}, 0.0, seed)


def _run(emu, t0, t1, dt=0.01):
    sent = []
    for k in range(int(round((t1 - t0) / dt))):
        t = t0 + k * dt
        sent += [(t, st) for st in emu.due(t)]
    return sent


def test_emulated_agvs_report_at_their_rate_with_jitter_from_random_phases():
    _, emu = _emulator(rate_hz=5.0, jitter=0.2)
    sent = _run(emu, 0.0, 20.0)
    by_agv = {a: [t for t, st in sent if st.agv_id == a] for a in IDS}
    assert all(95 <= len(v) <= 105 for v in by_agv.values()), {a: len(v) for a, v in
                                                              by_agv.items()}
    gaps = [b - a for v in by_agv.values() for a, b in zip(v, v[1:])]
    assert 0.15 <= min(gaps) and max(gaps) <= 0.25 and max(gaps) - min(gaps) > 0.05
    assert len({round(v[0], 2) for v in by_agv.values()}) >= 8  # phases differ


def test_faults_change_what_is_sent_drop_delay_future_freeze_bad_pose():
    _, emu = _emulator(rate_hz=10.0, jitter=0.0)
    emu.set_faults("agv01", {"drop": 0.5}, 0.0)
    emu.set_faults("agv02", {"delay_s": 1.0}, 0.0)
    emu.set_faults("agv03", {"future_s": 2.0}, 0.0)
    emu.set_faults("agv04", {"freeze": True}, 0.0)
    emu.set_faults("agv05", {"bad_pose": [math.nan, 0.0]}, 0.0)
    sent = _run(emu, 0.0, 20.0)
    n = {a: sum(st.agv_id == a for _, st in sent) for a in IDS}
    assert 60 <= n["agv01"] <= 140 and n["agv06"] >= 195 and n["agv04"] == 0, n
    lag = [t - st.stamp_s for t, st in sent if st.agv_id == "agv02"]
    lead = [st.stamp_s - t for t, st in sent if st.agv_id == "agv03"]
    assert lag and min(lag) == pytest.approx(1.0, abs=0.011) and max(lag) < 1.011
    assert lead and all(x == pytest.approx(2.0) for x in lead)
    assert all(math.isnan(st.x) for _, st in sent if st.agv_id == "agv05")


def test_fault_values_are_checked_with_the_fix():
    from agv_fleet_manager.ros.emulator_config import (
        emulator_config_from_params,
        parse_fault_entry,
    )
    from agv_fleet_manager.sim.emulator import Faults, update_faults

    for changes, words in (({"drop": 2}, "[0.0, 1.0]"), ({"fly": 1}, "known: ['drop'"),
                           ({"ignore_commands": "dance"}, "'stand'"),
                           ({"jump": "far"}, "'random'"), ({"too_fast": 0.5}, "1.01")):
        with pytest.raises(ValueError, match=re.escape(words)):
            update_faults(Faults(), changes, "agv01")
    assert parse_fault_entry("agv03: jump=1.5,2 freeze=true ignore_commands=move") == (
        "agv03", {"jump": [1.5, 2.0], "freeze": True, "ignore_commands": "move"})
    with pytest.raises(ValueError, match="name=value"):
        parse_fault_entry("agv03: drop")
    with pytest.raises(ValueError, match="'ghost' .* is not emulated here"):
        emulator_config_from_params({"agv_ids": ["agv01"], "faults": ["ghost: drop=0.1"]})
    with pytest.raises(ValueError, match="out of range"):
        emulator_config_from_params({"agv_ids": ["agv01"], "rate_hz": 100.0})


def test_an_uncontrolled_agv_drives_along_lanes_and_hands_back_at_a_cell():
    cells, emu = _emulator()
    emu.set_faults("agv06", {"ignore_commands": "move"}, 0.0)
    track = []
    for k in range(1, 101):
        track.append(emu.units["agv06"].pose(k * 0.05)[:2])
    dist = sum(math.dist(a, b) for a, b in zip(track, track[1:]))
    assert dist == pytest.approx(0.5 * 4.95, rel=1e-3)  # the plant's speed, 0.05 .. 5.0 s
    m = emu.units["agv06"].mover
    emu.clear("agv06", 5.0)
    emu.units["agv06"].pose(7.0)
    assert emu.units["agv06"].mover is None  # back on its vehicle, at a cell
    x, y, _ = emu.units["agv06"].pose(7.0)
    assert min(math.dist((x, y), c) for c in cells.xy) < 1e-6 and m is not None


def test_a_twin_publishes_under_another_id_far_from_everyone_and_a_jump_moves_the_truth():
    _, emu = _emulator()
    done = emu.set_faults("agv07", {"share_id": "random", "jump": [1000.0, 1000.0]}, 0.0)
    assert any("twin" in d for d in done) and any("jumped" in d for d in done), done
    sent = _run(emu, 0.0, 3.0)
    twin = [st for _, st in sent if st.agv_id == "agv07" and st.x < 500]
    real = [st for _, st in sent if st.agv_id == "agv07" and st.x > 500]
    assert twin and real
    keys, xy, _ = emu.true_xy(3.0)
    others = [p for k, p in zip(keys, xy) if k not in ("agv07", "agv07#twin")]
    t = xy[keys.index("agv07#twin")]
    assert min(math.dist(t, p) for p in others) >= 1.5 + 1.0
    emu.clear(None, 3.0)
    assert "agv07#twin" not in emu.units


def test_a_hold_behind_the_agv_is_counted_where_it_is_asked():
    from agv_fleet_manager.control.messages import CommandSpec, WaypointSpec

    cells, emu = _emulator()
    seen = []
    emu.metrics.on_behind = lambda *a: seen.append(a)  # a host's classing (the soak's)
    u = emu.units["agv01"]
    c0 = u.vehicle.cell
    c1 = next(b for a, b in sorted(cells.directed_moves) if a == c0)
    go = CommandSpec("agv01", 1, 0.0, tuple(WaypointSpec(float(k), *map(float, cells.xy[c]), c)
                                             for k, c in enumerate([c0, c1, c1])), 3.0, False)
    assert emu.on_command("agv01", go, 0.0) == ""
    hold = CommandSpec("agv01", 2, 0.6, (WaypointSpec(0.6, *map(float, cells.xy[c0]), c0),),
                       3.0, True)
    emu.on_command("agv01", hold, 0.6)
    b = emu.metrics.report(0.6)["backward"]
    assert b["count"] == 1 and b["max_m"] == pytest.approx(0.3, abs=1e-6), b
    kinds = [(k, agv, t, hold) for k, agv, t, _m, hold in seen]
    assert ("backward", "agv01", 0.6, True) in kinds, seen
    assert all(m > 0.01 for *_, m, _h in seen)


def _hold_here(emu, agv, plan_id, t):
    """A hold command for ``agv`` at its cell, stamped ``t``."""
    from agv_fleet_manager.control.messages import CommandSpec, WaypointSpec

    c = emu.units[agv].vehicle.cell
    return CommandSpec(agv, plan_id, t, (WaypointSpec(t, *map(float, emu.cells.xy[c]), c),),
                       3.0, True)


def test_due_to_command_pairs_each_cycles_due_instant_with_its_commands_dds_receipt():
    """The planner's reaction time: from the instant a cycle's timer fired (its diagnostics'
    cycle_due_s) to the DDS receipt of that cycle's command, per AGV; a cycle without a due
    instant, or an AGV without that cycle's command, gives no sample."""

    cells, emu = _emulator()
    m = emu.metrics
    m.reset(0.0)

    def cmd(agv, plan_id, t):
        return _hold_here(emu, agv, plan_id, t)

    m.command("agv01", cmd("agv01", 1, 10.0), 10.30, (0.0, 0.0, 0.0), dds_recv_s=10.20)
    m.command("agv02", cmd("agv02", 1, 10.0), 10.40, (0.0, 0.0, 0.0))  # no DDS stamp
    m.command("agv01", cmd("agv01", 2, 13.0), 13.50, (0.0, 0.0, 0.0), dds_recv_s=13.45)
    m.due(1, 10.05)
    m.due(3, 16.0)  # no command of cycle 3 came
    lat = m.report(20.0, samples=True)["latency_samples_s"]["due_to_command"]
    assert sorted(lat) == pytest.approx([0.15, 0.35])  # cycle 2 has no due instant


def test_plan_instant_to_command_pairs_each_cycles_instant_with_its_commands_takes():
    """How long after the instant its plan is for (the cycle's status) an AGV took a
    cycle's command: above 0, it drove its old command meanwhile while others drove the new
    one. A status pairs the cycles before it (their commands have surely arrived); the
    report pairs every cycle."""

    cells, emu = _emulator()
    m = emu.metrics
    m.reset(0.0)

    def cmd(agv, plan_id, t):
        return _hold_here(emu, agv, plan_id, t)

    m.command("agv01", cmd("agv01", 1, 10.0), 10.30, (0.0, 0.0, 0.0))
    m.command("agv02", cmd("agv02", 1, 10.0), 11.20, (0.0, 0.0, 0.0))
    m.status(1, "sa", 11.0, [], [], [], 10.5)  # cycle 1's plan is for 11.0
    m.command("agv01", cmd("agv01", 2, 13.0), 13.50, (0.0, 0.0, 0.0))
    m.status(2, "sa", 14.0, [], [], [], 13.6)
    assert sorted(m.lat["plan_instant_to_command"]) == pytest.approx([-0.7, 0.2])  # cycle 1
    lat = m.report(20.0, samples=True)["latency_samples_s"]["plan_instant_to_command"]
    assert sorted(lat) == pytest.approx([-0.7, -0.5, 0.2])  # the report pairs them all


def test_the_distance_the_true_bodies_drove_is_summed_over_the_checks():
    import numpy as np

    cells, emu = _emulator()
    m = emu.metrics
    m.reset(0.0)
    keys = ["agv01", "agv02"]
    fp = [emu.footprints[k] for k in keys]
    yaw = np.zeros(2)
    m.check(0.0, keys, np.array([[0.0, 0.0], [10.0, 0.0]]), yaw, fp)
    m.check(1.0, keys, np.array([[3.0, 4.0], [10.0, 0.0]]), yaw, fp)
    m.check(2.0, keys, np.array([[3.0, 4.0], [10.0, 1.0]]), yaw, fp)
    assert m.report(2.0)["distance_m"] == pytest.approx(6.0)


def test_the_truth_grid_gives_every_bodys_exact_pose_at_the_clocks_grid_instants():
    """Whatever times the host calls the emulator at, the truth grid hands out every body's
    pose at exactly k * every_s (as an emulator asked at those very instants has it), before
    anything moves an AGV past one: emulators in several processes sample the same
    instants (benchmarks/node_load.py checks the whole fleet from them)."""
    import numpy as np

    from agv_fleet_manager.control.messages import CommandSpec, WaypointSpec

    cells, a = _emulator()
    _, b = _emulator()

    def go(agv, t):
        c0 = a.units[agv].vehicle.cell
        path = [c0]
        for _ in range(3):
            path.append(next(y for x, y in sorted(cells.directed_moves) if x == path[-1]
                             and y not in path))
        return CommandSpec(agv, 1, t, tuple(WaypointSpec(t + k, *map(float, cells.xy[c]), c)
                                            for k, c in enumerate(path)), 3.0, False)

    got = []
    a.truth_grid(0.25, lambda t, keys, xy, yaw: got.append((t, keys, xy.copy(), yaw.copy())),
                 0.1)
    for emu in (a, b):
        assert emu.on_command("agv01", go("agv01", 0.1), 0.1) == ""
    want = []
    for t in (0.25, 0.5, 0.75):
        want.append((t, *b.true_xy(t)))
    assert b.on_command("agv02", go("agv02", 0.9), 0.9) == ""
    for t in (1.0, 1.25, 1.5):
        want.append((t, *b.true_xy(t)))
    a.due(0.37)
    a.due(0.8)
    assert a.on_command("agv02", go("agv02", 0.9), 0.9) == ""  # hands out 0.25 .. 0.75 first
    assert [g[0] for g in got] == [0.25, 0.5, 0.75]
    a.due(1.33)
    a.check(1.61)
    assert [g[0] for g in got] == [w[0] for w in want]
    for (t, k1, xy1, yaw1), (_, k2, xy2, yaw2) in zip(got, want):
        assert k1 == k2 and np.allclose(xy1, xy2, atol=1e-9) and np.allclose(yaw1, yaw2), t
    moved = [np.linalg.norm(g[2][0] - got[0][2][0]) for g in got]
    assert moved[-1] > 0.5  # agv01 drove between the instants


def test_the_whole_fleet_check_merges_the_emulators_truth_files_instant_by_instant(tmp_path):
    """benchmarks/node_load.py: bodies of different emulators closer than the safety
    distance at one instant are found; instants one emulator lacks, and a line cut short
    when it stopped, are left out."""
    import json

    from benchmarks.node_load_parts import whole_fleet_check

    def write(name, rows):  # as the emulator node writes it: keys when they change
        p = tmp_path / name
        p.write_text("".join(json.dumps({"t": t, "v": [x for v in poses.values() for x in v]}
                                        | ({"k": list(poses)} if i == 0 else {})) + "\n"
                             for i, (t, poses) in enumerate(rows)) + '{"t": 3.0, "v": [1.')
        return p

    f0 = write("0.jsonl", [(1.0, {"agv01": [0.0, 0.0, 0.0]}), (2.0, {"agv01": [0.0, 0.0, 0.0]})])
    f1 = write("1.jsonl", [(1.0, {"agv02": [5.0, 0.0, 0.0]}), (2.0, {"agv02": [1.0, 0.0, 0.0]}),
                           (2.5, {"agv02": [0.1, 0.0, 0.0]})])
    r = whole_fleet_check([f0, f1], PAPER, 0.0, 10.0)
    assert r["instants"] == 2 and r["incomplete_instants"] == 1
    assert r["near"] == 1 and r["pairs_near"] == 1 and r["min_centre_m"] == 1.0
    w = r["worst"][0]
    assert (w["t"], w["a"], w["b"], w["same_process"]) == (2.0, "agv01", "agv02", False)
    assert whole_fleet_check([f0, f1], PAPER, 0.0, 1.5)["near"] == 0


def test_a_breakdown_stops_the_agv_where_it_is_and_reports_error_at_once():
    from agv_fleet_manager.control.messages import STATUS_ERROR, CommandSpec, WaypointSpec

    cells, emu = _emulator(rate_hz=1.0, jitter=0.0)
    agv = emu.agv_ids()[0]
    succ = {}
    for a, b in sorted(cells.directed_moves):
        succ.setdefault(a, b)
    route = [emu.units[agv].vehicle.cell]
    while len(route) < 7:
        route.append(succ[route[-1]])
    wps = tuple(WaypointSpec(float(k), *map(float, cells.xy[c]), c) for k, c in enumerate(route))
    assert emu.on_command(agv, CommandSpec(agv, 1, 0.0, wps, 10.0, False), 0.0) == ""
    _run(emu, 0.0, 2.5)
    keys, xy, _ = emu.true_xy(2.5)
    here = tuple(xy[keys.index(agv)])
    assert math.dist(here, cells.xy[route[0]]) > 1.0  # it drove, and is between two cells
    assert emu.set_faults(agv, {"breakdown": True}, 2.5) == ["uncontrolled"]
    sent = emu.due(2.5)  # its state goes out at once, not at its next report
    assert [s.status for s in sent if s.agv_id == agv] == [STATUS_ERROR]
    _run(emu, 2.5, 5.0)
    keys, xy, _ = emu.true_xy(5.0)
    assert math.dist(tuple(xy[keys.index(agv)]), here) < 1e-9  # stood where it broke down
    assert emu.on_command(agv, CommandSpec(agv, 2, 5.0, wps, 10.0, False), 5.0) == "ignored"
