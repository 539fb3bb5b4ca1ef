"""The VDA 5050 master bridge: its logic without a broker, then the real thing.

Pure tests (marked ``unit`` here): one :class:`FleetBridge` and one :class:`MockVehicle`
(the layer's own vehicle, which checks every order by §6.1.4) on the paper plant, messages
handed over by the test, so every exchange is recorded and checked message by message
against values written out here (node ids, sequenceIds, released flags).

With the real broker and real nodes (``mqtt``, ``dds``): Mosquitto on a free loopback port
with a password file, mock VDA 5050 vehicles as separate processes, the bridge, the planner,
the dispatcher and the fleet_monitor as ROS nodes on a private domain; the test also listens
on the broker (as the fleet user) to record the orders. Every wait is bounded.
"""

from __future__ import annotations

import json
import queue
import re
import signal
import subprocess
import time
import uuid
from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path

import pytest
from jsonschema import Draft202012Validator

from agv_fleet_manager.control.messages import (
    STATUS_ERROR,
    STATUS_HOLDING,
    STATUS_IDLE,
    STATUS_MOVING,
    STATUS_WORKING,
    CommandSpec,
    StateReport,
    TaskSpec,
    WaypointSpec,
)
from agv_fleet_manager.control.tracking import FleetTracker
from agv_fleet_manager.core import (
    CellGraph,
    PlanningConfig,
    RouteDatabase,
    load_plant,
    plant_from_dict,
)
from agv_fleet_manager.ros import env as ros_env
from agv_fleet_manager.ros import processes
from agv_fleet_manager.vda5050 import (
    MockVehicle,
    protocol_version,
    subscription,
    topic,
    validate,
)
from agv_fleet_manager.vda5050.bridge import BridgeSettings, FleetBridge, TaskStatusSpec
from agv_fleet_manager.vda5050.broker import BrokerError, MosquittoBroker, find_program
from agv_fleet_manager.vda5050.cell_nodes import CellNodes
from agv_fleet_manager.vda5050.mqtt import MqttClient
from agv_fleet_manager.vda5050.protocol import encode

from .conftest import PAPER, ROOT
from .event_lines import EventLines
from .test_vda5050 import schema_errors

PLANT = load_plant(PAPER)
CELLS = CellGraph(PLANT, 0.5)
NODES = CellNodes(CELLS, PLANT.name)
MFR, SN, AGV = "ACME", "SN-1", "agv01"
VERSIONS = ("2.1", "3.0")
POSITION = {"2.1": ("agvPosition", "positionInitialized"),
            "3.0": ("mobileRobotPosition", "localized")}
MAX_SPEED = {"2.1": "maxSpeed", "3.0": "maximumSpeed"}
unit = pytest.mark.unit


def lane(k: int, u: str = "n0_0", v: str = "n1_0") -> str:
    """The VDA 5050 node id of the k-th cell from u on lane u-v, written out."""
    return u if k == 0 else (v if k == 20 else f"{u}~{v}@{k}")


class Rig:
    """A bridge and one vehicle; the test carries every message and records it. The first
    tick (the bridge's factsheetRequest, and the vehicle's factsheet) is done here."""

    def __init__(self, version: str, start: str = "n0_0", x: float | None = None,
                 nodes: CellNodes = NODES, vehicle: dict | None = None, **settings) -> None:
        self.version, self.nodes = version, nodes
        plant = nodes.cells.plant
        self.bridge = FleetBridge(BridgeSettings(protocol_version(version), MFR, (AGV,),
                                                 {AGV: SN}, 0.5, **settings), nodes)
        c = nodes.cell(start)
        sx, sy = nodes.xy(c)
        self.t = 1.7e9  # s since the epoch: the vehicle's header clock is the rig's
        self.v = MockVehicle(version, MFR, SN, x_m=sx if x is None else x, y_m=sy,
                             map_id=plant.name, last_node_id=start,
                             clock=lambda: datetime.fromtimestamp(self.t, timezone.utc),
                             **{"speed_mps": 0.5, **(vehicle or {})})
        self.plan = 0
        self.sent: list[tuple[str, dict]] = []
        self.outcomes = []
        self.feed("connection", self.v.connection_message())
        self.report()
        self.first_tick = self.tick()

    def feed(self, sub: str, message) -> bool:
        payload = message if isinstance(message, bytes) else encode(message)
        return self.bridge.on_mqtt(topic(self.version, MFR, SN, sub), payload, self.t)

    def report(self) -> None:
        assert self.feed("state", self.v.state_message())

    def command(self, names: list[str], deliver: bool = True, dt: float = 1.0,
                hold: bool = False) -> list[tuple[str, dict]]:
        """A route command stamped now: be at names[k]'s cell at now + k·dt."""
        self.plan += 1
        nodes = self.nodes
        wps = tuple(WaypointSpec(self.t + k * dt, *nodes.xy(nodes.cell(n)), nodes.cell(n))
                    for k, n in enumerate(names))
        cmd = CommandSpec(AGV, self.plan, self.t, wps, 5.0, hold)
        return self._out(self.bridge.on_command(AGV, cmd, self.t), deliver)

    def _out(self, out, deliver: bool) -> list[tuple[str, dict]]:
        msgs = []
        for t, payload in out:
            sub = t.rsplit("/", 1)[1]
            assert t == topic(self.version, MFR, SN, sub)
            m = json.loads(payload)
            validate(m, sub, self.version)
            msgs.append((sub, m))
            self.sent.append((sub, m))
            if deliver:
                self.outcomes.append(self.v.receive(sub, payload))
                assert self.outcomes[-1].accepted, self.outcomes[-1]
        if deliver:
            if self.v.factsheet_due:
                assert self.feed("factsheet", self.v.factsheet_message())
            self.report()
        return msgs

    def tick(self, deliver: bool = True) -> list[tuple[str, dict]]:
        return self._out(self.bridge.tick(self.t), deliver)

    def run(self, seconds: float, dt: float = 0.1) -> None:
        for _ in range(int(round(seconds / dt))):
            self.v.step(dt)
            self.t += dt
            self.report()

    def state(self):
        (s,) = self.bridge.states(self.t)
        return s


def names(k0: int, n: int = 6, u: str = "n0_0", v: str = "n1_0") -> list[str]:
    return [lane(k, u, v) for k in range(k0, k0 + n)]


def graph(m: dict) -> tuple[list, list]:
    return ([(n["nodeId"], n["sequenceId"], n["released"]) for n in m["nodes"]],
            [(e["sequenceId"], e["released"]) for e in m["edges"]])


# --- pure: cells as nodes, states ---------------------------------------------------------


@unit
def test_every_cell_is_a_vda_node_and_back():
    assert NODES.node_id(CELLS.node_cell["n1_0"]) == "n1_0"
    c = CELLS.lane_cells[("n1_0", "n2_0")][3]
    assert NODES.node_id(c) == "n1_0~n2_0@3"
    assert NODES.xy(c) == pytest.approx((11.5, 0.0))
    assert all(NODES.cell(NODES.node_id(k)) == k for k in range(CELLS.num_cells))
    assert NODES.cell("n9_9") is None


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_state_becomes_the_planners_agv_state(version):
    r = Rig(version)
    s = r.state()
    assert (s.agv_id, s.cell, s.status, s.obstacle) == (AGV, CELLS.node_cell["n0_0"],
                                                        STATUS_IDLE, "")
    assert (s.x_m, s.y_m, s.speed_mps) == (0.0, 0.0, 0.0)
    r.command(names(0))
    r.run(1.2)
    s = r.state()
    assert s.status == STATUS_MOVING and s.speed_mps == pytest.approx(0.5, rel=0.05)
    assert s.x_m == pytest.approx(0.6, abs=0.006) and s.cell == NODES.cell(lane(1))  # 10 ms
    assert (s.edge_from, s.edge_to) == ("n0_0", "n1_0")
    assert s.edge_offset_m == pytest.approx(0.6, abs=0.006)
    r.run(2.5)  # at the end of its base (cell 3), waiting for more
    s = r.state()
    assert (s.status, s.cell, s.speed_mps) == (STATUS_HOLDING, NODES.cell(lane(3)), 0.0)
    # not localised: the position of lastNodeId
    m = r.v.state_message()
    field, valid = POSITION[version]
    m[field].update(x=25.0, y=7.0)
    m[field][valid] = False
    r.t += 0.1
    assert r.feed("state", m)
    assert (r.state().x_m, r.state().y_m) == pytest.approx(NODES.xy(NODES.cell(lane(3))))


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_positions_are_for_the_published_instant(version):
    """Between two reports a driving vehicle is where its speed has taken it since the
    report's timestamp, never past the next released node; a standing one stays."""
    r = Rig(version)
    r.command(names(0))
    r.run(1.2)  # reported at x = 0.6, driving to cell 2 (x = 1.0)
    assert r.bridge.states(r.t, r.t + 0.4)[0].x_m == pytest.approx(0.8, abs=0.011)
    assert r.bridge.states(r.t, r.t + 0.9)[0].x_m == pytest.approx(1.0)
    assert r.bridge.states(r.t, r.t - 0.5)[0].x_m == pytest.approx(0.6, abs=0.011)
    r.run(2.5)  # at its base end, standing
    assert r.bridge.states(r.t, r.t + 0.5)[0].x_m == pytest.approx(1.5)


@unit
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("case", ["broken", "offline", "manual", "fatal", "stale",
                                  "paused_on_vehicle", "lost"])
def test_a_vehicle_that_cannot_follow_plans_is_reported_as_an_obstacle(version, case):
    r = Rig(version)
    expect = {"broken": "CONNECTION_BROKEN", "offline": "OFFLINE", "manual": "MANUAL",
              "fatal": "FATAL", "stale": "no state for", "paused_on_vehicle": "paused",
              "lost": "no position"}[case]
    if case in ("broken", "offline"):
        r.feed("connection", r.v.connection_message(
            "CONNECTION_BROKEN" if case == "broken" else "OFFLINE"))
    elif case == "manual":
        r.v.set_operating_mode("MANUAL")
        r.report()
    elif case == "fatal":
        m = r.v.state_message()
        m["errors"] = [{"errorType": "motorFault", "errorLevel": "FATAL",
                        "errorDescription": "drive 2 overheated"}]
        assert r.feed("state", m)
    elif case == "stale":
        r.t += 1.5  # stale_after_s 1.0
    elif case == "lost":
        m = r.v.state_message()
        m[POSITION[version][0]][POSITION[version][1]] = False
        m["lastNodeId"] = ""
        assert r.feed("state", m)
    else:
        action = {"actionId": "button", "actionType": "startPause", "blockingType": "NONE"}
        r.v.receive_instant_actions({**r.v.headers.next("instantActions"),
                                     "actions": [action]})
        r.report()
    s = r.state()
    assert s.status == STATUS_ERROR and expect in s.obstacle, s.obstacle
    assert r.command(names(0), deliver=False) == []  # nothing it could take now


@unit
def test_the_planner_plans_an_agv_in_status_error_as_a_fixed_obstacle():
    """The planner's side (control/tracking.py): STATUS_ERROR -> fixed obstacle, reported."""
    cfg = PlanningConfig()
    ids = [f.agv_id for f in PLANT.fleet]
    tr = FleetTracker(CELLS, RouteDatabase(CELLS), ids, cfg, 0.5)
    assert tr.set_task(TaskSpec("t1", "agv01", route="circumference")) is None
    x, y = PLANT.xy("n0_0")
    p = tr.update_state(StateReport("agv01", 3.0, x, y, status=STATUS_ERROR))
    assert p is not None and p.kind == "agv_error"
    snap = tr.snapshot(3.0, 1, 2.0)
    (a,) = [a for a in snap.snapshot.agvs if a.agv_id == "agv01"]
    assert not a.active and a.path_ahead == (CELLS.node_cell["n0_0"],)
    assert "agv01" in snap.stale and any("agv01: fixed obstacle" in n for n in snap.notes)
    assert tr.update_state(StateReport("agv01", 3.5, x, y, status=STATUS_HOLDING)) is None
    (a,) = [a for a in tr.snapshot(3.5, 2, 2.0).snapshot.agvs if a.agv_id == "agv01"]
    assert a.active


# --- pure: orders from route commands -----------------------------------------------------


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_base_is_what_the_period_reaches_horizon_the_rest_stitched_every_cycle(version):
    r = Rig(version)
    (sub, m0), = r.command(names(0))  # cycle 0 at t: cells 0..5, period 3 s
    assert sub == "order" and (m0["orderUpdateId"], m0["headerId"]) == (0, 0)
    assert graph(m0) == ([(lane(k), 2 * k, k <= 3) for k in range(6)],
                         [(2 * k + 1, k < 3) for k in range(5)])
    r.run(3.5)
    assert r.v.last_node_id == lane(3) and not r.v.driving  # stopped at the end of its base
    (sub, m1), = r.command(names(3))  # cycle 1: from cell 3
    assert m1["orderId"] == m0["orderId"] and (m1["orderUpdateId"], m1["headerId"]) == (1, 1)
    assert graph(m1) == ([(lane(k), 2 * k, k <= 6) for k in range(3, 9)],
                         [(2 * k + 1, k < 6) for k in range(3, 8)])
    assert m1["nodes"][0] == m0["nodes"][3]  # the decision point resent as first sent
    r.run(1.0)
    (sub, m2), = r.command(names(5))  # early: the vehicle is still on its way to cell 6
    assert (m2["orderUpdateId"], m2["headerId"]) == (2, 2)
    assert graph(m2)[0][0] == (lane(6), 12, True)  # stitched at the decision point
    assert [n[0] for n in graph(m2)[0] if n[2]] == [lane(k) for k in (6, 7, 8)]
    r.run(4.0)
    assert r.v.last_node_id == lane(8) and not r.v.driving
    assert r.v.error_types() == () and all(o.accepted for o in r.outcomes)
    if version == "2.1":
        assert all(e["startNodeId"] and e["endNodeId"] for sub, m in r.sent if sub == "order"
                   for e in m["edges"])


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_a_hold_releases_nothing_and_the_vehicle_stays_at_its_base_end(version):
    r = Rig(version)
    r.command(names(0))
    r.run(3.5)
    assert r.command([lane(3)] * 6, hold=True) == []
    r.run(2.0)
    assert r.v.last_node_id == lane(3) and (r.v.x, r.v.driving) == (1.5, False)


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_edge_speed_limit_where_the_plan_slows_the_agv(version):
    r = Rig(version)
    (sub, m), = r.command([lane(0), lane(0), lane(1), lane(2), lane(3), lane(4)])
    key = MAX_SPEED[version]
    assert m["edges"][0][key] == pytest.approx(0.25)  # 0.5 m planned over 2 s
    assert all(key not in e for e in m["edges"][1:])
    assert [n["released"] for n in m["nodes"]] == [True, True, True, False, False]
    r.run(1.0)
    assert r.v.x == pytest.approx(0.25, abs=1e-6)  # half way, not at cell 1 a second early
    r.run(1.0)
    assert r.v.last_node_id == lane(1)


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_emergency_hold_pauses_a_vehicle_short_of_its_base_end_and_resumes_it(version):
    r = Rig(version)
    r.command(names(0))
    r.run(1.2)  # at 0.6 m: the planner sees it at cell 1 and holds it there
    (sub, m), = r.command([lane(1)] * 6, hold=True)
    assert (sub, [a["actionType"] for a in m["actions"]]) == ("instantActions",
                                                              ["startPause"])
    assert r.v.paused and r.state().status == STATUS_HOLDING  # held by the plan: no obstacle
    x = r.v.x
    r.run(2.0)
    assert r.v.x == x
    out = r.command(names(1))  # full speed through the decision point (cell 3) again
    assert [(s, m.get("actions", [{}])[0].get("actionType")) for s, m in out] == [
        ("instantActions", "stopPause"), ("order", None)]
    assert [n["nodeId"] for n in out[1][1]["nodes"] if n["released"]] == [lane(3), lane(4)]
    r.run(3.5)
    assert r.v.last_node_id == lane(4) and not r.v.paused


@unit
def test_a_plan_that_waits_before_the_base_end_pauses_and_resumes_on_its_time():
    r = Rig("3.0")
    r.command(names(0))
    r.run(1.2)
    (sub, m), = r.command([lane(1), lane(1), lane(2), lane(3), lane(4), lane(5)])
    assert m["actions"][0]["actionType"] == "startPause"  # it would reach cell 3 a second early
    assert r.tick() == []
    r.run(0.5)
    assert r.tick() == []
    r.run(0.5)  # the plan sets off from cell 1 now (it reaches cell 3 at +3 s at full speed)
    (sub, m), = r.tick()
    assert m["actions"][0]["actionType"] == "stopPause" and not r.v.paused


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_operator_stop_pauses_and_the_next_plan_resumes(version):
    r = Rig(version)
    r.command(names(0))
    r.run(1.0)
    (sub, m), = r._out(r.bridge.set_operator_stop(AGV, True, r.t), True)
    assert m["actions"][0]["actionType"] == "startPause"
    assert r.state().status == STATUS_ERROR and r.state().obstacle == "operator stop"
    assert r.command(names(1)) == []
    assert r._out(r.bridge.set_operator_stop(AGV, False, r.t), True) == []
    r.run(1.0)
    assert r.v.paused and r.state().status == STATUS_HOLDING
    out = r.command(names(1))
    assert out[0][1]["actions"][0]["actionType"] == "stopPause"


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_another_way_than_the_base_cancels_the_order_and_starts_a_new_one(version):
    r = Rig(version, start="n1_0~n2_0@18")
    (_, m0), = r.command(["n1_0~n2_0@18", "n1_0~n2_0@19", "n2_0", "n2_0~n3_0@1",
                          "n2_0~n3_0@2", "n2_0~n3_0@3"])
    r.t += 0.2
    out = r.command(["n1_0~n2_0@18", "n1_0~n2_0@19", "n2_0", "n2_0~n2_1@1", "n2_0~n2_1@2",
                     "n2_0~n2_1@3"])
    assert [s for s, _ in out] == ["instantActions", "order"]
    assert out[0][1]["actions"][0]["actionType"] == "cancelOrder"
    m1 = out[1][1]
    assert m1["orderId"] != m0["orderId"] and m1["orderUpdateId"] == 0
    assert [n["nodeId"] for n in m1["nodes"] if n["released"]][-1] == "n2_0~n2_1@1"
    r.run(3.5)
    assert r.v.last_node_id == "n2_0~n2_1@1"


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_a_lost_update_is_resent_once_the_state_shows_it_missing(version):
    r = Rig(version)
    r.command(names(0))
    r.run(2.0)
    (_, lost), = r.command(names(2), deliver=False)
    r.run(0.5)
    assert r.tick() == []  # not due yet
    r.run(0.7)
    (sub, again), = r.tick()
    assert (again["orderId"], again["orderUpdateId"]) == (lost["orderId"], 1)
    assert again["headerId"] == lost["headerId"] + 1 and again["nodes"] == lost["nodes"]
    assert r.v.order_update_id == 1 and r.tick() == []


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_a_refused_update_makes_it_an_obstacle_until_a_new_order_is_taken(version):
    r = Rig(version)
    r.command(names(0))
    r.run(3.5)
    r.command(names(3), deliver=False)  # lost
    (_, m), = r.command(names(4), deliver=False)  # stitched at cell 6, which it never got
    assert not r.v.receive("order", encode(m)).accepted
    r.report()
    s = r.state()
    assert s.status == STATUS_ERROR and "refused our order" in s.obstacle
    out = r.command(names(3))  # the planner saw it at cell 3
    assert [s for s, _ in out] == ["instantActions", "order"]  # cancel, then a new order
    assert out[1][1]["orderUpdateId"] == 0 and r.state().status != STATUS_ERROR


@unit
def test_invalid_messages_are_refused_whole_with_the_reason():
    r = Rig("3.0")
    before = r.bridge.links[AGV].state
    m = r.v.state_message()
    del m["driving"]
    assert not r.feed("state", m)
    m = r.v.state_message()
    m["version"] = "2.1.0"  # another major version on a v3 topic
    assert not r.feed("state", m)
    m = r.v.state_message()
    m["serialNumber"] = "SN-2"
    assert not r.feed("state", m)
    assert not r.feed("state", b'{"headerId": NaN}')
    events = [t for _, t in r.bridge.take_events()]
    assert any("driving" in t and "required" in t for t in events)
    assert any("version" in t for t in events) and any("SN-2" in t for t in events)
    assert r.bridge.links[AGV].state is before  # nothing applied
    b = r.bridge.links[AGV].builder
    cmd = CommandSpec(AGV, 7, r.t, (WaypointSpec(r.t, 0.0, 0.0, 0),
                                    WaypointSpec(r.t + 1, 5.0, 0.0, NODES.cell(lane(10)))),
                      5.0, False)
    assert r.bridge.on_command(AGV, cmd, r.t) == []  # a jump of ten cells
    assert any("not one cell along a lane" in t for _, t in r.bridge.take_events())
    assert (b.order_id, r.bridge.links[AGV].plan_key) == (None, None)


@unit
def test_vehicles_are_found_by_serial_number_when_none_are_configured():
    br = FleetBridge(BridgeSettings(protocol_version("2.1"), "", ("agv01", "agv02"), None,
                                    0.5), NODES)
    v = MockVehicle("2.1", "OTHER", "agv02", map_id=PLANT.name, last_node_id="n1_0")
    assert br.on_mqtt(topic("2.1", "OTHER", "agv02", "state"), encode(v.state_message()), 1.0)
    assert list(br.links) == ["agv02"] and br.links["agv02"].manufacturer == "OTHER"
    stray = MockVehicle("2.1", "OTHER", "agv99", map_id=PLANT.name)
    assert not br.on_mqtt(topic("2.1", "OTHER", "agv99", "state"),
                          encode(stray.state_message()), 1.0)
    assert any("ignoring vehicle OTHER/agv99" in t for _, t in br.take_events())
    assert br.subscriptions() == ["uagv/v2/+/+/state", "uagv/v2/+/+/connection",
                                  "uagv/v2/+/+/factsheet"]


# --- pure: pick and drop at stations, factsheet --------------------------------------------

#: a - b - c - d - a, 2 m lanes (4 cells), stations A, B, C at a, b, c
TINY = plant_from_dict({
    "name": "tiny", "params": {"speed_mps": 0.5, "agv_length_m": 1.0, "agv_width_m": 0.6},
    "nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 2, "y": 0},
              {"id": "c", "x": 2, "y": 2}, {"id": "d", "x": 0, "y": 2}],
    "lanes": [{"from": "a", "to": "b"}, {"from": "b", "to": "c"}, {"from": "c", "to": "d"},
              {"from": "d", "to": "a"}],
    "stations": [{"id": "A", "node": "a"}, {"id": "B", "node": "b"}, {"id": "C", "node": "c"}]})
TINY_NODES = CellNodes(CellGraph(TINY, 0.5), TINY.name)
AB = ["a", "a~b@1", "a~b@2", "a~b@3", "b"]
BC = ["b", "b~c@1", "b~c@2", "b~c@3", "c"]


def tiny(version: str, start: str = "a", **vehicle) -> Rig:
    vehicle.setdefault("pick_s", 1.0)
    vehicle.setdefault("drop_s", 1.0)
    return Rig(version, start=start, nodes=TINY_NODES, vehicle=vehicle)


def active(r: Rig, task_id: str = "t1", stations=("A", "B"), state: str = "active", **kw):
    r.bridge.on_task_status(TaskStatusSpec(task_id, state, AGV, tuple(stations), **kw))


def actions_on(m: dict) -> list[tuple[str, int, list[str]]]:
    return [(n["nodeId"], n["sequenceId"], [a["actionId"] for a in n["actions"]])
            for n in m["nodes"] if n["actions"]]


def vehicle_action(r: Rig, action_id: str) -> str | None:
    return {a["actionId"]: a["actionStatus"]
            for a in r.v.state_message()["actionStates"]}.get(action_id)


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_a_transport_task_is_picked_at_its_first_station_and_dropped_at_its_last(version):
    r = tiny(version, drop_s=1.5)
    active(r)  # it stands at A: the planner must wait for the pick from now on
    assert r.state().status == STATUS_WORKING and r.state().task_id == "t1"
    (sub, m), = r.command(["a"] * 3, hold=True)  # no order yet: a one-node order at A
    assert actions_on(m) == [("a", 0, ["t1-pick"])]
    a = m["nodes"][0]["actions"][0]
    assert (a["actionType"], a["blockingType"]) == ("pick", "HARD")
    assert a["actionParameters"] == [{"key": "stationName", "value": "A"},
                                     {"key": "stationType", "value": "floor"},
                                     {"key": "loadType", "value": "EPAL"}]
    seen = []
    for _ in range(12):
        r.run(0.1)
        seen.append((vehicle_action(r, "t1-pick"), r.state().status))
    assert seen[0] == ("INITIALIZING", STATUS_WORKING) and seen[5] == ("RUNNING", STATUS_WORKING)
    assert seen[-1][0] == "FINISHED" and seen[-1][1] != STATUS_WORKING
    q = r.bridge.stations[AGV]
    assert [x.action_id for x in q.pending] == ["t1-drop"]
    assert r.v.state_message()["loads"] == [{"loadType": "EPAL"}]
    # the next leg, A to B in two cycles: the drop on b, horizon then base, one id
    (_, m1), = r.command(AB)
    r.run(3.2)
    (_, m2), = r.command(AB[3:])
    assert actions_on(m1) == [("a", 0, ["t1-pick"]), ("b", 8, ["t1-drop"])]
    assert actions_on(m2) == [("b", 8, ["t1-drop"])] and m2["nodes"][-1]["released"]
    assert m1["nodes"][0] == m["nodes"][0]  # the decision point resent as it was sent
    r.run(1.2)
    assert r.v.last_node_id == "b" and r.state().status == STATUS_WORKING
    assert r.state().speed_mps == 0.0
    r.run(1.7)
    assert vehicle_action(r, "t1-drop") == "FINISHED" and q.pending == []
    assert r.state().status == STATUS_IDLE and r.v.state_message()["loads"] == []
    for sub, msg in r.sent:
        assert schema_errors(msg, sub, version) == [], (sub, msg)
    assert r.v.error_types() == () and all(o.accepted for o in r.outcomes)
    events = [t for _, t in r.bridge.take_events()]
    assert any("pick at station A (node a, task t1) FINISHED" in t for t in events)
    assert any("drop at station B (node b, task t1) FINISHED" in t for t in events)


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_a_pick_where_the_vehicle_already_ended_its_order_goes_on_an_added_node(version):
    r = tiny(version)
    r.command(AB, dt=0.6)  # all of it in the base
    r.run(4.5)
    assert r.v.idle and r.v.last_node_id == "b"
    active(r, stations=("B", "C"))
    assert r.state().status == STATUS_WORKING  # at B: the planner waits from now on
    (sub, m), = r.command(["b"] * 3, hold=True)  # a hold: an update that adds b for the pick
    assert [(n["nodeId"], n["sequenceId"], n["released"]) for n in m["nodes"]] == [
        ("b", 8, True), ("b", 10, True)]
    assert actions_on(m) == [("b", 10, ["t1-pick"])] and m["orderUpdateId"] == 1
    assert schema_errors(m, "order", version) == []
    r.run(0.5)
    assert (r.v.last_node_sequence_id, vehicle_action(r, "t1-pick")) == (10, "RUNNING")
    assert r.state().status == STATUS_WORKING
    assert r.command(["b"] * 3, hold=True) == []  # b carries it now: nothing more to send
    r.run(0.7)
    assert r.state().status != STATUS_WORKING
    (_, m2), = r.command(BC, dt=0.6)  # stitched at the added node, the drop at c
    assert (m2["nodes"][0]["sequenceId"], actions_on(m2)) == (10, [
        ("b", 10, ["t1-pick"]), ("c", 18, ["t1-drop"])])
    r.run(5.5)
    assert vehicle_action(r, "t1-drop") == "FINISHED" and r.bridge.stations[AGV].pending == []


@unit
def test_the_agv_is_working_once_the_bridge_puts_it_on_the_station_cell():
    """Between reports the bridge moves a driving vehicle on; where that puts it on the cell
    of the station at the end of its base, it reports STATUS_WORKING (speed 0) already."""
    r = tiny("3.0")
    active(r, stations=("B", "C"))
    r.command(AB, dt=0.6)
    r.run(3.2)  # at 1.6 m, on a~b@3's cell, b (2.0 m) released with the pick
    assert r.state().status == STATUS_MOVING
    (ahead,) = r.bridge.states(r.t, r.t + 0.4)  # 1.8 m: b's cell
    assert (ahead.status, ahead.cell, ahead.speed_mps) == (STATUS_WORKING,
                                                           TINY_NODES.cell("b"), 0.0)


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_no_station_actions_for_other_tasks_nor_after_done_cancel_or_another_task(version):
    r = tiny(version)
    for other in ({"stations": ("A",)}, {"stations": ("A", "B"), "loop": True},
                  {"stations": (), "route": "loop1"}):
        active(r, task_id=f"x{len(other)}", **other)
        assert r.bridge.stations[AGV].pending == [] and r.state().status != STATUS_WORKING
    active(r, "t1", ("B", "C"))
    (_, m), = r.command(AB)
    assert actions_on(m) == [("b", 8, ["t1-pick"])]  # in the horizon
    active(r, "t1", ("B", "C"), state="cancelled", reason="operator")
    assert r.bridge.stations[AGV].pending == []
    r.run(3.2)
    (_, m2), = r.command(AB[3:])
    assert actions_on(m2) == [] and vehicle_action(r, "t1-pick") is None  # dropped (§6.6.9.1)
    r.run(1.5)
    assert r.state().status == STATUS_IDLE
    active(r, "t2", ("C", "A"))
    active(r, "t3", ("B", "C"))  # another task becomes active on this AGV: t2's actions go
    q = r.bridge.stations[AGV]
    assert (q.task_id, [x.action_id for x in q.pending]) == ("t3", ["t3-pick", "t3-drop"])
    for state in ("done", "failed", "accepted"):
        active(r, "t3", ("B", "C"))
        active(r, "t3", ("B", "C"), state=state)
        assert (q.task_id, q.pending) == ("", []), state
    active(r, "t4", ("B", "C"))
    r.bridge.on_task_status(TaskStatusSpec("t4", "active", "agv02", ("B", "C")))
    assert q.pending == []  # active on another AGV now
    active(r, "t5", ("A", "Z"))
    assert any("station 'Z' is not a station" in t for _, t in r.bridge.take_events())


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_a_failed_pick_is_reported_and_ends_the_tasks_station_actions(version):
    r = tiny(version)
    r.v.load = {"loadType": "KLT"}  # already loaded: the pick fails
    active(r)
    r.command(["a"] * 3, hold=True)
    r.run(0.2)
    q = r.bridge.stations[AGV]
    assert vehicle_action(r, "t1-pick") == "FAILED" and q.pending == []
    assert "pick at station A (node a, task t1) FAILED: it already carries a load" in q.failure
    s = r.state()
    assert s.status == STATUS_IDLE and s.obstacle == ""  # back to normal: the planner goes on
    events = [(lvl, t) for lvl, t in r.bridge.take_events() if "FAILED" in t]
    assert events and events[0][0] == "warning" and "drop at station B" in events[0][1]
    (_, m), = r.command(AB)
    assert actions_on(m) == [("a", 0, ["t1-pick"])]  # no drop on b


@unit
@pytest.mark.parametrize("version", VERSIONS)
def test_the_factsheet_is_requested_kept_and_checked_against_the_plant(version):
    r = tiny(version)
    (sub, m), = r.first_tick
    assert (sub, [a["actionType"] for a in m["actions"]]) == ("instantActions",
                                                              ["factsheetRequest"])
    link = r.bridge.links[AGV]
    assert link.factsheet is not None and link.factsheet.speed_max_mps == 0.5
    assert r.tick() == []  # confirmed by the state (FINISHED): not sent again
    events = [(lvl, t) for lvl, t in r.bridge.take_events() if "factsheet" in t]
    assert [lvl for lvl, _ in events] == ["info"] and "max speed 0.50 m/s" in events[0][1]
    # a vehicle slower than the plant and larger than its AGVs: two warnings
    big = Rig(version, start="a", nodes=TINY_NODES, footprints={AGV: (0.9, 0.6)},
              vehicle={"speed_mps": 0.4, "length_m": 1.1})
    warn = [t for lvl, t in big.bridge.take_events() if lvl == "warning"]
    assert any("maximum speed 0.40 m/s is below the plant's speed_mps 0.50" in t for t in warn)
    assert any("1.10 x 0.60 m is larger than the plant's 0.90 x 0.60 m" in t for t in warn)
    # a factsheet that is not one is refused, the one kept stays
    bad = r.v.factsheet_message()
    del bad["typeSpecification"]
    assert not r.feed("factsheet", bad) and link.factsheet is not None
    assert Rig(version, request_factsheet=False).first_tick == []


# --- real broker, real nodes --------------------------------------------------------------

IDS = [f"agv{i:02d}" for i in range(1, 7)]  # circumference and west loops: merges, crossings
VERSION = "3.0"
STARTUP_S = 150.0
WAIT_S = 60.0
SHARED = ROOT.parent / "shared/vda5050"
# Collisions are what the monitor must never see. Near misses (centres closer than 1.5 m) are
# not asserted here: the vehicles execute asynchronously, and a follower the planner keeps at
# exactly the safety distance comes a few cm closer when its order update is handled some
# 100 ms before its leader's (on a loaded machine); the demo reports them.


def order_schema():
    base = SHARED / "3.0.0/json_schemas" if SHARED.is_dir() else \
        ROOT / "agv_fleet_manager/vda5050/schemas/3.0.0"
    return Draft202012Validator(json.loads((base / "order.schema").read_text()))


class Watch(EventLines):
    """The monitor's JSON lines, taken as they come; bounded waits on conditions."""

    def __init__(self, proc, fleet):
        super().__init__(proc, fleet)
        self.events = defaultdict(list)
        self.states = defaultdict(list)

    def _take(self, ev: dict) -> None:
        self.events[ev.get("event")].append(ev)
        if ev.get("event") == "state":
            self.states[ev["agv"]].append(ev)

    def report(self) -> dict:
        n = len(self.events["report"])
        self.proc.popen.stdin.write(json.dumps({"cmd": "report"}) + "\n")
        self.proc.popen.stdin.flush()
        self.wait(lambda: len(self.events["report"]) > n, 30.0, "a report")
        return self.events["report"][n]

    def moved_since(self, a: str, t0: float) -> bool:
        xy = {(round(s["x"], 3), round(s["y"], 3)) for s in self.states[a] if s["t"] >= t0}
        return len(xy) > 1


class Orders:
    """The test listening on the broker as the fleet user: every order, by serial."""

    def __init__(self, broker):
        self.q: queue.Queue = queue.Queue()
        self.by_serial: dict[str, list[tuple[float, dict]]] = defaultdict(list)
        self.client = MqttClient(broker.endpoint("fleet"), f"test-{uuid.uuid4().hex[:8]}")
        self.client.subscribe(subscription(VERSION, "order"),
                              lambda t, p: self.q.put((time.time(), t, p)))
        self.client.connect()

    def take(self) -> None:
        for _ in range(100000):
            try:
                when, t, p = self.q.get_nowait()
            except queue.Empty:
                return
            self.by_serial[t.split("/")[3]].append((when, json.loads(p)))

    def last(self, serial: str) -> dict | None:
        self.take()
        got = self.by_serial[serial]
        return got[-1][1] if got else None


@pytest.fixture(scope="module")
def vda_env():
    try:
        find_program("mosquitto")
    except BrokerError as exc:
        pytest.skip(str(exc))
    env = ros_env.ros_environment(None)
    why = ros_env.ros_import_problem(env)
    if why:
        pytest.skip(why)
    return ros_env.ros_environment(processes.free_domain_id())


@pytest.fixture(scope="module")
def broker(tmp_path_factory):
    users = {"fleet": "fleet-" + uuid.uuid4().hex[:8], "vehicle": "veh-" + uuid.uuid4().hex[:8]}
    b = MosquittoBroker(tmp_path_factory.mktemp("mosquitto"), users)
    b.start()
    yield b
    b.stop()


@pytest.fixture(scope="module")
def vda_fleet(vda_env, broker, tmp_path_factory):
    f = processes.Fleet(log_dir=tmp_path_factory.mktemp("vda_nodes"))
    orders = Orders(broker)
    try:
        mon = processes.start_vda_nodes(f, vda_env, plant=str(PAPER), agv_ids=IDS, solver="sa",
                                        duration_s=0.0, seed=0, broker=broker,
                                        version=VERSION, emit_states=True)
        w = Watch(mon, f)
        w.wait(lambda: w.events["watching"], STARTUP_S, "the monitor to see every vehicle")
        yield w, orders
    finally:
        f.stop()
        orders.client.close()


def _reached(log: Path) -> list[tuple[str, int, bool]]:
    """(node, sequenceId, while disconnected) of every node the vehicle logged reaching."""
    return [(m.group(1), int(m.group(2)), bool(m.group(3))) for m in re.finditer(
        r"reached node (\S+) \(sequenceId (\d+)\)( while disconnected)?", log.read_text())]


@pytest.mark.mqtt
@pytest.mark.dds
@pytest.mark.slow
def test_the_planner_drives_vda_vehicles_through_the_bridge_without_collision(vda_fleet):
    w, orders = vda_fleet
    w.wait(lambda: all(w.moved_since(a, 0.0) for a in IDS), STARTUP_S, "every vehicle to move")
    w.wait(lambda: (orders.take() or True) and all(
        len(orders.by_serial[a]) >= 4 for a in IDS), WAIT_S, "four orders per vehicle")
    schema = order_schema()
    for a in IDS:
        msgs = [m for _, m in orders.by_serial[a]]
        for m in msgs:
            assert not list(schema.iter_errors(m)), (a, m)
        heads = [m["headerId"] for m in msgs]
        assert heads == sorted(set(heads)), (a, heads)
        for prev, m in zip(msgs, msgs[1:]):
            if m["orderId"] != prev["orderId"]:
                assert m["orderUpdateId"] == 0 and m["nodes"][0]["sequenceId"] == 0, m
                continue
            assert m["orderUpdateId"] == prev["orderUpdateId"] + 1, (a, prev, m)
            base = [n for n in prev["nodes"] if n["released"]]
            assert m["nodes"][0] == base[-1], (a, "not stitched at the decision point")
            assert len([n for n in m["nodes"] if n["released"]]) > 1  # a hold sends nothing
        assert all(n["nodeId"] and ("@" in n["nodeId"] or n["nodeId"].startswith("n"))
                   for m in msgs for n in m["nodes"])
    r = w.report()
    assert r["collisions"] == 0, json.dumps(r["violations"])
    assert r["instants_checked"] > 50 and r["agv_steps"] > 0


@pytest.mark.mqtt
@pytest.mark.dds
@pytest.mark.slow
def test_broker_restart_vehicles_stop_at_their_base_end_and_the_fleet_resumes(vda_fleet,
                                                                              broker):
    w, orders = vda_fleet
    w.wait(lambda: all(orders.last(a) for a in IDS), WAIT_S, "an order for every vehicle")
    broker.stop()
    t_stop = time.time()
    orders.take()
    ends = {a: max(n["sequenceId"] for n in orders.last(a)["nodes"] if n["released"])
            for a in IDS}
    logs = {a: w.fleet.get(f"vda_vehicle_{a}").log for a in IDS}
    w.wait(lambda: all(_reached(logs[a]) and _reached(logs[a])[-1][1] == ends[a]
                       for a in IDS), 20.0, f"every vehicle at the end of its base {ends}")
    broker.start()
    t_back = time.time()
    gone = {a: [r for r in _reached(logs[a]) if r[2]] for a in IDS}
    for a in IDS:  # while disconnected: on within its base, not one node further
        assert all(seq <= ends[a] for _, seq, _ in gone[a]), (a, ends[a], gone[a])
    assert any(gone.values()), "no vehicle was driving when the broker went"
    print("base ends", ends, "reached while disconnected", gone)
    w.wait(lambda: (orders.take() or True) and all(
        any(when > t_back for when, _ in orders.by_serial[a]) for a in IDS),
        WAIT_S, "orders to every vehicle after the restart (the bridge reconnected)")
    w.wait(lambda: all(w.moved_since(a, t_back) for a in IDS), WAIT_S,
           "every vehicle to move again")
    assert t_back > t_stop
    r = w.report()
    assert r["collisions"] == 0, json.dumps(r["violations"])


@pytest.mark.mqtt
@pytest.mark.dds
@pytest.mark.slow
def test_a_killed_vehicle_is_an_obstacle_and_the_planner_reports_it(vda_fleet):
    w, _ = vda_fleet
    victim = IDS[-1]
    w.fleet.get(f"vda_vehicle_{victim}").popen.send_signal(signal.SIGKILL)
    t_kill = time.time()

    def reported():
        return any(victim in s["stale"] and f"agv_error {victim}" in s["message"]
                   for s in w.events["status"] if s["t"] > t_kill)

    w.wait(reported, WAIT_S, f"the planner to report {victim} as an obstacle")
    w.wait(lambda: any(d["name"].endswith("planner: planning") and d["level"] == 1
                       and victim in d["values"].get("stale_agvs", "")
                       for d in w.events["diagnostics"]), WAIT_S,
           "the planner's diagnostics to warn about it")
    w.wait(lambda: any(d["name"].endswith(f"vda5050_bridge: {victim}") and d["level"] == 2
                       and "CONNECTION_BROKEN" in d["message"]
                       for d in w.events["diagnostics"]), WAIT_S,
           "the bridge's diagnostics to say why")
    w.wait(lambda: any(s["t"] > t_kill + 1.0 for s in w.states[victim]), WAIT_S,
           "its state after the kill")
    st = [s for s in w.states[victim] if s["t"] > t_kill + 1.0]
    assert all(s["status"] == STATUS_ERROR for s in st)
    w.wait(lambda: any(w.moved_since(a, t_kill + 3.0) for a in IDS[:-1]), WAIT_S,
           "the others to go on")
    r = w.report()
    assert r["collisions"] == 0, json.dumps(r["violations"])


@pytest.mark.mqtt
@pytest.mark.dds
def test_wrong_credentials_are_refused_with_a_clear_error(vda_env, broker):
    cmd = ros_env.node_command("vda5050_bridge_node", "-r", "__node:=bad_bridge", "-p",
                               f"plant_file:={PAPER}", "-p",
                               f"broker_url:={broker.url('fleet')}")
    r = subprocess.run(cmd, env={**vda_env, "VDA5050_MQTT_PASSWORD": "not-the-password"},
                       capture_output=True, text=True, timeout=90)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "refused the login of 'fleet'" in r.stderr and "password" in r.stderr, r.stderr
