"""Offline replay of the shipped bags (test/data, made by scripts/make_test_bags.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest.importorskip("rosbags")

from agv_fleet_manager.bags.io import BagError, BagWriter, read_bag  # noqa: E402
from agv_fleet_manager.bags.replay import replay  # noqa: E402

DATA = Path(__file__).parent / "data"
RESTART_GAP = (
    "known gap (issue 4 open): after a planner restart the new planner only hears the AGVs "
    "once DDS discovery has matched it, and the bag does not record which states it "
    "received, so replay plans cycles the real planner held"
)
BAGS = ["demo_normal", "demo_agv_silent",
        pytest.param("demo_planner_restart",
                     marks=pytest.mark.xfail(strict=True, reason=RESTART_GAP))]


def test_every_replayed_plan_is_valid_even_after_a_restart():
    r = replay(DATA / "demo_planner_restart")
    assert r.cycles and r.all_valid
    before = [c for c in r.cycles if c.epoch == 0]
    assert before and all(c.same for c in before)  # exact up to the restart


@pytest.mark.parametrize("name", BAGS)
def test_replay_reproduces_recorded_commands(name):
    r = replay(DATA / name)
    assert r.cycles, "no cycle replayed"
    assert r.all_valid, [c.cycle for c in r.cycles if not c.validation_ok]
    diff = [(c.epoch, c.cycle, c.differences) for c in r.cycles if not c.same]
    assert not diff, diff


def test_replay_is_deterministic():
    a, b = replay(DATA / "demo_normal"), replay(DATA / "demo_normal")
    assert [(c.cycle, c.same) for c in a.cycles] == [(c.cycle, c.same) for c in b.cycles]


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


def test_wrong_plant(tmp_path):
    src = Path(__file__).parents[1] / "config/plants/paper_plant.yaml"
    other = tmp_path / "other_plant.yaml"
    text = src.read_text()
    assert "paper_plant" in text
    assert "\nname: paper_plant\n" in text
    other.write_text(text.replace("\nname: paper_plant\n", "\nname: other_plant\n"))
    with pytest.raises(BagError, match="recorded on plant 'paper_plant'.*other_plant"):
        replay(DATA / "demo_normal", plant=str(other))
