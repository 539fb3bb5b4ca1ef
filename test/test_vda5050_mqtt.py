"""VDA 5050 over a real Mosquitto broker on 127.0.0.1, started by these tests.

The broker runs with a password file (no anonymous logins) on a free port; one test has its own
TLS broker with a throwaway CA, one restarts its own broker mid-run. Mock vehicles run as
separate processes (``python -m agv_fleet_manager.vda5050.mock_vehicle``); the test is the
master: it sends orders built by :class:`OrderBuilder` and reads every ``state`` and
``connection`` message through :func:`parse_state` / :func:`parse_connection` (which validate
them against the official schemas), or it runs the master bridge's logic
(:class:`FleetBridge`) through :class:`BridgeConnection` as the ROS node does, stepped by the
test's thread (:class:`BridgeLoop`). Every wait is bounded (a timeout on a condition).
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from agv_fleet_manager.control.messages import (
    STATUS_IDLE,
    STATUS_WORKING,
    CommandSpec,
    WaypointSpec,
)
from agv_fleet_manager.core import CellGraph, plant_from_dict
from agv_fleet_manager.vda5050 import (
    OrderBuilder,
    Route,
    VehicleState,
    parse_connection,
    parse_state,
    protocol_version,
    topic,
)
from agv_fleet_manager.vda5050.bridge import BridgeSettings, FleetBridge, TaskStatusSpec
from agv_fleet_manager.vda5050.broker import MosquittoBroker, make_test_certificates
from agv_fleet_manager.vda5050.cell_nodes import CellNodes
from agv_fleet_manager.vda5050.endpoint import BrokerEndpoint
from agv_fleet_manager.vda5050.mqtt import BridgeConnection, MqttClient, MqttConnectError
from agv_fleet_manager.vda5050.protocol import encode

MFR = "ACME"
USERS = {"fleet": "fleet-" + uuid.uuid4().hex[:8], "vehicle": "veh-" + uuid.uuid4().hex[:8]}
WAIT_S = 20.0  # the longest any condition is waited for


@pytest.fixture(scope="module")
def broker(tmp_path_factory):
    b = MosquittoBroker(tmp_path_factory.mktemp("mosquitto"), USERS)
    b.start()
    yield b
    b.stop()


@pytest.fixture
def spawn(tmp_path):
    """Start mock vehicle processes; each is killed (by its pid) at the end if still alive."""
    procs: list[subprocess.Popen] = []

    def start(b: MosquittoBroker, serial: str, version: str, *extra: str,
              password: str | None = None, ca_file: Path | None = None) -> subprocess.Popen:
        env = {**os.environ, "VDA5050_MQTT_PASSWORD": password or USERS["vehicle"]}
        log = open(tmp_path / f"{serial}.log", "wb")  # noqa: SIM115 - the child keeps it
        cmd = [sys.executable, "-m", "agv_fleet_manager.vda5050.mock_vehicle",
               "--broker", b.url("vehicle"), "--manufacturer", MFR, "--serial", serial,
               "--version", version, "--map-id", "plant", "--speed", "1.0",
               "--state-period", "0.2", "--tick", "0.02", "--max-runtime", "120", *extra]
        if b.tls:
            cmd += ["--ca-file", str(ca_file or b.ca_file)]
        try:
            p = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL)
        finally:
            log.close()
        p.log_path = tmp_path / f"{serial}.log"
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(10)


def log_of(p) -> str:
    return Path(p.log_path).read_text(errors="replace")[-3000:]


def wait_log(p, text: str, timeout_s: float = WAIT_S) -> None:
    """Wait (bounded) until the vehicle process has logged ``text``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in Path(p.log_path).read_text(errors="replace"):
            return
        if p.poll() is not None:
            break
        time.sleep(0.1)
    raise AssertionError(f"the vehicle did not log {text!r} within {timeout_s} s: "
                         f"{log_of(p)}")


class Master:
    """The test's side: one MQTT client as user ``fleet``, an order builder, and every state
    and connection message of one vehicle, parsed (so validated) as it arrives."""

    def __init__(self, b: MosquittoBroker, version: str, serial: str) -> None:
        self.version, self.serial = version, serial
        self.states: queue.Queue = queue.Queue()
        self.connections: queue.Queue = queue.Queue()
        self.seen: list[VehicleState] = []
        self.client = MqttClient(b.endpoint("fleet"), f"master-{uuid.uuid4().hex[:8]}")
        self.client.connect()
        self.client.subscribe(self.topic("state"), lambda _t, p: self.states.put(p))
        self.client.subscribe(self.topic("connection"), lambda _t, p: self.connections.put(p))
        self.orders = OrderBuilder(version, MFR, serial, order_id_prefix="t" + serial)

    def topic(self, name: str) -> str:
        return topic(self.version, MFR, self.serial, name)

    def send(self, subtopic: str, message: dict | None) -> None:
        assert message is not None
        assert self.client.publish(self.topic(subtopic), encode(message), qos=0)

    def wait_state(self, condition, what: str, timeout_s: float = WAIT_S) -> VehicleState:
        deadline = time.monotonic() + timeout_s
        last = None
        while (left := deadline - time.monotonic()) > 0:
            try:
                payload = self.states.get(timeout=left)
            except queue.Empty:
                break
            last = parse_state(json.loads(payload), self.version)
            self.seen.append(last)
            if condition(last):
                return last
        raise AssertionError(f"no state with {what} within {timeout_s} s; last: {last}")

    def wait_connection(self, state: str, timeout_s: float = WAIT_S):
        deadline = time.monotonic() + timeout_s
        got = []
        while (left := deadline - time.monotonic()) > 0:
            try:
                payload = self.connections.get(timeout=left)
            except queue.Empty:
                break
            c = parse_connection(json.loads(payload), self.version)
            got.append(c.state)
            if c.state == state:
                return c
        raise AssertionError(f"no connection {state} within {timeout_s} s; got {got}")

    def close(self) -> None:
        self.client.close()


#: a - b - c - d - a, 2 m lanes, 1 m/s (cells of 0.5 m), stations A, B, C at a, b, c
TINY = plant_from_dict({
    "name": "tiny", "params": {"speed_mps": 1.0, "agv_length_m": 1.0, "agv_width_m": 0.6},
    "nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 2, "y": 0},
              {"id": "c", "x": 2, "y": 2}, {"id": "d", "x": 0, "y": 2}],
    "lanes": [{"from": "a", "to": "b"}, {"from": "b", "to": "c"}, {"from": "c", "to": "d"},
              {"from": "d", "to": "a"}],
    "stations": [{"id": "A", "node": "a"}, {"id": "B", "node": "b"}, {"id": "C", "node": "c"}]})
TINY_NODES = CellNodes(CellGraph(TINY, 0.5), TINY.name)
ON_A = ("--map-id", "tiny", "--x", "0", "--y", "0", "--last-node-id", "a", "--speed", "1.0",
        "--pick-s", "0.6", "--drop-s", "0.6")


class BridgeLoop:
    """The master bridge's logic on the broker as the ROS node runs it (the node's timer is
    the test's thread here): AGV id = serial number, the tiny plant, wall time."""

    def __init__(self, endpoint: BrokerEndpoint, serial: str, version: str = "3.0") -> None:
        self.serial = serial
        self.bridge = FleetBridge(self.settings_for(serial, version), TINY_NODES)
        self.conn = BridgeConnection(self.bridge, endpoint)
        self.conn.connect(5)
        self.events: list[tuple[str, str]] = []
        self.statuses: list[int] = []
        self.plan = 0

    @staticmethod
    def settings_for(serial: str, version: str = "3.0") -> BridgeSettings:
        return BridgeSettings(protocol_version(version), MFR, (serial,), {serial: serial},
                              TINY.params.speed_mps)

    @property
    def link(self):
        return self.bridge.links.get(self.serial)

    def step(self) -> None:
        now = time.time()
        self.conn.drain(now)
        assert self.conn.send(self.bridge.tick(now)) == []
        self.events += self.bridge.take_events()
        states = self.bridge.states(now)
        if states:
            self.statuses.append(states[0].status)

    def wait(self, condition, what: str, timeout_s: float = WAIT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.step()
            if condition():
                return
            time.sleep(0.02)
        raise AssertionError(f"the bridge saw no {what} within {timeout_s} s; its last "
                             f"events: {self.events[-8:]}")

    def command(self, names: list[str], dt: float, hold: bool = False) -> None:
        """A route command stamped now: be at names[k]'s cell at now + k·dt."""
        self.plan += 1
        now = time.time()
        wps = tuple(WaypointSpec(now + k * dt, *TINY_NODES.xy(TINY_NODES.cell(n)),
                                 TINY_NODES.cell(n)) for k, n in enumerate(names))
        cmd = CommandSpec(self.serial, self.plan, now, wps, 10.0, hold)
        assert self.conn.send(self.bridge.on_command(self.serial, cmd, now)) == []

    def close(self) -> None:
        self.conn.close()


def line(n: int, spacing: float = 1.0) -> Route:
    return Route.from_points("plant", [(f"n{i}", i * spacing, 0.0) for i in range(n)])


def headers_increase(states: list[VehicleState]) -> bool:
    ids = [s.header_id for s in states]
    return all(a < b for a, b in zip(ids, ids[1:]))


@pytest.mark.parametrize("version", ["2.1", "3.0"])
def test_a_vehicle_process_takes_orders_over_the_broker_drives_and_reports(broker, spawn,
                                                                            version):
    serial = f"agv-drive-{version.replace('.', '')}"
    master = Master(broker, version, serial)
    try:
        p = spawn(broker, serial, version)
        online = master.wait_connection("ONLINE")
        assert (online.manufacturer, online.serial_number) == (MFR, serial)
        master.send("order", master.orders.start(line(4), 2))  # base n0..n2, horizon n3
        s = master.wait_state(lambda s: s.last_node_id == "n2" and not s.driving,
                              "the vehicle stopped at the end of its base n2")
        assert s.order_id == master.orders.order_id and s.errors == ()
        assert [(n.node_id, n.released) for n in s.node_states] == [("n3", False)]
        assert [(e.sequence_id, e.released) for e in s.edge_states] == [(5, False)]
        assert abs(s.position.x_m - 2.0) < 1e-6 and s.position.localized
        assert any(x.driving for x in master.seen)  # it drove there, reporting on the way
        master.send("order", master.orders.release(3, max_speed_mps=0.5))
        s = master.wait_state(lambda s: s.last_node_id == "n3" and not s.driving,
                              "the vehicle at n3 after the update")
        assert (s.order_update_id, s.node_states, s.edge_states, s.errors) == (1, (), (), ())
        # an order it must refuse, reported in its state (§6.1.4)
        master.send("order", master.orders.start(Route.from_points("plant", [("far", 9, 9)])))
        expected = "START_NODE_OUT_OF_RANGE" if version == "3.0" else "noRouteError"
        s = master.wait_state(lambda s: expected in s.error_types(), expected)
        assert s.order_id != master.orders.order_id  # not taken
        assert headers_increase(master.seen) and len(master.seen) >= 5
        assert p.poll() is None, log_of(p)
    finally:
        master.close()


def test_the_last_will_says_connection_broken_when_the_vehicle_is_killed(broker, spawn):
    master = Master(broker, "3.0", "agv-will")
    try:
        p = spawn(broker, "agv-will", "3.0")
        master.wait_connection("ONLINE")
        p.send_signal(signal.SIGKILL)  # no clean disconnect: the broker sends the will
        p.wait(10)
        will = master.wait_connection("CONNECTION_BROKEN")
        assert will.serial_number == "agv-will"
    finally:
        master.close()
    # retained (QoS 1): a master that starts only now still learns it
    late = Master(broker, "3.0", "agv-will")
    try:
        assert late.wait_connection("CONNECTION_BROKEN").serial_number == "agv-will"
    finally:
        late.close()


def test_a_clean_stop_says_offline_in_2_1(broker, spawn):
    master = Master(broker, "2.1", "agv-stop")
    try:
        p = spawn(broker, "agv-stop", "2.1")
        master.wait_connection("ONLINE")
        p.send_signal(signal.SIGTERM)
        assert p.wait(10) == 0, log_of(p)
        assert master.wait_connection("OFFLINE").serial_number == "agv-stop"
    finally:
        master.close()
    # the retained state is OFFLINE: the last will (CONNECTIONBROKEN) did not fire
    late = Master(broker, "2.1", "agv-stop")
    try:
        assert late.wait_connection("OFFLINE").serial_number == "agv-stop"
    finally:
        late.close()


def test_wrong_credentials_are_refused(broker, spawn):
    wrong = broker.endpoint("fleet", password="not-" + USERS["fleet"])
    with pytest.raises(MqttConnectError, match="refused the login of 'fleet'"):
        MqttClient(wrong, "wrong-password").connect(5)
    with pytest.raises(MqttConnectError, match="refused the login of 'nobody'"):
        MqttClient(BrokerEndpoint("127.0.0.1", broker.port, "nobody", "x"), "unknown").connect(5)
    with pytest.raises(MqttConnectError, match="refused the login of None"):
        MqttClient(BrokerEndpoint("127.0.0.1", broker.port), "anonymous").connect(5)
    p = spawn(broker, "agv-badpw", "3.0", password="wrong")
    assert p.wait(30) == 1
    assert "refused the login of 'vehicle'" in log_of(p)
    # the right password works (the refusals above are about the password, not the broker)
    ok = MqttClient(broker.endpoint("fleet"), "right-password")
    ok.connect(5)
    assert ok.connected
    ok.close()


def test_tls_with_a_throwaway_ca(tmp_path, spawn):
    with MosquittoBroker(tmp_path / "tls", USERS, tls=True) as tls:
        assert tls.ca_file is not None and tls.ca_file.is_file()
        master = Master(tls, "3.0", "agv-tls")
        try:
            p = spawn(tls, "agv-tls", "3.0")
            master.wait_connection("ONLINE")
            master.send("order", master.orders.start(line(2), 1))
            s = master.wait_state(lambda s: s.last_node_id == "n1" and not s.driving, "n1")
            assert s.errors == () and p.poll() is None
        finally:
            master.close()
        # the master bridge over mqtts with the CA: the vehicle's state and factsheet, and an
        # order it drives
        bridge = BridgeLoop(tls.endpoint("fleet"), "agv-tls-bridge")
        try:
            p2 = spawn(tls, "agv-tls-bridge", "3.0", *ON_A)
            bridge.wait(lambda: bridge.link and bridge.link.state and bridge.link.factsheet,
                        "state and factsheet over TLS")
            assert bridge.conn.endpoint.tls and bridge.link.connection == "ONLINE"
            bridge.command(["a", "a~b@1", "a~b@2"], dt=0.5)
            bridge.wait(lambda: bridge.link.state.last_node_id == "a~b@2"
                        and not bridge.link.state.driving, "the vehicle at a~b@2")
            assert p2.poll() is None, log_of(p2)
        finally:
            bridge.close()
        # the client verifies the broker: without our CA (the system's CAs) it refuses
        no_ca = BrokerEndpoint("127.0.0.1", tls.port, "fleet", USERS["fleet"], tls=True)
        with pytest.raises(MqttConnectError, match="TLS with mqtts://fleet@127.0.0.1"):
            MqttClient(no_ca, "no-ca").connect(5)
        # nor with another CA: the bridge and a vehicle say why, and which file to check
        other_ca, _, _ = make_test_certificates(tmp_path / "other-ca")
        wrong = BrokerEndpoint("127.0.0.1", tls.port, "fleet", USERS["fleet"], tls=True,
                               ca_file=str(other_ca))
        with pytest.raises(MqttConnectError, match=r"certificate verify failed.*check that "
                           rf"ca_file \({re.escape(str(other_ca))}\) is the CA"):
            BridgeConnection(FleetBridge(BridgeLoop.settings_for("x"), TINY_NODES),
                             wrong).connect(5)
        p3 = spawn(tls, "agv-wrong-ca", "3.0", ca_file=other_ca)
        assert p3.wait(30) == 1
        assert "TLS with mqtts://vehicle@127.0.0.1" in log_of(p3)
        assert "certificate verify failed" in log_of(p3)
        # and plain MQTT on the TLS port gets nowhere
        plain = BrokerEndpoint("127.0.0.1", tls.port, "fleet", USERS["fleet"])
        with pytest.raises(MqttConnectError, match="closed the connection before answering"):
            MqttClient(plain, "plain-on-tls").connect(5)


def test_broker_restart_mid_run_the_vehicle_ends_its_base_and_reconnects(tmp_path, spawn):
    with MosquittoBroker(tmp_path / "restart", USERS) as b:
        master = Master(b, "3.0", "agv-restart")
        try:
            p = spawn(b, "agv-restart", "3.0")
            first_online = master.wait_connection("ONLINE")
            # base: 4 edges of 1.5 m (6 s at 1 m/s), then one horizon node
            master.send("order", master.orders.start(line(6, spacing=1.5), 4))
            before = master.wait_state(lambda s: s.driving, "the vehicle driving")
            b.stop()  # all clients drop; retained messages are gone (no persistence)
            assert before.last_node_id != "n4"  # it was still on its base when the broker went
            # offline, it drives on to the end of its base (§4.1) and no further
            wait_log(p, "reached node n4 (sequenceId 8) while disconnected")
            while not master.states.empty():  # what came before the broker went
                master.seen.append(parse_state(json.loads(master.states.get()), "3.0"))
            b.start()
            online = master.wait_connection("ONLINE")  # republished after its reconnect
            assert online.header_id > first_online.header_id
            s = master.wait_state(lambda s: True, "any state after the restart")
            assert (s.last_node_id, s.driving) == ("n4", False)  # the first one says so
            assert abs(s.position.x_m - 6.0) < 1e-6
            assert [(n.node_id, n.released) for n in s.node_states] == [("n5", False)]
            assert s.errors == () and master.client.connects >= 2
            # and it takes orders again
            master.send("order", master.orders.release(5))
            s = master.wait_state(lambda s: s.last_node_id == "n5" and not s.driving, "n5")
            assert abs(s.position.x_m - 7.5) < 1e-6 and s.order_update_id == 1
            assert headers_increase(master.seen)
            assert p.poll() is None, log_of(p)
        finally:
            master.close()


@pytest.mark.mqtt
@pytest.mark.slow  # about 3.5 s each (a vehicle process, a pick, 2 m, a drop)
@pytest.mark.parametrize("version", ["2.1", "3.0"])
def test_a_vehicle_process_picks_then_drops_for_a_transport_task(broker, spawn, version):
    """The bridge attaches the pick at A and the drop at B; the vehicle does each, and the
    AGV is STATUS_WORKING meanwhile (the planner's part, here the test's: the next leg only
    once it no longer is)."""
    serial = f"agv-pickdrop-{version.replace('.', '')}"
    bridge = BridgeLoop(broker.endpoint("fleet"), serial, version)
    try:
        p = spawn(broker, serial, version, *ON_A)
        bridge.wait(lambda: bridge.link and bridge.link.state and bridge.link.factsheet,
                    "the vehicle's state and factsheet")
        q = bridge.bridge.stations[serial]
        bridge.bridge.on_task_status(TaskStatusSpec("t1", "active", serial, ("A", "B")))
        bridge.command(["a", "a"], dt=0.5, hold=True)  # the planner holds it at A
        bridge.wait(lambda: [x.kind for x in q.pending] == ["drop"], "the pick FINISHED")
        assert STATUS_WORKING in bridge.statuses
        bridge.wait(lambda: bridge.statuses[-1] != STATUS_WORKING, "the AGV no longer working")
        n = len(bridge.statuses)
        bridge.command(["a", "a~b@1", "a~b@2", "a~b@3", "b"], dt=0.5)  # the leg to B
        bridge.wait(lambda: q.pending == [], "the drop FINISHED")
        st = bridge.link.state
        assert (st.last_node_id, q.failure) == ("b", "")
        assert [(a.action_id, a.status) for a in st.action_states if not a.instant] == [
            ("t1-pick", "FINISHED"), ("t1-drop", "FINISHED")]  # one order, two updates
        assert STATUS_WORKING in bridge.statuses[n:]
        bridge.wait(lambda: bridge.statuses[-1] == STATUS_IDLE, "the AGV idle at B")
        assert not [t for lvl, t in bridge.events  # (others' retained messages aside)
                    if lvl == "warning" and "ignoring vehicle" not in t], bridge.events
        assert p.poll() is None, log_of(p)
    finally:
        bridge.close()
