"""MQTT for VDA 5050: the one module of this package that imports the MQTT client.

- :class:`MqttClient`: paho-mqtt 2.x (``CallbackAPIVersion.VERSION2``) with its network loop
  in its own thread (``loop_start``): login, TLS with a CA file, a last will, subscriptions
  that come back after a reconnect, and automatic reconnects (paho's own, 1 s to
  ``max_reconnect_delay_s``). Callbacks run on paho's thread: hand work to your own thread
  (the vehicle runner puts messages in a queue).
- :class:`BridgeConnection`: the master bridge's logic (:class:`~.bridge.FleetBridge`) on a
  broker: its subscriptions, an inbox that paho's thread only fills, drained into the bridge
  on the owner's thread, and what the bridge answers published (the ROS node and the tests
  run the bridge through it).
- :class:`VehicleRunner`: a :class:`~.vehicle.MockVehicle` on a broker. It sets the last will
  (``connection`` 'CONNECTIONBROKEN' / 'CONNECTION_BROKEN', retained, QoS 1), publishes
  ``connection`` 'ONLINE' (retained, QoS 1) after every (re)connect, takes ``order`` and
  ``instantActions`` (QoS 0), steps the vehicle in real time, publishes ``state`` (QoS 0) on
  every event and at least every ``state_period_s``, publishes its ``factsheet`` (retained,
  §6.10 / §6.15) when a ``factsheetRequest`` asks for it, and on a clean stop publishes
  'OFFLINE' before it disconnects (§6.5 in 3.0, §6.14 in 2.1; QoS per §4.1 / §6.2). While
  the broker is away the vehicle keeps its order and drives to the end of its base (§4.1).
"""

from __future__ import annotations

import logging
import queue
import ssl
import threading
import time
import uuid
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import paho.mqtt.client as paho

from .endpoint import BrokerEndpoint
from .protocol import encode, topic
from .vehicle import MockVehicle

if TYPE_CHECKING:
    from .bridge import FleetBridge

__all__ = ["BridgeConnection", "MqttClient", "MqttConnectError", "MqttError", "VehicleRunner"]

log = logging.getLogger(__name__)

Handler = Callable[[str, bytes], None]


class MqttError(RuntimeError):
    """An MQTT operation failed; the message says which and what to check."""


class MqttConnectError(MqttError):
    """The broker could not be reached or refused the login."""


class MqttClient:
    """One MQTT connection (see the module doc).

    Args:
        endpoint: broker and credentials.
        client_id: unique per broker (a second client with the same id kicks the first off).
        will: (topic, payload) the broker publishes retained with QoS 1 if this client
            drops off without a clean disconnect.
        on_connect: called (on paho's thread) after every successful (re)connect, once the
            subscriptions are renewed.
        keepalive_s: the MQTT keepalive; the broker declares the client gone after 1.5 of
            it without traffic (the standard suggests about 15 s).
    """

    def __init__(self, endpoint: BrokerEndpoint, client_id: str,
                 will: tuple[str, bytes] | None = None,
                 on_connect: Callable[[], None] | None = None, keepalive_s: int = 15,
                 max_reconnect_delay_s: int = 5) -> None:
        if not isinstance(endpoint, BrokerEndpoint):
            raise TypeError(f"endpoint must be a BrokerEndpoint, got {type(endpoint).__name__}")
        self.endpoint = endpoint
        self.client_id = client_id
        self._on_connect_hook = on_connect
        self._keepalive_s = keepalive_s
        self._subs: dict[str, tuple[int, Handler]] = {}
        self._lock = threading.Lock()
        self._connected = threading.Event()
        self._answered = threading.Event()
        self._refusal: str | None = None
        self.connects = 0  # successful (re)connects so far
        c = paho.Client(paho.CallbackAPIVersion.VERSION2, client_id=client_id,
                        protocol=paho.MQTTv311, reconnect_on_failure=True)
        if endpoint.username is not None:
            c.username_pw_set(endpoint.username, endpoint.password)
        if endpoint.tls:
            c.tls_set(ca_certs=endpoint.ca_file, certfile=endpoint.cert_file,
                      keyfile=endpoint.key_file, cert_reqs=ssl.CERT_REQUIRED,
                      tls_version=ssl.PROTOCOL_TLS_CLIENT)
        if will is not None:
            c.will_set(will[0], will[1], qos=1, retain=True)
        c.reconnect_delay_set(min_delay=1, max_delay=max_reconnect_delay_s)
        c.on_connect = self._handle_connect
        c.on_disconnect = self._handle_disconnect
        c.on_message = self._handle_message
        self._client = c
        self._started = False

    # --- paho's thread --------------------------------------------------------------------

    def _handle_connect(self, client, userdata, flags, reason_code, properties) -> None:
        if reason_code.is_failure:
            self._refusal = str(reason_code)
            self._answered.set()
            return
        with self._lock:
            subs = dict(self._subs)
        for name, (qos, _) in subs.items():
            client.subscribe(name, qos)
        self.connects += 1
        self._connected.set()
        self._answered.set()
        if self._on_connect_hook is not None:
            self._on_connect_hook()

    def _handle_disconnect(self, client, userdata, flags, reason_code, properties) -> None:
        self._connected.clear()
        if not self._answered.is_set():  # closed before any CONNACK (e.g. TLS expected)
            self._refusal = f"it closed the connection before answering ({reason_code})"
            self._answered.set()
        log.info("%s: disconnected from %s (%s)", self.client_id, self.endpoint.url,
                 reason_code)

    def _handle_message(self, client, userdata, message) -> None:
        with self._lock:
            handlers = [h for name, (_, h) in self._subs.items()
                        if paho.topic_matches_sub(name, message.topic)]
        for h in handlers:
            try:
                h(message.topic, message.payload)
            except Exception:  # a handler bug must not kill the network thread
                log.exception("%s: handler for %s failed", self.client_id, message.topic)

    # --- API ------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def wait_connected(self, timeout_s: float) -> bool:
        """Whether the client is (or gets) connected within ``timeout_s``."""
        return self._connected.wait(timeout_s)

    def connect(self, timeout_s: float = 10.0) -> None:
        """Connect and start the network thread; from then on paho reconnects by itself.

        Raises:
            MqttConnectError: the broker is not there, TLS verification failed, or the broker
                refused the login (the message names the broker and what to check).
        """
        e = self.endpoint
        try:
            self._client.connect(e.host, e.port, keepalive=self._keepalive_s)
        except ssl.SSLError as err:
            raise MqttConnectError(
                f"TLS with {e.url} failed: {err}; check that ca_file ({e.ca_file}) is the CA "
                f"that signed the broker's certificate and that it names {e.host}") from err
        except OSError as err:
            raise MqttConnectError(f"cannot reach the MQTT broker at {e.url}: {err}; is it "
                                   "running (scripts/setup.sh installs mosquitto)?") from err
        self._client.loop_start()
        self._started = True
        if not self._answered.wait(timeout_s):
            self.close()
            raise MqttConnectError(f"no answer from the MQTT broker at {e.url} within "
                                   f"{timeout_s} s")
        if self._refusal is not None:
            reason = self._refusal
            self.close()
            raise MqttConnectError(f"the MQTT broker at {e.url} refused the login of "
                                   f"{e.username!r}: {reason}; check the username and "
                                   "password (the broker's password_file) and whether the "
                                   "broker wants TLS (mqtts://)")

    def subscribe(self, topic_filter: str, handler: Handler, qos: int = 0) -> None:
        """Call ``handler(topic, payload)`` for every message matching ``topic_filter``;
        the subscription is renewed after each reconnect."""
        with self._lock:
            self._subs[topic_filter] = (qos, handler)
        if self.connected:
            self._client.subscribe(topic_filter, qos)

    def publish(self, topic_name: str, payload: bytes, qos: int = 0, retain: bool = False,
                wait_s: float | None = None) -> bool:
        """Publish; with ``wait_s``, wait that long for the broker to have it (QoS 1).
        Returns whether it went out (False while disconnected)."""
        info = self._client.publish(topic_name, payload, qos=qos, retain=retain)
        if info.rc != paho.MQTT_ERR_SUCCESS:
            return False
        if wait_s is not None:
            try:
                info.wait_for_publish(wait_s)
            except (RuntimeError, ValueError):
                return False
            return info.is_published()
        return True

    def close(self) -> None:
        """Disconnect cleanly (no last will) and stop the network thread."""
        try:
            self._client.disconnect()
        finally:
            if self._started:
                self._client.loop_stop()
                self._started = False
            self._connected.clear()


class BridgeConnection:
    """A :class:`~.bridge.FleetBridge` on a broker (see the module doc): the bridge logic runs
    only on the thread that calls :meth:`drain` and :meth:`send`.

    Args:
        bridge: the bridge logic.
        endpoint: broker and the fleet's credentials.
        client_id: None gives ``agv_fleet_bridge-<random>``.
    """

    def __init__(self, bridge: FleetBridge, endpoint: BrokerEndpoint,
                 client_id: str | None = None, inbox_size: int = 10000) -> None:
        self.bridge = bridge
        self.client = MqttClient(endpoint,
                                 client_id or f"agv_fleet_bridge-{uuid.uuid4().hex[:8]}")
        self._inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=inbox_size)
        for f in bridge.subscriptions():
            self.client.subscribe(f, self._put)

    def _put(self, topic_name: str, payload: bytes) -> None:  # paho's thread: only queue
        try:
            self._inbox.put_nowait((topic_name, payload))
        except queue.Full:
            pass  # the bridge is stalled; states come again, and staleness shows it

    @property
    def endpoint(self) -> BrokerEndpoint:
        return self.client.endpoint

    @property
    def connected(self) -> bool:
        return self.client.connected

    def connect(self, timeout_s: float = 10.0) -> None:
        """Raises MqttConnectError (see :meth:`MqttClient.connect`)."""
        self.client.connect(timeout_s)

    def drain(self, now_s: float, limit: int = 2000) -> int:
        """Hand what arrived (at most ``limit`` messages) to the bridge; how many."""
        for n in range(limit):
            try:
                t, payload = self._inbox.get_nowait()
            except queue.Empty:
                return n
            self.bridge.on_mqtt(t, payload, now_s)
        return limit

    def send(self, out: Iterable[tuple[str, bytes]]) -> list[str]:
        """Publish the bridge's (topic, payload) pairs (QoS 0); the topics not sent."""
        return [t for t, payload in out if not self.client.publish(t, payload, qos=0)]

    def close(self) -> None:
        self.client.close()


class VehicleRunner:
    """Runs a :class:`~.vehicle.MockVehicle` on an MQTT broker (see the module doc).

    Args:
        vehicle: the vehicle (the runner's thread is the only one that touches it).
        endpoint: broker and the vehicle's credentials.
        interface: the topics' interfaceName (None: the standard's example for the version).
        state_period_s: the longest time between two ``state`` messages.
        tick_s: how often it steps the vehicle and reads messages.
    """

    def __init__(self, vehicle: MockVehicle, endpoint: BrokerEndpoint,
                 interface: str | None = None, state_period_s: float = 1.0,
                 tick_s: float = 0.05, clock: Callable[[], float] = time.monotonic) -> None:
        for name, value in (("state_period_s", state_period_s), ("tick_s", tick_s)):
            if not isinstance(value, (int, float)) or not 0 < value <= 60:
                raise ValueError(f"{name} = {value!r}; give seconds in (0, 60]")
        self.vehicle = vehicle
        self.endpoint = endpoint
        self.state_period_s = float(state_period_s)
        self.tick_s = float(tick_s)
        self._clock = clock
        v, m, s = vehicle.version, vehicle.manufacturer, vehicle.serial_number
        self.topics = {name: topic(v, m, s, name, interface)
                       for name in ("order", "instantActions", "state", "connection",
                                    "factsheet")}
        self._inbox: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=1000)
        self._online_due = threading.Event()
        self.client = MqttClient(
            endpoint, client_id=f"vda5050-{m}-{s}",
            will=(self.topics["connection"],
                  encode(vehicle.connection_message("CONNECTION_BROKEN"))),
            on_connect=self._online_due.set)
        for name in ("order", "instantActions"):
            self.client.subscribe(self.topics[name], self._inbound(name))

    def _inbound(self, name: str) -> Handler:
        def put(_topic: str, payload: bytes) -> None:
            try:
                self._inbox.put_nowait((name, payload))
            except queue.Full:
                log.warning("%s: inbox full, dropped a %s message", self.client.client_id,
                            name)
        return put

    def run(self, stop: threading.Event | None = None, max_runtime_s: float = 86400.0,
            connect_timeout_s: float = 10.0) -> None:
        """Connect, then run until ``stop`` is set or ``max_runtime_s`` has passed; on the
        way out publish 'OFFLINE' and disconnect.

        Raises:
            MqttConnectError: the first connection failed (see :meth:`MqttClient.connect`).
        """
        stop = stop or threading.Event()
        self.client.connect(connect_timeout_s)
        vehicle = self.vehicle
        start = last = self._clock()
        deadline = start + max_runtime_s
        last_state, last_key = -float("inf"), None
        at = (vehicle.last_node_id, vehicle.last_node_sequence_id)
        try:
            while not stop.is_set():
                now = self._clock()
                if now >= deadline:
                    log.info("%s: max runtime %.0f s reached", self.client.client_id,
                             max_runtime_s)
                    break
                for _ in range(100):  # at most 100 messages a tick
                    try:
                        name, payload = self._inbox.get_nowait()
                    except queue.Empty:
                        break
                    outcome = vehicle.receive(name, payload)
                    if outcome.accepted and name == "order":
                        log.info("%s: order %s update %d accepted", self.client.client_id,
                                 vehicle.order_id, vehicle.order_update_id)
                    elif not outcome.accepted and not outcome.ignored:
                        log.warning("%s: %s refused (%s): %s", self.client.client_id, name,
                                    outcome.error_type, outcome.reason)
                vehicle.step(max(0.0, now - last))
                last = now
                if (vehicle.last_node_id, vehicle.last_node_sequence_id) != at:
                    at = (vehicle.last_node_id, vehicle.last_node_sequence_id)
                    log.info("%s: reached node %s (sequenceId %d)%s", self.client.client_id,
                             *at, "" if self.client.connected else " while disconnected")
                if vehicle.factsheet_due and self.client.connected:
                    self.client.publish(self.topics["factsheet"],
                                        encode(vehicle.factsheet_message()), retain=True)
                if self._online_due.is_set() and self.client.connected:
                    self._online_due.clear()
                    self.client.publish(self.topics["connection"],
                                        encode(vehicle.connection_message("ONLINE")),
                                        qos=1, retain=True)
                    last_key = None  # a state right after (re)connecting
                key = vehicle.event_key()
                if (key != last_key or now - last_state >= self.state_period_s) \
                        and self.client.connected:
                    if self.client.publish(self.topics["state"],
                                           encode(vehicle.state_message())):
                        last_state, last_key = now, key
                stop.wait(self.tick_s)
        finally:
            if self.client.connected:
                self.client.publish(self.topics["connection"],
                                    encode(vehicle.connection_message("OFFLINE")), qos=1,
                                    retain=True, wait_s=2.0)
            self.client.close()
