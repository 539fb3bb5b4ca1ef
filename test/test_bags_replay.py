"""Replay of the shipped bags (test/data, made by scripts/make_test_bags.py): offline and
through live topics into a real planner node."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest.importorskip("rosbags")

from agv_fleet_manager.bags.io import BagError, BagWriter, read_bag  # noqa: E402
from agv_fleet_manager.bags.replay import check_commands, parse_bag, replay  # noqa: E402
from agv_fleet_manager.ros.live_bags import replay_live  # noqa: E402

DATA = Path(__file__).parent / "data"
BAGS = ["demo_normal", "demo_agv_silent", "demo_planner_restart"]


@pytest.mark.parametrize("name", BAGS)
def test_replay_reproduces_recorded_commands(name):
    r = replay(DATA / name)
    assert r.cycles, "no cycle replayed"
    assert r.all_valid, [c.cycle for c in r.cycles if not c.validation_ok]
    diff = [(c.epoch, c.cycle, c.differences) for c in r.cycles if not c.same]
    assert not diff, diff
    assert all(c.compared for c in r.cycles), [c.note for c in r.cycles if not c.compared]
    assert r.same == len(r.cycles) and not r.different


def test_restart_bag_has_real_plans_after_the_restart():
    """The restarted planner first holds (it hears AGVs only once DDS matches them), then
    plans; replay follows both exactly because the status carries the planner's inputs."""
    r = replay(DATA / "demo_planner_restart")
    after = [c for c in r.cycles if c.epoch == 1]
    assert any(c.fallback.startswith("hold in place: no state yet from") for c in after)
    planned = [c for c in after if not c.fallback]
    assert len(planned) >= 5 and all(c.same and c.compared for c in planned)


def test_agv_silent_bag_plans_around_the_stale_agv():
    data = parse_bag(DATA / "demo_agv_silent")
    last = max(data.epochs[0].status)
    stale = list(data.epochs[0].status[last].stale_agvs)
    assert stale, "the killed AGV should be stale at the end of the bag"
    r = replay(DATA / "demo_agv_silent")
    assert r.cycles[-1].same and r.cycles[-1].validation_ok


def test_replay_is_deterministic():
    a, b = replay(DATA / "demo_normal"), replay(DATA / "demo_normal")
    assert [(c.cycle, c.same, c.differences) for c in a.cycles] == \
        [(c.cycle, c.same, c.differences) for c in b.cycles]


def test_the_command_check_rejects_unsafe_commands():
    """The live replay's independent check can fail: two AGVs' recorded commands moved onto
    one another's cells are refused."""
    from agv_fleet_manager.control.messages import CommandSpec
    from agv_fleet_manager.core.cells import CellGraph
    from agv_fleet_manager.core.types import PlanningConfig

    data = parse_bag(DATA / "demo_normal")
    cmds = data.epochs[0].cmds[3]
    cfg = PlanningConfig()
    cells = CellGraph(data.plant, cfg.cell_length_m)
    ok, _ = check_commands(cmds, cells, cfg)
    assert ok
    a, b = cmds[0], cmds[1]
    clash = [a, CommandSpec(b.agv_id, b.plan_id, b.stamp_s, a.waypoints, b.valid_for_s,
                            b.hold, b.frame_id)] + list(cmds[2:])
    ok, why = check_commands(clash, cells, cfg)
    assert not ok and "separation" in why


@pytest.fixture(scope="module")
def ros_ok():
    from agv_fleet_manager.ros import env as ros_env

    why = ros_env.ros_import_problem(ros_env.ros_environment(0))
    if why:
        pytest.skip(why)


@pytest.mark.parametrize("name", ["demo_agv_silent", "demo_planner_restart"])
def test_live_replay_gives_safe_plans(ros_ok, name, tmp_path):
    """Through live topics: a real planner node per epoch, fed by the replay driver."""
    import os

    domain = 200 + (os.getpid() + len(name)) % 30
    r = replay_live(DATA / name, domain_id=domain, timeout_s=300, log_dir=str(tmp_path))
    offline = replay(DATA / name)
    assert len(r.cycles) == len(offline.cycles)
    assert r.all_valid, [(c.cycle, c.note) for c in r.cycles if not c.validation_ok]
    # Same inputs, same seed: the live planner decides as the recorded one did.
    assert not r.different, [(c.epoch, c.cycle, c.differences[:1]) for c in r.cycles
                             if c.compared and not c.same]


def _copy_without(src: Path, dst: Path, drop: str | None = None):
    with BagWriter(dst) as w:
        for m in read_bag(src):
            if m.topic == drop:
                continue
            w.write(m.topic, m.msgtype, m.timestamp_ns, m.data)


def test_truncated_bag(tmp_path):
    dst = tmp_path / "b"
    shutil.copytree(DATA / "demo_normal", dst)
    f = next(dst.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(BagError, match="truncated|corrupt|cannot open"):
        replay(dst)


def test_missing_topic(tmp_path):
    _copy_without(DATA / "demo_normal", tmp_path / "b", drop="/tasks")
    with pytest.raises(BagError, match="missing topic.*/tasks"):
        replay(tmp_path / "b")


def test_unknown_message_type(tmp_path):
    dst = tmp_path / "b"
    shutil.copytree(DATA / "demo_normal", dst)
    meta = dst / "metadata.yaml"
    meta.write_text(meta.read_text().replace("agv_fleet_msgs/msg/Task", "agv_fleet_msgs/msg/Tusk"))
    f = next(dst.glob("*.mcap"))
    f.write_bytes(f.read_bytes().replace(b"agv_fleet_msgs/msg/Task", b"agv_fleet_msgs/msg/Tusk"))
    with pytest.raises(BagError, match="Tusk"):
        replay(dst)


def test_bag_recorded_with_another_message_definition(tmp_path):
    """A bag from a version whose PlannerStatus differs is refused by name, not decoded into
    garbage."""
    dst = tmp_path / "b"
    shutil.copytree(DATA / "demo_normal", dst)
    meta = dst / "metadata.yaml"
    text = meta.read_text()
    from agv_fleet_manager.bags.io import typestore

    ours = typestore().hash_rihs01("agv_fleet_msgs/msg/PlannerStatus")
    assert ours in text
    meta.write_text(text.replace(ours, "RIHS01_" + "0" * 64))
    with pytest.raises(BagError, match="another definition.*PlannerStatus|PlannerStatus.*"
                       "another definition"):
        replay(dst)


def test_wrong_plant(tmp_path):
    src = Path(__file__).parents[1] / "config/plants/paper_plant.yaml"
    other = tmp_path / "other_plant.yaml"
    text = src.read_text()
    assert "\nname: paper_plant\n" in text
    other.write_text(text.replace("\nname: paper_plant\n", "\nname: other_plant\n"))
    with pytest.raises(BagError, match="recorded on plant 'paper_plant'.*other_plant"):
        replay(DATA / "demo_normal", plant=str(other))


def test_record_sqlite3_then_replay(ros_ok, tmp_path):
    """`agv-fleet record --storage sqlite3` path: every fleet topic is in the .db3 (read with
    Python's sqlite3 as an independent reader), and the bag replays exactly."""
    import os
    import sqlite3

    from agv_fleet_manager.ros.live_bags import record_demo

    bag = tmp_path / "rec"
    facts = record_demo(bag, plant="paper", solver="sa", seed=3, duration_s=9.0,
                        storage="sqlite3", domain_id=230 + os.getpid() % 2,
                        log_dir=str(tmp_path / "logs"), timeout_s=300)
    assert facts["collisions"] == 0
    assert "storage_identifier: sqlite3" in (bag / "metadata.yaml").read_text()
    db = next(bag.glob("*.db3"))
    with sqlite3.connect(db) as con:
        counts = dict(con.execute(
            "SELECT t.name, COUNT(m.id) FROM topics t LEFT JOIN messages m "
            "ON m.topic_id = t.id GROUP BY t.name").fetchall())
    for topic in ["/clock", "/tasks", "/planner/status", "/bag/meta", "/agv/agv01/state",
                  "/agv/agv01/route_command", "/agv/agv10/state"]:
        assert counts.get(topic, 0) > 0, (topic, counts)
    r = replay(bag)
    assert len(r.cycles) >= 2 and r.all_valid and r.same == len(r.cycles)


def test_recording_ends_duration_after_the_first_motion_not_after_plant_time_zero():
    """`record_demo`'s end without a final report (a killed AGV): the first planner status
    past the monitor's window, which starts at the first motion command. A planner that had
    not heard every AGV when the clock started holds them for its first cycles: the window
    starts later, and the recording must not end before the monitor's report."""
    from agv_fleet_manager.ros.live_bags import _recording_done

    done = _recording_done(9.0)
    hold = {"event": "command", "t": 3.0, "hold": True}
    assert not done({"event": "status", "t": 3.0}) and not done(hold)
    assert not done({"event": "status", "t": 12.0})  # no motion yet: not the window's end
    assert not done({"event": "command", "t": 6.0, "hold": False})  # the window: [6, 15]
    assert not done({"event": "status", "t": 12.0}) and not done({"event": "status", "t": 15.0})
    assert done({"event": "status", "t": 18.0})
    assert _recording_done(9.0)({"event": "report", "final": True})
    assert not _recording_done(9.0)({"event": "report", "final": False})
