"""The VDA 5050 layer without a broker: schemas, topics, headers, validation, orders from
receding-horizon plans, the mock vehicle's behaviour and its §6.1.4 rejections, state parsing.

Messages are checked against the official schemas loaded here straight from
``shared/vda5050`` (or the package's verbatim copy) with jsonschema, not through the
package's own :func:`validate`; order sequences are checked by a checker written here from the
standard's rules (:func:`check_order_sequence`), sharing no code with the builder.
"""

from __future__ import annotations

import ast
import copy
import json
import math
import re
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import pytest
from jsonschema import Draft202012Validator

from agv_fleet_manager.vda5050 import (
    MockVehicle,
    NodeAction,
    OrderBuilder,
    Route,
    RouteNode,
    Vda5050ValidationError,
    parse_connection,
    parse_state,
    parse_topic,
    protocol_version,
    subscription,
    topic,
    validate,
)
from agv_fleet_manager.vda5050.endpoint import parse_broker_url
from agv_fleet_manager.vda5050.factsheet import parse_factsheet, plant_conflicts
from agv_fleet_manager.vda5050.protocol import (
    Headers,
    decode,
    encode,
    format_timestamp,
    parse_timestamp,
)
from agv_fleet_manager.vda5050.station_actions import (
    StationQueue,
    TaskStatusSpec,
    station_actions,
)

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_SCHEMAS = ROOT / "agv_fleet_manager/vda5050/schemas"
SHARED = ROOT.parent / "shared/vda5050"
VERSIONS = ("2.1", "3.0")
DIRS = {"2.1": "2.1.0", "3.0": "3.0.0"}
NOW = datetime(2024, 5, 1, 12, 0, 0, 123456, tzinfo=timezone.utc)
MFR, SN = "ACME", "agv-1"


def clock():
    return NOW


def official(version: str, subtopic: str) -> Draft202012Validator:
    """The official schema, read from shared/ when it is there (else the package's copy)."""
    base = SHARED if SHARED.is_dir() else PACKAGE_SCHEMAS
    folder = base / DIRS[version] / ("json_schemas" if base == SHARED else "")
    return Draft202012Validator(json.loads((folder / f"{subtopic}.schema").read_text()))


def schema_errors(message: dict, subtopic: str, version: str) -> list[str]:
    return [f"{list(e.absolute_path)}: {e.message}"
            for e in official(version, subtopic).iter_errors(message)]


def line(n: int, spacing: float = 2.0, map_id: str = "plant", prefix: str = "n") -> Route:
    """n nodes on the x axis, ``spacing`` m apart."""
    return Route.from_points(map_id, [(f"{prefix}{i}", i * spacing, 0.0) for i in range(n)])


def builder(version: str, **kw) -> OrderBuilder:
    return OrderBuilder(version, MFR, SN, order_id_prefix="o", clock=clock, **kw)


def vehicle(version: str, **kw) -> MockVehicle:
    kw.setdefault("map_id", "plant")
    return MockVehicle(version, MFR, SN, clock=clock, **kw)


def run(v: MockVehicle, seconds: float, dt: float = 0.05) -> None:
    for _ in range(int(round(seconds / dt))):
        v.step(dt)


# --- the schemas -------------------------------------------------------------------------


@pytest.mark.skipif(not SHARED.is_dir(), reason="shared/vda5050 is not beside the checkout")
def test_the_packaged_schemas_are_the_official_ones_verbatim():
    for d in DIRS.values():
        ours = sorted(p.name for p in (PACKAGE_SCHEMAS / d).iterdir())
        theirs = sorted(p.name for p in (SHARED / d / "json_schemas").iterdir())
        assert ours == sorted([*theirs, "LICENSE.txt"])
        for name in theirs:
            assert (PACKAGE_SCHEMAS / d / name).read_bytes() == \
                (SHARED / d / "json_schemas" / name).read_bytes(), name
        assert (PACKAGE_SCHEMAS / d / "LICENSE.txt").read_bytes() == \
            (SHARED / d / "LICENSE.txt").read_bytes()
    source = (PACKAGE_SCHEMAS / "SOURCE.md").read_text()
    assert "64788b698024e9d61fafdb0e419c5bae151b9879" in source
    assert "0b2ae43154bcd1ab2be4e2445df8b406dcad77b2" in source


@pytest.mark.parametrize("version", VERSIONS)
def test_every_topic_of_a_version_has_a_valid_schema(version):
    v = protocol_version(version)
    for name in v.topics:
        s = json.loads((PACKAGE_SCHEMAS / v.schema_dir / f"{name}.schema").read_text())
        Draft202012Validator.check_schema(s)
        assert s["subtopic"] == f"/{name}"


def test_versions_by_name():
    assert protocol_version("2.1").version == "2.1.0"
    assert protocol_version("3.0.0").major_tag == "v3"
    with pytest.raises(ValueError, match=r"unknown VDA 5050 version '2\.0'; known: 2\.1, 3\.0"):
        protocol_version("2.0")
    with pytest.raises(TypeError):
        protocol_version(3.0)


# --- topics and headers -------------------------------------------------------------------


def test_topic_layout_is_the_standards_example_in_each_version():
    # §6.3 (2.1): "uagv/v2/KIT/0001/order"; §4.2 (3.0): "vda5050/v3/KIT/0001/order"
    assert topic("2.1", "KIT", "0001", "order") == "uagv/v2/KIT/0001/order"
    assert topic("3.0", "KIT", "0001", "order") == "vda5050/v3/KIT/0001/order"
    assert topic("3.0", "KIT", "0001", "state", interface="plant7") == "plant7/v3/KIT/0001/state"
    assert subscription("2.1", "state") == "uagv/v2/+/+/state"
    assert subscription("3.0", "connection", manufacturer="KIT") == "vda5050/v3/KIT/+/connection"


def test_zone_set_and_responses_are_topics_of_3_0_only():
    assert topic("3.0", "KIT", "1", "zoneSet").endswith("/zoneSet")
    assert topic("3.0", "KIT", "1", "responses").endswith("/responses")
    for name in ("zoneSet", "responses"):
        with pytest.raises(ValueError, match=f"VDA 5050 2.1 has no topic '{name}'"):
            topic("2.1", "KIT", "1", name)


@pytest.mark.parametrize("manufacturer,serial,bad", [
    ("A/B", "1", "manufacturer"), ("A+", "1", "manufacturer"), ("#", "1", "manufacturer"),
    ("$SYS", "1", "manufacturer"), ("KIT", "a/1", "serialNumber"),
    ("KIT", "agv 1", "serialNumber"), ("KIT", "", "serialNumber")])
def test_topic_levels_with_forbidden_characters_are_refused(manufacturer, serial, bad):
    with pytest.raises(ValueError, match=bad):
        topic("3.0", manufacturer, serial, "order")


def test_parse_topic():
    parts = parse_topic("uagv/v2/KIT/0001/state", "2.1")
    assert (parts.interface, parts.major_tag, parts.manufacturer, parts.serial_number,
            parts.subtopic) == ("uagv", "v2", "KIT", "0001", "state")
    with pytest.raises(ValueError, match="is for v2, not VDA 5050 3.0"):
        parse_topic("uagv/v2/KIT/0001/state", "3.0")
    with pytest.raises(ValueError, match="five non-empty levels"):
        parse_topic("uagv/v2/KIT/state")


@pytest.mark.parametrize("version", VERSIONS)
def test_header_ids_count_per_topic(version):
    h = Headers(version, MFR, SN, clock)
    assert [h.next("order")["headerId"] for _ in range(3)] == [0, 1, 2]
    assert h.next("instantActions")["headerId"] == 0
    assert h.next("order")["headerId"] == 3
    head = h.next("state")
    assert head["version"] == protocol_version(version).version
    assert (head["manufacturer"], head["serialNumber"]) == (MFR, SN)
    with pytest.raises(ValueError, match="has no topic"):
        h.next("orders")


def test_timestamps_have_each_versions_form():
    # 2.1 §6.4: "2017-04-15T11:40:03.12Z"; 3.0 §7.2: "2017-04-15T11:40:03.123Z"
    assert format_timestamp(NOW, "2.1") == "2024-05-01T12:00:00.12Z"
    assert format_timestamp(NOW, "3.0") == "2024-05-01T12:00:00.123Z"
    assert parse_timestamp("2017-04-15T11:40:03.12Z") == datetime(
        2017, 4, 15, 11, 40, 3, 120000, tzinfo=timezone.utc)
    assert parse_timestamp("2017-04-15T13:40:03+02:00").hour == 13
    for bad in ("2017-04-15T11:40:03", "yesterday", "2017-04-15 11:40:03Z"):
        with pytest.raises(ValueError, match="ISO 8601"):
            parse_timestamp(bad)
    with pytest.raises(ValueError, match="no time zone"):
        format_timestamp(datetime(2024, 1, 1), "3.0")


# --- validation ---------------------------------------------------------------------------


def sample_order(version: str) -> dict:
    """A valid order: 3 nodes, the first two released, a pick on the second."""
    nodes = (RouteNode("a", 0, 0, "plant"),
             RouteNode("b", 2, 0, "plant", actions=(NodeAction(
                 "pick", parameters=(("stationType", "floor"), ("loadType", "EPAL"))),)),
             RouteNode("c", 4, 0, "plant"))
    return builder(version).start(Route(nodes), release_to=1)


def refused(message, subtopic, version) -> Vda5050ValidationError:
    with pytest.raises(Vda5050ValidationError) as e:
        validate(message, subtopic, version)
    return e.value


BREAKAGES = {
    "missing released": (lambda m: m["nodes"][1].pop("released"), "nodes[1].released",
                         "required"),
    "sequenceId a string": (lambda m: m["nodes"][0].update(sequenceId="0"),
                            "nodes[0].sequenceId", "type"),
    "bad blocking type": (lambda m: m["nodes"][1]["actions"][0].update(blockingType="FIRM"),
                          "nodes[1].actions[0].blockingType", "not one of"),
    "timestamp without zone": (lambda m: m.update(timestamp="2024-05-01T12:00:00"),
                               "timestamp", "ISO 8601"),
    "other major version": (lambda m: m.update(version="1.1.0"), "version",
                            "another major version"),
    "headerId negative": (lambda m: m.update(headerId=-1), "headerId", "uint32"),
    "no nodes": (lambda m: (m.update(nodes=[]), m.update(edges=[])), "nodes", "at least one"),
    "edge missing": (lambda m: m["edges"].pop(), "edges", "1 edges for 3 nodes"),
    "edge sequenceId": (lambda m: m["edges"][0].update(sequenceId=3), "edges[0].sequenceId",
                        "expected 1"),
    "node sequence gap": (lambda m: m["nodes"][2].update(sequenceId=6), "nodes[2].sequenceId",
                          "expected 4"),
    "new order not at 0": (lambda m: [n.update(sequenceId=n["sequenceId"] + 2)
                                      for n in m["nodes"]] and [
        e.update(sequenceId=e["sequenceId"] + 2) for e in m["edges"]],
        "nodes[0].sequenceId", "starts at sequenceId 0"),
    "first node unreleased": (lambda m: [x.update(released=False)
                                         for x in m["nodes"] + m["edges"]],
                              "nodes[0].released", "always released"),
    "released after horizon": (lambda m: m["nodes"][2].update(released=True),
                               "nodes[2].released", "after edges[1]"),
    "edge to a horizon node": (lambda m: m["edges"][1].update(released=True),
                               "edges[1].released", "only if both its nodes"),
    "duplicate actionId": (lambda m: m["nodes"][0]["actions"].append(
        dict(m["nodes"][1]["actions"][0])), "nodes[1].actions[0].actionId", "used twice"),
    "NaN position": (lambda m: m["nodes"][0]["nodePosition"].update(x=float("nan")),
                     "nodes[0].nodePosition.x", "not a finite number"),
}


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name", sorted(BREAKAGES))
def test_a_broken_order_is_refused_naming_the_field(version, name):
    message = sample_order(version)
    assert validate(message, "order", version) is None
    breaks, field, words = BREAKAGES[name]
    breaks(message)
    err = refused(message, "order", version)
    assert err.field == field, str(err)
    assert words in err.reason
    assert f"VDA 5050 {version} order message refused: {field}" in str(err)


def test_2_1_edges_name_their_nodes():
    message = sample_order("2.1")
    message["edges"][0]["endNodeId"] = "c"
    err = refused(message, "order", "2.1")
    assert (err.field, err.reason) == ("edges[0].endNodeId", "'c' is not the nodeId of the "
                                       "node it joins ('b')")


def test_the_versions_field_names_differ_and_each_schema_sees_it():
    o21, o30 = sample_order("2.1"), sample_order("3.0")
    assert "startNodeId" in o21["edges"][0] and "startNodeId" not in o30["edges"][0]
    # a 3.0 order read as 2.1 lacks the edge's node ids (required in 2.1)
    assert re.fullmatch(r"edges\[\d\]\.startNodeId",
                        refused({**o30, "version": "2.1.0"}, "order", "2.1").field)
    b21, b30 = builder("2.1", allowed_deviation_m=0.5), builder("3.0", allowed_deviation_m=0.5)
    m21, m30 = b21.start(line(3), 2, max_speed_mps=0.4), b30.start(line(3), 2, max_speed_mps=0.4)
    assert m21["edges"][0]["maxSpeed"] == 0.4 and "maximumSpeed" not in m21["edges"][0]
    assert m30["edges"][0]["maximumSpeed"] == 0.4 and "maxSpeed" not in m30["edges"][0]
    assert m21["nodes"][0]["nodePosition"]["allowedDeviationXY"] == 0.5
    assert m30["nodes"][0]["nodePosition"]["allowedDeviationXY"] == {"a": 0.5, "b": 0.5,
                                                                     "theta": 0.0}
    # the 2.1 radius is not 3.0's ellipse
    err = refused({**m21, "version": "3.0.0"}, "order", "3.0")
    assert re.fullmatch(r"nodes\[\d\]\.nodePosition\.allowedDeviationXY", err.field)
    # a 2.1 state lacks 3.0's instantActionStates and powerSupply
    state21 = vehicle("2.1").state_message()
    assert refused({**state21, "version": "3.0.0"}, "state", "3.0").field in (
        "instantActionStates", "powerSupply", "mobileRobotPosition")


def test_decode_refuses_what_is_not_json():
    message = sample_order("3.0")
    assert decode(encode(message), "order", "3.0") == message
    for payload in (b"\xff\xfe", b"{not json", b'{"x": NaN}', b"[1, 2]"):
        with pytest.raises(Vda5050ValidationError, match="refused"):
            decode(payload, "order", "3.0")
    with pytest.raises(ValueError):
        encode({"x": float("inf")})
    with pytest.raises(ValueError, match="has no topic 'orders'"):
        validate(message, "orders", "3.0")


# --- orders from plans --------------------------------------------------------------------


def test_the_standards_figures_order_and_update():
    """3.0 Figures 4 and 5 (2.1 Figures 5 and 6): f d g released, b h horizon; then the
    update g b h released, i horizon, g resent as it was."""
    pos = {c: (i * 2.0, 0.0) for i, c in enumerate("fdgbhi")}

    def r(names, edges):
        return Route(tuple(RouteNode(c, *pos[c], "plant") for c in names), edges)

    for version in VERSIONS:
        b = builder(version)
        m0 = b.start(r("fdgbh", ("e1", "e3", "e8", "e9")), release_to=2)
        assert [(n["nodeId"], n["sequenceId"], n["released"]) for n in m0["nodes"]] == [
            ("f", 0, True), ("d", 2, True), ("g", 4, True), ("b", 6, False), ("h", 8, False)]
        assert [(e["edgeId"], e["sequenceId"], e["released"]) for e in m0["edges"]] == [
            ("e1", 1, True), ("e3", 3, True), ("e8", 5, False), ("e9", 7, False)]
        m1 = b.reroute(r("gbhi", ("e8", "e9", "e10")), release_to=2)
        assert (m1["orderId"], m1["orderUpdateId"]) == (m0["orderId"], 1)
        assert [(n["nodeId"], n["sequenceId"], n["released"]) for n in m1["nodes"]] == [
            ("g", 4, True), ("b", 6, True), ("h", 8, True), ("i", 10, False)]
        assert [(e["edgeId"], e["sequenceId"], e["released"]) for e in m1["edges"]] == [
            ("e8", 5, True), ("e9", 7, True), ("e10", 9, False)]
        assert m1["nodes"][0] == m0["nodes"][2]
        assert not schema_errors(m0, "order", version) and not schema_errors(m1, "order",
                                                                               version)


def check_order_sequence(messages: list[dict], speed_field: str) -> None:
    """The standard's rules for one order and its updates, message by message (written from
    §6.1.1/§6.1.2 of 3.0, independently of the builder)."""
    prev = None
    for k, m in enumerate(messages):
        assert m["orderId"] == messages[0]["orderId"]
        assert m["orderUpdateId"] == k
        assert m["headerId"] == messages[0]["headerId"] + k
        items = [x for pair in zip(m["nodes"], m["edges"] + [None]) for x in pair if x]
        seqs = [x["sequenceId"] for x in items]
        assert seqs == list(range(seqs[0], seqs[0] + len(items)))
        assert all(n["sequenceId"] % 2 == 0 for n in m["nodes"])
        assert all(e["sequenceId"] % 2 == 1 for e in m["edges"])
        flags = [x["released"] for x in items]
        assert flags[0] and flags == sorted(flags, reverse=True)  # base, then horizon
        for i, e in enumerate(m["edges"]):
            if e["released"]:
                assert m["nodes"][i]["released"] and m["nodes"][i + 1]["released"]
        if prev is None:
            assert m["nodes"][0]["sequenceId"] == 0
        else:
            last_base = [n for n in prev["nodes"] if n["released"]][-1]
            assert m["nodes"][0] == last_base  # stitched, resent unchanged
            # the rest of the old base is not resent
            assert all(n["sequenceId"] > last_base["sequenceId"] for n in m["nodes"][1:])
        for e in m["edges"]:
            if not e["released"]:
                assert speed_field not in e  # limits come with the release
        prev = m


@pytest.mark.parametrize("version", VERSIONS)
def test_a_recorded_receding_horizon_exchange_message_by_message(version):
    """Six planning cycles for one vehicle on a 9-node route (2 m apart, 1 m/s): release,
    release, hold, a slowed release, a detour from the decision point, the rest. Each message
    goes to the mock vehicle, which then drives for 10 s; its state is recorded with it."""
    v = protocol_version(version)
    b, veh = builder(version), vehicle(version, speed_mps=1.0)
    route = line(9)
    detour = Route((route.nodes[5], RouteNode("d1", 12.0, 2.0, "plant"),
                    RouteNode("d2", 14.0, 2.0, "plant"), RouteNode("n8", 16.0, 0.0, "plant")))
    cycles = [lambda: b.start(route, 1), lambda: b.release(3), lambda: b.release(3),
              lambda: b.release(5, max_speed_mps=0.5), lambda: b.reroute(detour, 1),
              lambda: b.release(8)]
    exchange = []
    for make in cycles:
        m = make()
        if m is not None:
            assert veh.receive("order", m).accepted
        run(veh, 10.0)
        exchange.append((m, veh.state_message()))
    orders = [m for m, _ in exchange if m is not None]
    assert len(orders) == 5 and exchange[2][0] is None  # the hold sent nothing
    check_order_sequence(orders, v.edge_max_speed)
    for m in orders:
        assert not schema_errors(m, "order", version)
    assert [e[v.edge_max_speed] for e in orders[2]["edges"] if e["released"]] == [0.5, 0.5]
    assert [n["nodeId"] for n in orders[3]["nodes"]] == ["n5", "d1", "d2", "n8"]
    # cycle by cycle the vehicle stands at the end of the base it has, not beyond
    last = None
    for m, s in exchange:
        assert not schema_errors(s, "state", version) and s["errors"] == []
        last = m or last
        end = [n for n in last["nodes"] if n["released"]][-1]
        assert (s["lastNodeId"], s["lastNodeSequenceId"]) == (end["nodeId"],
                                                              end["sequenceId"])
        assert (s[v.position_field]["x"], s[v.position_field]["y"]) == (
            end["nodePosition"]["x"], end["nodePosition"]["y"])
        assert s["driving"] is False
        assert [n["sequenceId"] for n in s["nodeStates"]] == [
            n["sequenceId"] for n in last["nodes"] if not n["released"]]  # the horizon
    assert [(s["lastNodeId"], s["lastNodeSequenceId"]) for _, s in exchange] == [
        ("n1", 2), ("n3", 6), ("n3", 6), ("n5", 10), ("d1", 12), ("n8", 16)]
    assert exchange[-1][1]["nodeStates"] == [] and exchange[-1][1]["edgeStates"] == []


@pytest.mark.parametrize("version", VERSIONS)
def test_the_slowed_edges_are_driven_at_their_limit(version):
    b, veh = builder(version), vehicle(version, speed_mps=1.0)
    veh.receive("order", b.start(line(3), 2, max_speed_mps={1: 0.25}))
    run(veh, 2.0)  # the first edge at 1 m/s
    assert math.isclose(veh.x, 2.0, abs_tol=1e-9)
    run(veh, 2.0)  # the second at 0.25 m/s
    assert math.isclose(veh.x, 2.5, abs_tol=1e-9)


def test_the_builder_refuses_what_the_standard_forbids_and_changes_nothing():
    b = builder("3.0")
    with pytest.raises(ValueError, match="no order yet"):
        b.release(1)
    m0 = b.start(line(5), 2)
    with pytest.raises(ValueError, match="cannot be taken back"):
        b.release(1)
    with pytest.raises(ValueError, match="past the route's last node 4"):
        b.release(7)
    with pytest.raises(ValueError, match="only the edges released now"):
        b.release(3, max_speed_mps={0: 0.3})
    with pytest.raises(ValueError, match="positive speed"):
        b.release(3, max_speed_mps=-1.0)
    with pytest.raises(ValueError, match="starts at 'n0' but the vehicle's base ends at 'n2'"):
        b.reroute(line(3), 1)
    m1 = b.release(3)  # the failures above left no trace
    assert (m1["orderUpdateId"], m1["headerId"], m1["nodes"][0]) == (1, 1, m0["nodes"][2])
    assert b.resend()["orderUpdateId"] == 1 and b.resend()["headerId"] == 3
    cancel = b.cancel()
    assert cancel["actions"][0]["actionType"] == "cancelOrder"
    assert cancel["actions"][0]["actionParameters"] == [{"key": "orderId", "value": "o-1"}]
    with pytest.raises(ValueError, match="was cancelled"):
        b.release(4)
    assert b.start(line(2), 1)["orderId"] == "o-2"
    with pytest.raises(ValueError, match="'SINGLE' is VDA 5050 3.0 only"):
        builder("2.1").start(Route((RouteNode("a", 0, 0, "m", actions=(
            NodeAction("pick", "SINGLE"),)),)), 0)


# --- the mock vehicle ---------------------------------------------------------------------


def order(version, order_id, update_id, nodes, released, header_id=0, actions=None,
          deviation=None):
    """An order written out by hand: nodes as (id, x, y[, map]), the first ``released`` of
    them in the base."""
    v = protocol_version(version)
    ns, es = [], []
    for i, (nid, x, y, *m) in enumerate(nodes):
        pos = {"x": x, "y": y, "mapId": m[0] if m else "plant"}
        if deviation is not None:
            pos["allowedDeviationXY"] = (deviation if version == "2.1" else
                                         {"a": deviation, "b": deviation, "theta": 0.0})
        ns.append({"nodeId": nid, "sequenceId": 2 * i, "released": i < released,
                   "nodePosition": pos, "actions": (actions or {}).get(nid, [])})
    for i in range(len(ns) - 1):
        e = {"edgeId": f"{ns[i]['nodeId']}-{ns[i + 1]['nodeId']}", "sequenceId": 2 * i + 1,
             "released": i + 1 < released, "actions": []}
        if v.edge_has_node_ids:
            e.update(startNodeId=ns[i]["nodeId"], endNodeId=ns[i + 1]["nodeId"])
        es.append(e)
    return {"headerId": header_id, "timestamp": format_timestamp(NOW, version),
            "version": v.version, "manufacturer": MFR, "serialNumber": SN,
            "orderId": order_id, "orderUpdateId": update_id, "nodes": ns, "edges": es}


def shifted(message: dict, by: int) -> dict:
    """``message`` with every sequenceId moved up by ``by`` (for an update)."""
    m = copy.deepcopy(message)
    for x in m["nodes"] + m["edges"]:
        x["sequenceId"] += by
    return m


def an_update(version, order_id, update_id, nodes, released, start_seq):
    return shifted(order(version, order_id, update_id, nodes, released), start_seq)


def snapshot(v: MockVehicle) -> dict:
    """What a refused order must leave as it was."""
    s = v.state_message()
    return {k: s[k] for k in ("orderId", "orderUpdateId", "lastNodeId", "lastNodeSequenceId",
                              "nodeStates", "edgeStates", "actionStates")}


#: §6.1.4 (3.0) and §6.6.4 (2.1): the names each version reports, typed from the text
EXPECTED = {
    "malformed": ("VALIDATION_FAILURE", "validationError"),
    "malformed graph": ("VALIDATION_FAILURE", "validationError"),
    "for another vehicle": ("VALIDATION_FAILURE", "validationError"),
    "lower orderUpdateId": ("OUTDATED_ORDER_UPDATE", "orderUpdateError"),
    "same orderUpdateId, other content": ("SAME_ORDER_UPDATE_ID", None),
    "other order active": ("OTHER_ORDER_ACTIVE", "orderUpdateError"),
    "start node out of range": ("START_NODE_OUT_OF_RANGE", "noRouteError"),
    "update not at the decision point": ("VALIDATION_FAILURE", "orderUpdateError"),
    "update after cancelOrder": ("ORDER_UPDATE_FOLLOWING_CANCEL", "orderUpdateError"),
    "action it cannot perform": ("INVALID_ORDER_ACTION", "orderError"),
    "unknown map": ("UNKNOWN_MAP_ID", "orderError"),
    "not in an automatic mode": ("MOBILE_ROBOT_NOT_AVAILABLE", "orderError"),
    "new order not at orderUpdateId 0": ("VALIDATION_FAILURE", None),
}
NODES = [("a", 0.0, 0.0), ("b", 2.0, 0.0), ("c", 4.0, 0.0), ("d", 6.0, 0.0)]


def scenario(case: str, version: str) -> tuple[MockVehicle, dict]:
    """A vehicle in the situation of ``case`` and the order it must refuse."""
    veh = vehicle(version)
    active = order(version, "o1", 0, NODES, released=2)
    if case in ("malformed", "malformed graph", "for another vehicle", "start node out of range",
                "action it cannot perform", "unknown map", "not in an automatic mode",
                "new order not at orderUpdateId 0"):
        bad = order(version, "o2", 0, NODES, released=2)
        if case == "malformed":
            del bad["nodes"]
        elif case == "malformed graph":
            bad["edges"].pop()
        elif case == "for another vehicle":
            bad["serialNumber"] = "agv-2"
        elif case == "start node out of range":
            bad = order(version, "o2", 0, [("z", 0.5, 0.0), *NODES[1:]], released=2)
        elif case == "action it cannot perform":
            bad["nodes"][1]["actions"] = [{"actionId": "lift-1", "actionType": "liftFork",
                                           "blockingType": "HARD"}]
        elif case == "unknown map":
            bad = order(version, "o2", 0, [*NODES[:2], ("c", 4.0, 0.0, "hall9")], released=2)
        elif case == "not in an automatic mode":
            veh.set_operating_mode("MANUAL")
        elif case == "new order not at orderUpdateId 0":
            bad = order(version, "o2", 3, NODES, released=2)
        return veh, bad
    assert veh.receive("order", active).accepted
    if case == "lower orderUpdateId":
        up1 = an_update(version, "o1", 1, NODES[1:], 2, start_seq=2)
        up2 = an_update(version, "o1", 2, NODES[2:], 2, start_seq=4)
        assert veh.receive("order", up1).accepted and veh.receive("order", up2).accepted
        return veh, an_update(version, "o1", 1, NODES[1:], 3, start_seq=2)
    if case == "same orderUpdateId, other content":
        other = copy.deepcopy(active)
        other["nodes"][3]["nodePosition"]["y"] = 1.0  # a changed horizon
        return veh, other
    if case == "other order active":
        return veh, order(version, "o2", 0, NODES, released=2)
    if case == "update not at the decision point":  # the base ends at b (2), not at c (4)
        return veh, an_update(version, "o1", 1, NODES[2:], 2, start_seq=4)
    if case == "update after cancelOrder":
        assert veh.receive("instantActions", cancel_message(version)).accepted
        assert veh.cancelled and veh.idle
        return veh, an_update(version, "o1", 1, NODES[1:], 3, start_seq=2)
    raise AssertionError(case)


def expected_type(case: str, version: str) -> str | None:
    return EXPECTED[case][0 if version == "3.0" else 1]


def cancel_message(version: str) -> dict:
    h = Headers(version, MFR, SN, clock)
    return {**h.next("instantActions"), "actions": [
        {"actionId": "c1", "actionType": "cancelOrder", "blockingType": "NONE"}]}


@pytest.mark.parametrize("case,version", [
    (c, v) for c in sorted(EXPECTED) for v in VERSIONS
    if not (c == "new order not at orderUpdateId 0" and v == "2.1")])
def test_the_vehicle_rejects_orders_per_6_1_4(case, version):
    veh, bad = scenario(case, version)
    before = snapshot(veh)
    outcome = veh.receive("order", bad)
    expected = expected_type(case, version)
    assert not outcome.accepted
    assert snapshot(veh) == before  # never half-applied
    state = veh.state_message()
    assert not schema_errors(state, "state", version)
    if expected is None:  # 2.1 ignores a duplicate orderUpdateId whatever its content
        assert outcome.ignored and state["errors"] == []
        return
    assert outcome.error_type == expected
    errors = [e for e in state["errors"] if e["errorType"] == expected]
    assert len(errors) == 1 and errors[0]["errorLevel"] == "WARNING"
    refs = {r["referenceKey"]: r["referenceValue"] for r in errors[0]["errorReferences"]}
    if "orderId" in bad:
        assert refs["orderId"] == bad["orderId"]
    assert errors[0]["errorDescription"]
    # the error stays until an order is accepted, then it goes
    run(veh, 1.0)
    assert expected in [e["errorType"] for e in veh.state_message()["errors"]]
    veh.set_operating_mode("AUTOMATIC")
    if not veh.idle:
        veh.receive("instantActions", cancel_message(version))
    fresh = order(version, "o9", 0, [("here", veh.x, veh.y), ("q", 9.0, 9.0)], released=2)
    assert veh.receive("order", fresh).accepted
    assert expected not in [e["errorType"] for e in veh.state_message()["errors"]]


def test_2_1_takes_a_new_order_at_any_order_update_id():
    veh, bad = scenario("new order not at orderUpdateId 0", "2.1")
    assert veh.receive("order", bad).accepted and veh.order_update_id == 3


@pytest.mark.parametrize("version", VERSIONS)
def test_a_resent_order_is_ignored_silently(version):
    veh = vehicle(version)
    active = order(version, "o1", 0, NODES, released=2)
    assert veh.receive("order", active).accepted
    again = {**copy.deepcopy(active), "headerId": 7, "timestamp": "2024-05-01T12:00:01.00Z"}
    outcome = veh.receive("order", again)
    assert outcome.ignored and not outcome.accepted
    assert veh.state_message()["errors"] == []


@pytest.mark.parametrize("version", VERSIONS)
def test_a_lower_update_leaves_the_vehicle_driving_its_order(version):
    veh, bad = scenario("lower orderUpdateId", version)
    veh.receive("order", bad)
    run(veh, 10.0)
    assert (veh.last_node_id, veh.last_node_sequence_id) == ("d", 6)


@pytest.mark.parametrize("version", VERSIONS)
def test_the_start_node_may_be_anywhere_in_its_deviation_range(version):
    veh = vehicle(version, x_m=0.5, y_m=0.3)
    near = order(version, "o1", 0, NODES, released=2, deviation=0.7)
    assert veh.receive("order", near).accepted
    veh2 = vehicle(version, x_m=0.5, y_m=0.6)
    assert veh2.receive("order", near).error_type == expected_type("start node out of range",
                                                                    version)


def test_3_0_deviation_is_an_ellipse():
    veh = vehicle("3.0", x_m=1.5, y_m=0.0)
    o = order("3.0", "o1", 0, NODES, released=2)
    o["nodes"][0]["nodePosition"]["allowedDeviationXY"] = {"a": 2.0, "b": 0.2, "theta": 0.0}
    assert veh.receive("order", o).accepted  # 1.5 m along the long axis
    veh = vehicle("3.0", x_m=0.0, y_m=1.5)
    assert veh.receive("order", o).error_type == "START_NODE_OUT_OF_RANGE"  # across it
    o["nodes"][0]["nodePosition"]["allowedDeviationXY"]["theta"] = math.pi / 2
    assert veh.receive("order", o).accepted  # the ellipse turned onto the vehicle


@pytest.mark.parametrize("version", VERSIONS)
def test_cancel_order_with_no_order_fails_and_says_so(version):
    veh = vehicle(version)
    cancel = builder(version)
    cancel.start(line(2), 1)
    message = cancel.cancel()
    veh.receive("instantActions", message)
    state = veh.state_message()
    states = state["instantActionStates"] if version == "3.0" else state["actionStates"]
    assert [(a["actionType"], a["actionStatus"]) for a in states] == [("cancelOrder", "FAILED")]
    err = state["errors"][0]
    assert err["errorType"] == ("NO_ORDER_TO_CANCEL" if version == "3.0" else "noOrderToCancel")
    assert {"referenceKey": "actionId", "referenceValue": message["actions"][0]["actionId"]} \
        in err["errorReferences"]


def test_3_0_cancel_order_names_the_order_it_cancels():
    veh = vehicle("3.0")
    assert veh.receive("order", order("3.0", "o1", 0, NODES, released=2)).accepted
    h = Headers("3.0", MFR, SN, clock)

    def cancel(order_id):
        return {**h.next("instantActions"), "actions": [{
            "actionId": f"c-{order_id}", "actionType": "cancelOrder", "blockingType": "NONE",
            "actionParameters": [{"key": "orderId", "value": order_id}]}]}

    veh.receive("instantActions", cancel("o0"))  # not the active order: refused
    assert veh.error_types() == ("NO_ORDER_TO_CANCEL",) and not veh.idle
    veh.receive("instantActions", cancel("o1"))
    assert veh.idle and veh.cancelled
    states = {a["actionId"]: a["actionStatus"]
              for a in veh.state_message()["instantActionStates"]}
    assert states == {"c-o0": "FAILED", "c-o1": "FINISHED"}


def test_an_instant_action_it_cannot_do_fails():
    for version, error in (("3.0", ["INVALID_INSTANT_ACTION"]), ("2.1", [])):
        veh = vehicle(version)
        h = Headers(version, MFR, SN, clock)
        veh.receive("instantActions", {**h.next("instantActions"), "actions": [
            {"actionId": "x1", "actionType": "startCharging", "blockingType": "NONE"}]})
        state = veh.state_message()
        states = state["instantActionStates"] if version == "3.0" else state["actionStates"]
        assert states[0]["actionStatus"] == "FAILED"
        assert [e["errorType"] for e in state["errors"]] == error


@pytest.mark.parametrize("version", VERSIONS)
def test_it_drives_the_base_at_its_speed_and_stops_at_its_end(version):
    veh = vehicle(version, speed_mps=0.8)
    assert veh.receive("order", order(version, "o1", 0, NODES, released=2)).accepted
    s = veh.state_message()
    assert (s["lastNodeId"], s["lastNodeSequenceId"]) == ("a", 0)  # the first node: reached
    assert [n["nodeId"] for n in s["nodeStates"]] == ["b", "c", "d"]
    run(veh, 1.0)
    assert math.isclose(veh.x, 0.8, abs_tol=1e-9) and veh.driving
    run(veh, 5.0)
    s = veh.state_message()
    assert (veh.x, veh.y, s["driving"], s["lastNodeId"], s["lastNodeSequenceId"]) == (
        2.0, 0.0, False, "b", 2)
    assert [(n["nodeId"], n["released"]) for n in s["nodeStates"]] == [("c", False),
                                                                        ("d", False)]
    assert [(e["sequenceId"], e["released"]) for e in s["edgeStates"]] == [(3, False),
                                                                            (5, False)]
    assert veh.receive("order", an_update(version, "o1", 1, NODES[1:], 3, 2)).accepted
    run(veh, 1.0)
    assert veh.driving and math.isclose(veh.x, 2.8, abs_tol=1e-9)


@pytest.mark.parametrize("version", VERSIONS)
def test_pick_and_drop_take_their_time_and_hold_the_vehicle(version):
    veh = vehicle(version, speed_mps=1.0, action_duration_s=1.0)
    pick = {"actionId": "p1", "actionType": "pick", "blockingType": "HARD",
            "actionParameters": [{"key": "stationType", "value": "floor"},
                                 {"key": "loadType", "value": "EPAL"}]}
    drop = {"actionId": "d1", "actionType": "drop", "blockingType": "HARD"}
    o = order(version, "o1", 0, NODES[:3], released=3, actions={"b": [pick], "c": [drop]})
    assert veh.receive("order", o).accepted

    def statuses():
        return {a["actionId"]: a["actionStatus"] for a in veh.state_message()["actionStates"]}

    assert statuses() == {"p1": "WAITING", "d1": "WAITING"}
    run(veh, 2.5)  # at b after 2 s, picking since
    assert (veh.x, statuses()["p1"], veh.driving) == (2.0, "RUNNING", False)
    run(veh, 1.0)
    assert statuses()["p1"] == "FINISHED" and math.isclose(veh.x, 2.5, abs_tol=1e-9)
    assert veh.state_message()["loads"] == [{"loadType": "EPAL"}]
    run(veh, 3.0)
    assert statuses() == {"p1": "FINISHED", "d1": "FINISHED"} and veh.x == 4.0
    assert veh.state_message()["loads"] == [] and veh.idle


@pytest.mark.parametrize("version", VERSIONS)
def test_pause_stops_it_and_resume_goes_on(version):
    veh = vehicle(version)
    b = builder(version)
    veh.receive("order", b.start(line(4), 3))
    run(veh, 1.0)
    veh.receive("instantActions", b.pause())
    x = veh.x
    run(veh, 2.0)
    s = veh.state_message()
    assert (veh.x, s["paused"], s["driving"]) == (x, True, False)
    veh.receive("instantActions", b.resume())
    run(veh, 1.0)
    assert math.isclose(veh.x, x + 1.0, abs_tol=1e-9) and not veh.paused
    states = veh.state_message()["instantActionStates" if version == "3.0" else "actionStates"]
    assert [(a["actionType"], a["actionStatus"]) for a in states] == [
        ("startPause", "FINISHED"), ("stopPause", "FINISHED")]


@pytest.mark.parametrize("version", VERSIONS)
def test_cancel_order_stops_it_and_a_new_order_from_where_it_stands_is_taken(version):
    veh = vehicle(version, action_duration_s=1.0)
    pick = {"actionId": "p1", "actionType": "pick", "blockingType": "HARD"}
    veh.receive("order", order(version, "o1", 0, NODES, released=4, actions={"c": [pick]}))
    run(veh, 1.25)
    veh.receive("instantActions", cancel_message(version))
    s = veh.state_message()
    assert (s["nodeStates"], s["edgeStates"], s["driving"]) == ([], [], False)
    assert (s["orderId"], s["orderUpdateId"], s["lastNodeId"]) == ("o1", 0, "a")
    assert {a["actionId"]: a["actionStatus"] for a in s["actionStates"]}["p1"] == "FAILED"
    x = veh.x
    run(veh, 1.0)
    assert veh.x == x and veh.idle
    # §6.1.3.1: a new order whose first node is a temporary one where it stands
    fresh = order(version, "o2", 0, [("tmp", x, 0.0), ("d", 6.0, 0.0)], released=2)
    assert veh.receive("order", fresh).accepted
    run(veh, 10.0)
    assert (veh.x, veh.last_node_id) == (6.0, "d")


# --- state and connection parsing ---------------------------------------------------------


@pytest.mark.parametrize("version", VERSIONS)
def test_parse_state_of_the_mock(version):
    veh = vehicle(version, speed_mps=1.0)
    b = builder(version)
    veh.receive("order", b.start(line(4), 2))
    run(veh, 1.5)
    ia = b.pause()
    veh.receive("instantActions", ia)
    veh.receive("order", order(version, "zz", 0, NODES, 2))  # refused: OTHER_ORDER_ACTIVE
    s = parse_state(veh.state_message(), version,
                    instant_action_ids=frozenset({ia["actions"][0]["actionId"]}))
    assert (s.manufacturer, s.serial_number, s.order_id, s.order_update_id) == (MFR, SN,
                                                                                "o-1", 0)
    assert (s.last_node_id, s.last_node_sequence_id, s.driving, s.paused) == ("n0", 0, False,
                                                                              True)
    assert math.isclose(s.position.x_m, 1.5, abs_tol=1e-9) and s.position.map_id == "plant"
    assert s.position.localized
    assert [(n.node_id, n.released) for n in s.node_states] == [
        ("n1", True), ("n2", True), ("n3", False)]
    assert s.base_end.node_id == "n2" and s.has_horizon
    assert [(e.sequence_id, e.released) for e in s.edge_states] == [(1, True), (3, True),
                                                                    (5, False)]
    pause = s.action(ia["actions"][0]["actionId"])
    assert pause.status == "FINISHED" and pause.instant and pause.action_type == "startPause"
    err = s.errors[0]
    assert err.error_type == ("OTHER_ORDER_ACTIVE" if version == "3.0" else "orderUpdateError")
    assert err.reference("orderId") == "zz" and err.level == "WARNING"
    assert s.operating_mode == "AUTOMATIC" and s.timestamp == parse_timestamp(
        format_timestamp(NOW, version))


def test_parse_state_hand_written_per_version():
    head = {"headerId": 5, "version": "2.1.0", "manufacturer": "KIT", "serialNumber": "7",
            "timestamp": "2017-04-15T11:40:03.12Z"}
    common = {"orderId": "o", "orderUpdateId": 2, "lastNodeId": "n4",
              "lastNodeSequenceId": 8, "driving": True, "errors": [],
              "nodeStates": [{"nodeId": "n5", "sequenceId": 10, "released": True}],
              "edgeStates": [{"edgeId": "e9", "sequenceId": 9, "released": True}],
              "operatingMode": "AUTOMATIC"}
    s21 = {**head, **common,
           "agvPosition": {"x": 1.0, "y": 2.0, "theta": 0.5, "mapId": "m",
                           "positionInitialized": False},
           "actionStates": [{"actionId": "a1", "actionStatus": "RUNNING",
                             "resultDescription": "r"}],
           "batteryState": {"batteryCharge": 80.0, "charging": False},
           "safetyState": {"eStop": "AUTOACK", "fieldViolation": False}}
    s30 = {**head, **common, "version": "3.0.0", "timestamp": "2017-04-15T11:40:03.123Z",
           "mobileRobotPosition": {"x": 1.0, "y": 2.0, "theta": 0.5, "mapId": "m",
                                   "localized": False},
           "actionStates": [{"actionId": "a1", "actionStatus": "PAUSED", "actionResult": "r"}],
           "instantActionStates": [{"actionId": "i1", "actionStatus": "FINISHED"}],
           "powerSupply": {"stateOfCharge": 80.0, "charging": False},
           "safetyState": {"activeEmergencyStop": "NONE", "fieldViolation": False}}
    a = parse_state(s21, "2.1")
    b = parse_state(s30, "3.0")
    for s in (a, b):
        assert (s.position.x_m, s.position.y_m, s.position.theta_rad, s.position.localized) \
            == (1.0, 2.0, 0.5, False)
        assert (s.last_node_id, s.base_end.node_id, s.driving, s.header_id) == ("n4", "n5",
                                                                                True, 5)
    assert [(x.action_id, x.status, x.result, x.instant) for x in a.action_states] == [
        ("a1", "RUNNING", "r", False)]
    assert [(x.action_id, x.status, x.instant) for x in b.action_states] == [
        ("a1", "PAUSED", False), ("i1", "FINISHED", True)]
    # the other version's field names are refused, naming the field
    with pytest.raises(Vda5050ValidationError, match="actionStatus") as e:
        parse_state({**s21, "actionStates": s30["actionStates"]}, "2.1")  # no PAUSED in 2.1
    assert e.value.field == "actionStates[0].actionStatus"
    with pytest.raises(Vda5050ValidationError) as e:
        parse_state({k: v for k, v in s30.items() if k != "lastNodeId"}, "3.0")
    assert e.value.field == "lastNodeId"


def test_parse_connection_names_a_broken_connection_the_same_in_both_versions():
    for version, wire in (("2.1", "CONNECTIONBROKEN"), ("3.0", "CONNECTION_BROKEN")):
        h = Headers(version, MFR, SN, clock)
        c = parse_connection({**h.next("connection"), "connectionState": wire}, version)
        assert (c.state, c.serial_number, c.header_id) == ("CONNECTION_BROKEN", SN, 0)
    h = Headers("2.1", MFR, SN, clock)
    for wrong in ("CONNECTION_BROKEN", "HIBERNATING"):
        with pytest.raises(Vda5050ValidationError) as e:
            parse_connection({**h.next("connection"), "connectionState": wrong}, "2.1")
        assert e.value.field == "connectionState"
    assert vehicle("2.1").connection_message("CONNECTION_BROKEN")["connectionState"] == \
        "CONNECTIONBROKEN"
    with pytest.raises(ValueError, match="does not exist in VDA 5050 2.1"):
        vehicle("2.1").connection_message("HIBERNATING")


# --- station actions (pick, drop), factsheet -----------------------------------------------

STATION_NODES = {"A": "n0", "B": "n2", "C": "n4"}


def task(task_id="t1", stations=("A", "C"), **kw) -> TaskStatusSpec:
    return TaskStatusSpec(task_id, "active", "agv01", tuple(stations), **kw)


def queue_of(*actions) -> StationQueue:
    q = StationQueue("agv01", [])
    q.set_task(actions[0].task_id if actions else "", actions)
    return q


def test_only_station_to_station_tasks_get_a_pick_and_a_drop():
    pick, drop = station_actions(task(stations=("A", "B", "C")), STATION_NODES)
    assert (pick.kind, pick.node_id, pick.action_id) == ("pick", "n0", "t1-pick")
    assert (drop.kind, drop.node_id, drop.action_id) == ("drop", "n4", "t1-drop")
    assert pick.parameters == (("stationName", "A"),)  # stationType, loadType: configured
    (p, _) = station_actions(task(), STATION_NODES, station_type="rack", load_type="EPAL")
    assert p.parameters == (("stationName", "A"), ("stationType", "rack"), ("loadType", "EPAL"))
    for other in (task(stations=("A",)), task(loop=True), task(route="circumference"),
                  task(stations=())):
        assert station_actions(other, STATION_NODES) == ()
    with pytest.raises(ValueError, match="station 'Z' is not a station of the plant"):
        station_actions(task(stations=("A", "Z")), STATION_NODES)


@pytest.mark.parametrize("version", VERSIONS)
def test_the_pick_goes_on_the_end_of_the_leg_with_one_id_in_every_update(version):
    """The leg to A (n4) over three cycles: the pick on n4 in the horizon, then released,
    with the same actionId each time (and on no other node); official schemas both."""
    pick, _ = station_actions(task(stations=("C", "A")), STATION_NODES, "floor", "EPAL")
    q, b, veh = queue_of(pick), builder(version), vehicle(version, pick_s=1.0)
    route, k, added = q.attach(line(5))
    assert (k, added) == (4, False)
    msgs = [b.start(route, 1)]
    q.sent(b.order_id, 2 * k)
    for d, release in ((1, 2), (3, 1)):  # each cycle from the decision point d
        tail, k, added = q.attach(Route(line(5).nodes[d:]), b.sent_action_ids(d),
                                  q.recorded_index(b.order_id, d))
        assert (d + k, added) == (4, False)
        msgs.append(b.reroute(tail, release))
    for m in msgs:
        assert not schema_errors(m, "order", version)
        assert veh.receive("order", m).accepted
        run(veh, 2.0)
        acts = {n["nodeId"]: [a["actionId"] for a in n["actions"]] for n in m["nodes"]}
        assert acts["n4"] == ["t1-pick"] and all(not v for n, v in acts.items() if n != "n4")
    a = m["nodes"][-1]["actions"][0]
    assert (a["actionType"], a["blockingType"]) == ("pick", "HARD")
    assert a["actionParameters"] == [{"key": "stationName", "value": "C"},
                                     {"key": "stationType", "value": "floor"},
                                     {"key": "loadType", "value": "EPAL"}]
    run(veh, 3.5)  # 2 s more to n4, then the pick (1 s)
    s = veh.state_message()
    assert [(x["actionId"], x["actionStatus"]) for x in s["actionStates"]] == [
        ("t1-pick", "FINISHED")] and s["loads"] == [{"loadType": "EPAL"}]
    # not the next pending action's node at the end: nothing goes on
    assert q.attach(line(3)) == (line(3), None, False)


@pytest.mark.parametrize("version", VERSIONS)
def test_a_pick_at_the_decision_point_goes_on_a_node_added_there(version):
    """The vehicle stands at n2, the end of its base, when the task comes: the update resends
    n2 unchanged and adds n2 again (sequenceId + 2) with the pick (§6.1.2, Figure 7)."""
    pick, _ = station_actions(task(stations=("B", "C")), STATION_NODES)
    q, b, veh = queue_of(pick), builder(version), vehicle(version, pick_s=1.0)
    m0 = b.start(line(3), 2)
    veh.receive("order", m0)
    run(veh, 4.5)
    assert veh.idle and veh.last_node_id == "n2"
    tail, k, added = q.attach(Route(line(3).nodes[2:]), b.sent_action_ids(2),
                              q.recorded_index(b.order_id, 2))
    assert (k, added) == (1, True)
    m1 = b.reroute(tail, 1)
    assert [(n["nodeId"], n["sequenceId"], n["released"], [a["actionId"] for a in n["actions"]])
            for n in m1["nodes"]] == [("n2", 4, True, []), ("n2", 6, True, ["t1-pick"])]
    assert m1["nodes"][0] == m0["nodes"][2] and not schema_errors(m1, "order", version)
    assert veh.receive("order", m1).accepted
    q.sent(b.order_id, 2 * (2 + k))
    run(veh, 0.1)
    s = veh.state_message()
    assert (s["lastNodeSequenceId"], s["actionStates"][0]["actionStatus"]) == (6, "INITIALIZING")
    # the next cycle (still a hold there): n2 already carries it, nothing is added
    assert q.attach(Route(line(3).nodes[2:]), b.sent_action_ids(3),
                    q.recorded_index(b.order_id, 3))[1:] == (0, False)


@pytest.mark.parametrize("version", VERSIONS)
def test_pick_and_drop_run_initializing_running_finished_and_load_and_unload(version):
    veh = vehicle(version, speed_mps=1.0, pick_s=2.0, drop_s=1.0)
    pick = {"actionId": "t-pick", "actionType": "pick", "blockingType": "HARD",
            "actionParameters": [{"key": "loadId", "value": "L7"},
                                 {"key": "loadType", "value": "EPAL"}]}
    drop = {"actionId": "t-drop", "actionType": "drop", "blockingType": "HARD"}
    veh.receive("order", order(version, "o1", 0, NODES[:3], 3,
                               actions={"a": [pick], "c": [drop]}))

    def status(k):
        return {a["actionId"]: a["actionStatus"]
                for a in veh.state_message()["actionStates"]}[k]

    seen = []
    for _ in range(80):  # 0.1 s steps: 2 s pick, 4 m at 1 m/s, 1 s drop
        run(veh, 0.1, dt=0.1)
        seen.append((status("t-pick"), status("t-drop"), round(veh.x, 6),
                     veh.state_message()["loads"]))
    assert seen[0][:3] == ("INITIALIZING", "WAITING", 0.0) and seen[5][0] == "RUNNING"
    assert seen[18][:3] == ("RUNNING", "WAITING", 0.0)  # HARD: no driving meanwhile
    assert seen[20][0] == "FINISHED" and seen[20][3] == [{"loadId": "L7", "loadType": "EPAL"}]
    at_c = [i for i, x in enumerate(seen) if x[2] == 4.0][0]
    assert 58 <= at_c <= 60 and seen[at_c + 1][1] == "INITIALIZING"
    assert seen[at_c + 5][1] == "RUNNING" and seen[at_c + 5][3] != []
    assert seen[-1][1] == "FINISHED" and seen[-1][3] == [] and veh.idle
    results = {a["actionId"]: a.get(protocol_version(version).action_result_field)
               for a in veh.state_message()["actionStates"]}
    assert results == {"t-pick": "picked loadId L7 loadType EPAL",
                       "t-drop": "dropped loadId L7 loadType EPAL"}


@pytest.mark.parametrize("version", VERSIONS)
def test_a_pick_with_a_load_aboard_or_a_drop_without_one_fails_with_an_error(version):
    veh = vehicle(version, pick_s=1.0)
    veh.load = {"loadType": "KLT"}
    pick = {"actionId": "t-pick", "actionType": "pick", "blockingType": "HARD"}
    veh.receive("order", order(version, "o1", 0, NODES[:2], 2, actions={"a": [pick]}))
    run(veh, 0.1)
    s = veh.state_message()
    a = s["actionStates"][0]
    assert a["actionStatus"] == "FAILED" and "already carries a load (loadType KLT)" in a[
        protocol_version(version).action_result_field]
    kind = "PICK_FAILED" if version == "3.0" else "pickFailed"
    assert [(e["errorType"], e["errorLevel"]) for e in s["errors"]] == [(kind, "WARNING")]
    run(veh, 2.5)
    assert veh.x == 2.0 and not schema_errors(veh.state_message(), "state", version)
    veh.load = None
    drop = {"actionId": "t-drop", "actionType": "drop", "blockingType": "HARD"}
    veh.receive("order", order(version, "o2", 0, [("b", 2.0, 0.0)], 1, actions={"b": [drop]}))
    run(veh, 0.1)
    s = veh.state_message()
    assert s["actionStates"][0]["actionStatus"] == "FAILED"
    assert [e["errorType"] for e in s["errors"]] == [
        "DROP_FAILED" if version == "3.0" else "dropFailed"]  # the pick's went with o2


@pytest.mark.parametrize("version", VERSIONS)
def test_factsheet_request_and_answer(version):
    veh = vehicle(version, speed_mps=0.8, pick_s=3.0, drop_s=4.0, length_m=1.2, width_m=0.7,
                  series="S1")
    request = {**builder(version).headers.next("instantActions"), "actions": [
        {"actionId": "f1", "actionType": "factsheetRequest", "blockingType": "NONE"}]}
    assert not veh.factsheet_due and veh.receive("instantActions", request).accepted
    states = veh.state_message()["instantActionStates" if version == "3.0" else "actionStates"]
    assert [(a["actionId"], a["actionStatus"]) for a in states] == [("f1", "FINISHED")]
    assert veh.factsheet_due
    m = veh.factsheet_message()
    assert not veh.factsheet_due and schema_errors(m, "factsheet", version) == []
    assert (m["manufacturer"], m["serialNumber"], m["version"]) == (
        MFR, SN, protocol_version(version).version)
    f = parse_factsheet(m, version)
    assert (f.series_name, f.speed_max_mps, f.length_m, f.width_m, f.pick_s, f.drop_s) == (
        "S1", 0.8, 1.2, 0.7, 3.0, 4.0)
    assert {"pick", "drop", "factsheetRequest", "cancelOrder"} <= set(f.action_types)
    assert f.summary().startswith("series 'S1' (CARRIER), max speed 0.80 m/s, 1.20 x 0.70 m")
    assert plant_conflicts(f, 0.5, 1.2, 0.7) == []
    slow, big = plant_conflicts(f, 1.0, 1.0, 0.6)
    assert "maximum speed 0.80 m/s is below the plant's speed_mps 1.00" in slow
    assert "1.20 x 0.70 m is larger than the plant's 1.00 x 0.60 m" in big
    bad = copy.deepcopy(m)
    del bad["physicalParameters"]["width"]
    with pytest.raises(Vda5050ValidationError, match="physicalParameters.width"):
        parse_factsheet(bad, version)


# --- every message the layer builds, against the official schemas -----------------------


@pytest.mark.parametrize("version", VERSIONS)
def test_every_message_the_layer_builds_passes_the_official_schema(version):
    out: list[tuple[str, dict]] = []
    b = builder(version, allowed_deviation_m=0.3)
    veh = vehicle(version, action_duration_s=0.5)
    pick = NodeAction("pick", parameters=(("stationType", "floor"), ("loadType", "EPAL")))
    stations = Route((RouteNode("s0", 0, 0, "plant", theta_rad=0.0),
                      RouteNode("s1", 2, 0, "plant", actions=(pick,)),
                      RouteNode("s2", 2, 2, "plant", theta_rad=math.pi / 2,
                                actions=(NodeAction("drop", "SOFT"),)),
                      RouteNode("s3", 0, 2, "plant")))
    msgs = [b.start(stations, 1), b.release(2, max_speed_mps=0.5), b.resend(), b.pause(),
            b.resume(), b.release(3), b.cancel()]
    out.append(("connection", veh.connection_message("ONLINE")))
    for m in msgs:
        sub = "order" if "nodes" in m else "instantActions"
        out.append((sub, m))
        veh.receive(sub, m)
        for _ in range(3):
            run(veh, 0.7)
            out.append(("state", veh.state_message()))
    veh.receive("order", order(version, "zz", 0, [("a", 0.0, 0.0, "hall9")], 1))  # an error
    veh.receive("instantActions", builder(version).pause())
    out.append(("state", veh.state_message()))
    out += [("connection", veh.connection_message(s)) for s in ("OFFLINE", "CONNECTION_BROKEN")]
    assert {s for s, _ in out} == {"order", "instantActions", "state", "connection"}
    for sub, m in out:
        assert schema_errors(m, sub, version) == [], (sub, m)


# --- endpoint and structure ---------------------------------------------------------------


def test_broker_urls():
    e = parse_broker_url("mqtt://fleet@127.0.0.1:1884", password="pw")
    assert (e.host, e.port, e.username, e.password, e.tls) == ("127.0.0.1", 1884, "fleet",
                                                               "pw", False)
    assert "pw" not in repr(e) and e.url == "mqtt://fleet@127.0.0.1:1884"
    t = parse_broker_url("mqtts://u:secret@localhost", ca_file="/tmp/ca.crt")
    assert (t.port, t.tls, t.password, t.ca_file) == (8883, True, "secret", "/tmp/ca.crt")
    for bad, words in (("http://x:1", "use mqtt://"), ("mqtt://:1883", "no host"),
                       ("mqtt://h:99999", "bad port"), ("mqtt://h/path", "no path")):
        with pytest.raises(ValueError, match=words):
            parse_broker_url(bad)
    with pytest.raises(ValueError, match="for TLS"):
        parse_broker_url("mqtt://h", ca_file="/tmp/ca.crt")


def test_only_the_mqtt_module_imports_the_mqtt_client_and_none_imports_ros():
    pkg = ROOT / "agv_fleet_manager/vda5050"
    for f in sorted(pkg.glob("*.py")):
        tree = ast.parse(f.read_text())
        names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                 for a in n.names}
        names |= {n.module.split(".")[0] for n in ast.walk(tree)
                  if isinstance(n, ast.ImportFrom) and n.module and not n.level}
        assert ("paho" in names) == (f.name == "mqtt.py"), f.name
        assert not names & {"rclpy", "aiomqtt", "gmqtt"}, f.name
        if f.name != "mqtt.py":  # and nothing of ours pulls mqtt.py in at import time
            top = [n for n in tree.body if isinstance(n, ast.ImportFrom)]
            assert not any(n.module == "mqtt" and n.level for n in top), f.name


def test_the_package_imports_without_the_mqtt_client():
    code = ("import sys; import agv_fleet_manager.vda5050, agv_fleet_manager.vda5050.broker, "
            "agv_fleet_manager.vda5050.mock_vehicle; print('paho' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.strip() == "False"


def test_the_layers_version_table_matches_the_schemas():
    """Every field name the layer uses per version is in that version's schema."""
    for name in VERSIONS:
        v = protocol_version(name)
        st = json.loads((PACKAGE_SCHEMAS / v.schema_dir / "state.schema").read_text())
        od = json.loads((PACKAGE_SCHEMAS / v.schema_dir / "order.schema").read_text())
        text = json.dumps(st)
        for f in (v.position_field, v.position_valid_field, v.power_field, v.charge_field,
                  v.estop_field, v.action_result_field):
            assert f'"{f}"' in text, (name, f)
        assert f'"{v.edge_max_speed}"' in json.dumps(od)
        assert ('"startNodeId"' in json.dumps(od)) == v.edge_has_node_ids
        cs = json.loads((PACKAGE_SCHEMAS / v.schema_dir / "connection.schema").read_text())
        assert sorted(cs["properties"]["connectionState"]["enum"]) == sorted(
            v.connection_names.values())
        assert re.fullmatch(r"\d+\.\d+\.\d+", v.version)
