"""Route commands serialised straight to CDR, for ``Publisher.publish(bytes)``.

Building a ``RouteCommand`` message object (a ``TimedWaypoint``, a ``Time`` and a ``Point``
per waypoint, each field type-checked on assignment) and having rclpy convert it to C took
about 0.2 ms per command: 200 ms of every cycle for 1000 AGVs, in the window between the
cycle's snapshot and its commands reaching the AGVs. :func:`route_command_cdr` packs the
same bytes with :mod:`struct` in a tenth of that. The bytes are the ones rclpy's own
serialiser gives (``test/test_cdr.py`` checks them against
``rclpy.serialization.serialize_message`` for many commands), so subscribers see the same
message.

CDR (XCDR1, little endian, as ROS 2's DDS layers write it): a 4-byte encapsulation
header, then the fields in order, each aligned to its size counted from after the header;
a string is a uint32 length (with its NUL) and its bytes and NUL; a sequence is a uint32
count and its elements.
"""

from __future__ import annotations

import math
import struct

from ..control.messages import CommandSpec

_HEADER = b"\x00\x01\x00\x00"  # CDR_LE
_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_U64 = struct.Struct("<Q")
_POINT = struct.Struct("<ddd")


def split_s(s: float) -> tuple[int, int]:
    """Seconds as ROS time: (sec, nanosec), nanosec rounded, in 0..1e9 - 1."""
    sec = math.floor(s)
    ns = int(round((s - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return int(sec), ns


class _Writer:
    __slots__ = ("parts", "n")

    def __init__(self):
        self.parts: list[bytes] = []
        self.n = 0  # bytes after the encapsulation header

    def align(self, k: int) -> None:
        pad = -self.n % k
        if pad:
            self.parts.append(b"\x00" * pad)
            self.n += pad

    def put(self, b: bytes) -> None:
        self.parts.append(b)
        self.n += len(b)

    def string(self, s: str) -> None:
        raw = s.encode("utf-8") + b"\x00"
        self.align(4)
        self.put(_U32.pack(len(raw)))
        self.put(raw)


def route_command_cdr(c: CommandSpec) -> bytes:
    """``agv_fleet_msgs/msg/RouteCommand`` for ``c`` (as :func:`.convert.command_msg`
    builds it), serialised."""
    w = _Writer()
    w.put(_TIME.pack(*split_s(c.stamp_s)))  # header.stamp
    w.string(c.frame_id)  # header.frame_id
    w.string(c.agv_id)
    w.align(8)
    w.put(_U64.pack(int(c.plan_id)))
    w.put(_U32.pack(len(c.waypoints)))  # at an 8-aligned offset: no padding
    for p in c.waypoints:
        w.align(4)
        w.put(_TIME.pack(*split_s(p.stamp_s)))
        w.align(8)
        w.put(_POINT.pack(float(p.x), float(p.y), 0.0))
        w.put(_U32.pack(int(p.cell)))
    w.align(4)
    w.put(_TIME.pack(*split_s(c.valid_for_s)))  # valid_for
    w.put(b"\x01" if c.hold else b"\x00")
    return _HEADER + b"".join(w.parts)
