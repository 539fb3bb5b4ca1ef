#!/usr/bin/env python3
"""Read (or write) agv_fleet_msgs/msg/RouteCommand with plain Cyclone DDS, no ROS.

Example of the plant-middleware path: any DDS participant on the ROS domain can use our
topics. Run in a venv with `cyclonedds` (requirements/ros-jazzy.txt has 11.0.1):

    export CYCLONEDDS_URI=file://$PWD/scripts/cyclonedds_loopback.xml   # loopback only
    python scripts/cyclone_probe_example.py --domain 57 --topic route_cmd          # read
    python scripts/cyclone_probe_example.py --domain 57 --topic route_cmd --write  # write

How ROS 2 names things on the wire (rmw_fastrtps_cpp, and every other Jazzy rmw):
  * topic  /route_cmd          -> DDS topic "rt/route_cmd" (services: "rq/..", "rr/..")
  * type   pkg/msg/Type        -> DDS type "pkg::msg::dds_::Type_" (note the trailing _)
  * fields keep their .msg names and order; nested messages are nested structs; T[] is
    sequence<T>, T[N] is array<T, N>, string is an unbounded string, bool is boolean.
  * the data is XCDR1 (plain CDR, "final" extensibility, no keys). Cyclone's IdlStruct
    defaults to final, keyless, so it writes XCDR1 and reads what Fast DDS sends.
So each struct is a `@dataclass` subclass of `cyclonedds.idl.IdlStruct` (the decorator is
needed, IdlStruct alone gives no __init__) with an explicit `typename=`
equal to the ROS DDS name, with the exact field names, order and IDL widths
(`cyclonedds.idl.types`: int32, uint32, uint64, float64, sequence[...]). Python `str`
is an IDL string, `bool` is boolean, `float` would be float64 too but spelling it out
keeps the widths checkable against the .msg files. Do not use
`from __future__ import annotations` in a module that declares IdlStructs: cyclonedds
then fails with "Type str ... cannot be resolved".
Loopback: without scripts/cyclonedds_loopback.xml Cyclone multicasts on the machine's
first non-loopback interface; with it, it uses lo only, no multicast, peer 127.0.0.1.
The ROS nodes need FASTRTPS_DEFAULT_PROFILES_FILE=scripts/fastdds_loopback.xml (set by
scripts/ros_env.sh): with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST alone Fast DDS announces
only the non-loopback address, and Cyclone (on lo) logs "no unicast address" and never matches.
"""

import argparse
import sys
import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, sequence, uint32, uint64
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


# builtin_interfaces/Time and Duration: int32 sec, uint32 nanosec
@dataclass
class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Duration_(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header_(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time_ = field(default_factory=Time_)
    frame_id: str = ""


@dataclass
class Point_(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0  # m
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class TimedWaypoint_(IdlStruct, typename="agv_fleet_msgs::msg::dds_::TimedWaypoint_"):
    stamp: Time_ = field(default_factory=Time_)
    position: Point_ = field(default_factory=Point_)
    cell: uint32 = 0


@dataclass
class RouteCommand_(IdlStruct, typename="agv_fleet_msgs::msg::dds_::RouteCommand_"):
    header: Header_ = field(default_factory=Header_)
    agv_id: str = ""
    plan_id: uint64 = 0
    waypoints: sequence[TimedWaypoint_] = field(default_factory=list)
    valid_for: Duration_ = field(default_factory=Duration_)
    hold: bool = False


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", type=int, default=57, help="ROS_DOMAIN_ID")
    ap.add_argument("--topic", default="route_cmd", help="ROS topic name, without rt/")
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds, then give up")
    ap.add_argument("--write", action="store_true", help="publish instead of reading")
    args = ap.parse_args(argv)

    # QoS that matches rclpy's default QoSProfile(depth=10): reliable, volatile, keep last 10.
    qos = Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.Durability.Volatile,
        Policy.History.KeepLast(10),
    )
    dp = DomainParticipant(args.domain)
    topic = Topic(dp, "rt/" + args.topic.lstrip("/"), RouteCommand_)
    deadline = time.monotonic() + args.timeout

    if args.write:
        writer = DataWriter(dp, topic, qos=qos)
        msg = RouteCommand_(
            header=Header_(stamp=Time_(sec=int(time.time())), frame_id="map"),
            agv_id="agv_cyclone",
            plan_id=7,
            waypoints=[TimedWaypoint_(position=Point_(x=float(i)), cell=i) for i in range(3)],
            valid_for=Duration_(sec=5),
        )
        sent = 0
        while time.monotonic() < deadline:
            writer.write(msg)
            sent += 1
            time.sleep(0.2)
        print(f"cyclone: wrote {sent} samples to rt/{args.topic}")
        return 0

    reader = DataReader(dp, topic, qos=qos)
    while time.monotonic() < deadline:
        left = max(0.0, deadline - time.monotonic())
        for sample in reader.take_iter(timeout=duration(seconds=min(left, 1.0))):
            print(f"cyclone: got {sample}")
            return 0
    print(f"cyclone: nothing on rt/{args.topic} within {args.timeout:.0f} s", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
