"""Route commands packed straight to CDR (:mod:`agv_fleet_manager.ros.cdr`) against an
independent serialiser: the rosbags typestore (the bags' own), from the package's .msg
files. No ROS needed."""

from __future__ import annotations

import random

import pytest

pytestmark = pytest.mark.unit


def _typestore_bytes(c) -> bytes:
    from agv_fleet_manager.bags.io import typestore

    ts = typestore()
    T = ts.types
    wp = T["agv_fleet_msgs/msg/TimedWaypoint"]
    time_t, dur_t = T["builtin_interfaces/msg/Time"], T["builtin_interfaces/msg/Duration"]
    point_t, header_t = T["geometry_msgs/msg/Point"], T["std_msgs/msg/Header"]

    def split(s):
        from agv_fleet_manager.ros.cdr import split_s

        return split_s(s)

    msg = T["agv_fleet_msgs/msg/RouteCommand"](
        header=header_t(stamp=time_t(*split(c.stamp_s)), frame_id=c.frame_id),
        agv_id=c.agv_id, plan_id=c.plan_id,
        waypoints=[wp(stamp=time_t(*split(w.stamp_s)), position=point_t(w.x, w.y, 0.0),
                      cell=w.cell) for w in c.waypoints],
        valid_for=dur_t(*split(c.valid_for_s)), hold=c.hold)
    return bytes(ts.serialize_cdr(msg, "agv_fleet_msgs/msg/RouteCommand"))


def _random_command(rng: random.Random):
    from agv_fleet_manager.control.messages import CommandSpec, WaypointSpec

    t0 = rng.choice([0.0, 3.0, 1797481343.571627723, rng.uniform(0, 2e9)])
    wps = tuple(WaypointSpec(t0 + k * rng.choice([0.5, 1.0]), rng.uniform(-50, 500),
                             rng.uniform(-50, 500), rng.randrange(0, 2**31))
                for k in range(rng.choice([0, 1, 2, 6, 11])))
    agv = "".join(rng.choice("agv_0123456789xyzé") for _ in range(rng.randrange(0, 12)))
    frame = rng.choice(["map", "", "plant_frame_7"])
    return CommandSpec(agv, rng.randrange(0, 2**63), t0, wps, rng.uniform(0, 30),
                       rng.random() < 0.3, frame)


def test_route_command_cdr_is_the_bytes_an_independent_serialiser_gives():
    from agv_fleet_manager.ros.cdr import route_command_cdr

    rng = random.Random(7)
    for _ in range(300):
        c = _random_command(rng)
        assert route_command_cdr(c) == _typestore_bytes(c), c


def test_route_command_cdr_reads_back_as_the_command():
    """Deserialised by the typestore and read as the node reads a command: the same."""
    from agv_fleet_manager.bags.io import typestore
    from agv_fleet_manager.ros.cdr import route_command_cdr

    ts = typestore()
    rng = random.Random(11)
    for _ in range(50):
        c = _random_command(rng)
        m = ts.deserialize_cdr(route_command_cdr(c), "agv_fleet_msgs/msg/RouteCommand")
        assert (m.agv_id, m.plan_id, m.hold, m.header.frame_id) == (
            c.agv_id, c.plan_id, c.hold, c.frame_id)
        assert [(w.cell, w.position.x, w.position.y) for w in m.waypoints] == [
            (w.cell, w.x, w.y) for w in c.waypoints]
        got = [w.stamp.sec + w.stamp.nanosec * 1e-9 for w in m.waypoints]
        assert got == pytest.approx([w.stamp_s for w in c.waypoints], abs=1e-6)
