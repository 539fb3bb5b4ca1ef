"""rosbag2 bags (MCAP by default, sqlite3 on request) written and read with ``rosbags``
(pure Python, no ROS needed), with message definitions embedded so ``ros2 bag info``,
``ros2 bag play`` and Foxglove open them (DESIGN.md §4).

Our interfaces (``agv_fleet_msgs``) are registered from their ``.msg`` files: the installed
package's ``share/agv_fleet_msgs/msg`` on ``AMENT_PREFIX_PATH``, else the repository's
``msg_defs/msg``.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

PACKAGE = "agv_fleet_msgs"
STORAGES = ("mcap", "sqlite3")


class BagError(ValueError):
    """A bag cannot be used; the message names the bag and the problem."""


def msg_dir() -> Path:
    """Where the agv_fleet_msgs ``.msg`` files are."""
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        d = Path(prefix) / "share" / PACKAGE / "msg"
        if prefix and d.is_dir():
            return d
    d = Path(__file__).resolve().parents[2] / "msg_defs" / "msg"
    if d.is_dir():
        return d
    raise BagError(f"cannot find the {PACKAGE} .msg files: build msg_defs (scripts/build_msgs.sh)"
                   " or source a workspace that installs it")


@lru_cache(maxsize=1)
def typestore():
    """ROS 2 Jazzy's message types plus ours."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for f in sorted(msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"{PACKAGE}/msg/{f.stem}"))
    ts.register(types)
    return ts


@dataclass(frozen=True)
class BagMessage:
    topic: str
    msgtype: str
    timestamp_ns: int
    data: Any  # the deserialised message (rosbags dataclass)


class BagWriter:
    """Write messages to a new rosbag2 bag.

    Args:
        path: bag directory to create (must not exist).
        storage: "mcap" (default) or "sqlite3".
    """

    def __init__(self, path: str | Path, storage: str = "mcap"):
        from rosbags.rosbag2 import StoragePlugin, Writer

        if storage not in STORAGES:
            raise BagError(f"storage must be one of {STORAGES}, got {storage!r}")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: exists already; choose a new bag path")
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        self._conns: dict[str, Any] = {}
        self._ts = typestore()
        self._writer.open()

    def connection(self, topic: str, msgtype: str):
        conn = self._conns.get(topic)
        if conn is None:
            if msgtype not in self._ts.types:
                raise BagError(f"unknown message type {msgtype!r} for topic {topic!r}")
            conn = self._writer.add_connection(topic, msgtype, typestore=self._ts)
            self._conns[topic] = conn
        elif conn.msgtype != msgtype:
            raise BagError(f"topic {topic!r} already has type {conn.msgtype}, not {msgtype}")
        return conn

    def write(self, topic: str, msgtype: str, timestamp_ns: int, msg) -> None:
        """Write a message object (rosbags dataclass) or its CDR bytes."""
        conn = self.connection(topic, msgtype)
        data = msg if isinstance(msg, (bytes, bytearray, memoryview)) else \
            self._ts.serialize_cdr(msg, msgtype)
        self._writer.write(conn, int(timestamp_ns), data)

    def close(self) -> None:
        self._writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_bag(path: str | Path, topics: Iterable[str] | None = None,
             require: Iterable[str] = ()) -> Iterator[BagMessage]:
    """Messages of a bag in time order, deserialised.

    Raises:
        BagError: not a bag, truncated or corrupt (its data or its metadata.yaml), an
            unknown message type, or a topic in ``require`` missing — with the bag's path
            and the problem.
    """
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    ts = typestore()
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, OSError, ValueError, KeyError) as exc:
        raise BagError(f"{path}: cannot open bag ({exc}); is it a complete rosbag2 bag?") \
            from None
    except Exception as exc:  # noqa: BLE001 - rosbags meets corrupt metadata or indexes with
        # whatever its parsing raises (TypeError, struct.error, MemoryError, ...)
        raise BagError(f"{path}: cannot open bag ({type(exc).__name__}: {exc}); is it a "
                       "complete rosbag2 bag?") from None
    try:
        yield from _messages(path, reader, ts, topics, require)
    except BaseException:
        with contextlib.suppress(Exception):  # the first problem is the one to report
            reader.close()
        raise
    try:
        reader.close()
    except Exception as exc:  # noqa: BLE001 - storage plugins raise their own types
        raise BagError(f"{path}: cannot close bag ({type(exc).__name__}: {exc}); is its "
                       "metadata.yaml intact?") from None


def _messages(path: Path, reader, ts, topics: Iterable[str] | None,
              require: Iterable[str]) -> Iterator[BagMessage]:
    """:func:`read_bag` on an open reader: check the connections, then decode each message."""
    from rosbags.rosbag2.errors import ReaderError

    try:
        conns = _connections(path, reader, ts, topics, require)
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - a corrupt metadata.yaml: odd field types
        raise BagError(f"{path}: corrupt bag: its topics cannot be read ({type(exc).__name__}:"
                       f" {exc})") from None
    try:
        for conn, t, raw in reader.messages(connections=conns):
            try:
                msg = ts.deserialize_cdr(raw, conn.msgtype)
            except Exception as exc:  # noqa: BLE001 - any decoding failure is a bad bag
                raise BagError(f"{path}: message on {conn.topic!r} at {t} ns does not "
                               f"decode as {conn.msgtype} ({exc})") from None
            yield BagMessage(conn.topic, conn.msgtype, t, msg)
    except (ReaderError, OSError, EOFError) as exc:
        raise BagError(f"{path}: truncated or corrupt bag ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - storage plugins raise their own types
        if isinstance(exc, BagError):
            raise
        raise BagError(f"{path}: truncated or corrupt bag ({type(exc).__name__}: {exc})") \
            from None


def _connections(path: Path, reader, ts, topics: Iterable[str] | None,
                 require: Iterable[str]) -> list:
    """The reader's connections to read (of ``topics``; all when None), checked: every
    ``require`` topic there, every type known and recorded with this version's definition."""
    have = {c.topic: c.msgtype for c in reader.connections}
    missing = [t for t in require if t not in have]
    if missing:
        raise BagError(f"{path}: missing topic(s) {missing}; the bag has {sorted(have)}")
    for c in reader.connections:
        if c.msgtype not in ts.types:
            raise BagError(f"{path}: unknown message type {c.msgtype!r} on topic "
                           f"{c.topic!r}")
        ours = ts.hash_rihs01(c.msgtype) if c.msgtype.startswith(PACKAGE + "/") else None
        if ours and str(c.digest).startswith("RIHS01_") and c.digest != ours:
            raise BagError(
                f"{path}: {c.msgtype} on {c.topic!r} was recorded with another definition "
                f"of the message than this version's msg_defs (type hash {c.digest} in "
                f"the bag, {ours} here); record the bag again with this version "
                "(shipped test bags: scripts/make_test_bags.py)")
    wanted = set(topics) if topics is not None else None
    return [c for c in reader.connections if wanted is None or c.topic in wanted]
