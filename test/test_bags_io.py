"""rosbag2 I/O: round trip in both storages, a second independent reader, bad bags."""

from __future__ import annotations

import shutil

import pytest

from agv_fleet_manager.bags.io import BagError, BagWriter, read_bag, typestore


def _route_command(k: int):
    T = typestore().types
    Time = T["builtin_interfaces/msg/Time"]
    wp = [T["agv_fleet_msgs/msg/TimedWaypoint"](
        stamp=Time(sec=k + j, nanosec=0),
        position=T["geometry_msgs/msg/Point"](x=0.5 * j, y=1.0, z=0.0), cell=j)
        for j in range(6)]
    return T["agv_fleet_msgs/msg/RouteCommand"](
        header=T["std_msgs/msg/Header"](stamp=Time(sec=k, nanosec=5), frame_id="map"),
        agv_id=f"agv{k:02d}", plan_id=k, waypoints=wp,
        valid_for=T["builtin_interfaces/msg/Duration"](sec=5, nanosec=0), hold=bool(k % 2))


def _write(path, storage, n=5):
    T = typestore().types
    with BagWriter(path, storage) as w:
        for k in range(n):
            w.write("/agv/route_command", "agv_fleet_msgs/msg/RouteCommand", k * 10**9,
                    _route_command(k))
            w.write("/clock", "rosgraph_msgs/msg/Clock", k * 10**9,
                    T["rosgraph_msgs/msg/Clock"](clock=T["builtin_interfaces/msg/Time"](
                        sec=k, nanosec=0)))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip(tmp_path, storage):
    bag = tmp_path / "b"
    _write(bag, storage)
    msgs = list(read_bag(bag))
    assert len(msgs) == 10
    cmds = [m.data for m in msgs if m.topic == "/agv/route_command"]
    for k, c in enumerate(cmds):
        want = _route_command(k)
        assert c.agv_id == want.agv_id and c.plan_id == k and c.hold == want.hold
        assert [w.cell for w in c.waypoints] == list(range(6))
        assert c.waypoints[3].position.x == 1.5
        assert c.valid_for.sec == 5
    assert [m.timestamp_ns for m in msgs] == sorted(m.timestamp_ns for m in msgs)


def test_mcap_reads_with_an_independent_reader(tmp_path):
    mcap_reader = pytest.importorskip("mcap.reader")
    decoder = pytest.importorskip("mcap_ros2.decoder")
    bag = tmp_path / "b"
    _write(bag, "mcap")
    f = next(bag.glob("*.mcap"))
    with f.open("rb") as fh:
        r = mcap_reader.make_reader(fh, decoder_factories=[decoder.DecoderFactory()])
        schemas = {s.name for s in r.get_summary().schemas.values()}
        assert "agv_fleet_msgs/msg/RouteCommand" in schemas
        got = [(ch.topic, m.agv_id, [w.cell for w in m.waypoints])
               for _, ch, _, m in r.iter_decoded_messages(topics=["/agv/route_command"])]
    assert got == [("/agv/route_command", f"agv{k:02d}", list(range(6))) for k in range(5)]


def test_bad_bags(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        list(read_bag(tmp_path / "nope"))
    bag = tmp_path / "b"
    _write(bag, "mcap", n=50)
    with pytest.raises(BagError, match="missing topic"):
        list(read_bag(bag, require=["/agv/state"]))
    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    f = next(cut.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(BagError, match="bag"):
        list(read_bag(cut))
    with pytest.raises(BagError, match="exists already"):
        BagWriter(bag)
    with BagWriter(tmp_path / "c") as w:
        with pytest.raises(BagError, match="unknown message type"):
            w.write("/x", "no_pkg/msg/Nothing", 0, b"")
