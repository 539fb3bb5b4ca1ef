"""The ``factsheet`` topic (pure): what a vehicle says it is, made by the mock vehicle and read
by the bridge.

A master requests it with the instant action ``factsheetRequest`` (both versions); the
vehicle publishes it retained (§6.10 in 3.0, §6.15 in 2.1). The two versions name most fields
differently (2.1 ``speedMax``, ``agvActions``, ``agvGeometry``; 3.0 ``maximumSpeed``,
``mobileRobotActions``, ``mobileRobotGeometry``, ...): :data:`FIELDS` is the table.

- :func:`factsheet_message`: a schema-valid factsheet from a mock vehicle's parameters
  (speed, body, pick and drop times, the actions it performs). 2.1's schema declares
  ``blockingTypes`` as an array whose value must be one of three strings, which no array is,
  so a 2.1 factsheet leaves that optional field out.
- :func:`parse_factsheet`: validate one and keep what the fleet manager uses
  (:class:`Factsheet`, with a one-line :meth:`~Factsheet.summary`);
  :func:`plant_conflicts`: where it contradicts the plant file (slower than the plant's
  speed, larger than the plant's AGV body, no pick or drop).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .protocol import Headers, ProtocolVersion, protocol_version, validate

__all__ = ["FIELDS", "Factsheet", "factsheet_message", "parse_factsheet", "plant_conflicts"]

#: our name -> the field's name per version
FIELDS: dict[str, dict[str, str]] = {
    "2.1": {"kinematics": "agvKinematic", "class": "agvClass", "load_mass": "maxLoadMass",
            "speed_min": "speedMin", "speed_max": "speedMax", "acceleration": "accelerationMax",
            "deceleration": "decelerationMax", "height_min": "heightMin",
            "height_max": "heightMax", "strings": "maxStringLens", "arrays": "maxArrayLens",
            "order_interval": "minOrderInterval", "state_interval": "minStateInterval",
            "actions": "agvActions", "result": "resultDescription", "geometry": "agvGeometry",
            "weight": "maxWeight", "envelope_id": "set", "vertices": "polygonPoints"},
    "3.0": {"kinematics": "mobileRobotKinematics", "class": "mobileRobotClass",
            "load_mass": "maximumLoadMass", "speed_min": "minimumSpeed",
            "speed_max": "maximumSpeed", "acceleration": "maximumAcceleration",
            "deceleration": "maximumDeceleration", "height_min": "minimumHeight",
            "height_max": "maximumHeight", "strings": "maximumStringLengths",
            "arrays": "maximumArrayLengths", "order_interval": "minimumOrderInterval",
            "state_interval": "minimumStateInterval", "actions": "mobileRobotActions",
            "result": "actionResult", "geometry": "mobileRobotGeometry",
            "weight": "maximumWeight", "envelope_id": "envelope2dId", "vertices": "vertices"},
}
_KINEMATICS = {"2.1": "DIFF", "3.0": "DIFFERENTIAL"}
_STATION_PARAMS = ("stationName", "stationType", "loadType", "loadId")


@dataclass(frozen=True)
class Factsheet:
    """A parsed factsheet: speeds in m/s, sizes in m, times in s (None: not given)."""

    manufacturer: str
    serial_number: str
    series_name: str
    robot_class: str
    speed_max_mps: float
    length_m: float
    width_m: float
    height_max_m: float
    action_types: tuple[str, ...]
    pick_s: float | None = None
    drop_s: float | None = None

    def summary(self) -> str:
        times = "".join(f", {k} {v:.1f} s" for k, v in (("pick", self.pick_s),
                                                         ("drop", self.drop_s)) if v is not None)
        return (f"series {self.series_name!r} ({self.robot_class}), max speed "
                f"{self.speed_max_mps:.2f} m/s, {self.length_m:.2f} x {self.width_m:.2f} m, "
                f"actions {', '.join(self.action_types) or 'none'}{times}")


def _action(version: str, kind: str, scope: str, description: str,
            parameters: tuple[str, ...] = (), blocking: tuple[str, ...] = ("NONE",),
            pause: bool = False) -> dict:
    out: dict[str, Any] = {"actionType": kind, "actionDescription": description,
                           "actionScopes": [scope]}
    if parameters:
        out["actionParameters"] = [{"key": k, "valueDataType": "STRING", "isOptional": True}
                                   for k in parameters]
    if version == "3.0":
        out.update(blockingTypes=list(blocking), pauseAllowed=pause, cancelAllowed=pause)
    return out


def factsheet_message(headers: Headers, *, series: str, speed_mps: float, length_m: float,
                      width_m: float, height_m: float = 0.4, pick_s: float = 2.0,
                      drop_s: float = 2.0, state_period_s: float = 1.0,
                      load_type: str = "EPAL", max_load_kg: float = 500.0) -> dict:
    """The factsheet of a mock vehicle with these parameters (validated).

    Args:
        headers: the vehicle's headers (its version, manufacturer, serial number).
        speed_mps, length_m, width_m, height_m: its top speed and body.
        pick_s, drop_s: how long a pick and a drop take (the load set's pickTime/dropTime).
        state_period_s: its longest time between state messages (defaultStateInterval).
    """
    v = headers.version
    f = FIELDS[v.name]
    half_l, half_w = length_m / 2.0, width_m / 2.0
    box = [{"x": x, "y": y} for x, y in ((half_l, half_w), (-half_l, half_w),
                                         (-half_l, -half_w), (half_l, -half_w))]
    actions = [
        _action(v.name, "pick", "NODE", "pick up the load at a station", _STATION_PARAMS,
                ("NONE", "SOFT", "HARD"), True),
        _action(v.name, "drop", "NODE", "drop the load at a station", _STATION_PARAMS,
                ("NONE", "SOFT", "HARD"), True),
        *(_action(v.name, k, "INSTANT", d) for k, d in (
            ("cancelOrder", "stop and drop the order"), ("startPause", "pause"),
            ("stopPause", "go on"), ("stateRequest", "send a state now"),
            ("factsheetRequest", "send the factsheet"))),
    ]
    if v.instant_actions_apart:
        actions.append(_action(v.name, "clearInstantActions", "INSTANT",
                               "forget finished instant actions"))
    message = {
        **headers.next("factsheet"),
        "typeSpecification": {
            "seriesName": series, "seriesDescription": "agv_fleet_manager mock vehicle",
            f["kinematics"]: _KINEMATICS[v.name], f["class"]: "CARRIER",
            f["load_mass"]: float(max_load_kg), "localizationTypes": ["NATURAL"],
            "navigationTypes": ["VIRTUAL_LINE_GUIDED"]},
        "physicalParameters": {
            f["speed_min"]: 0.0, f["speed_max"]: float(speed_mps), f["acceleration"]: 1.0,
            f["deceleration"]: 1.0, f["height_min"]: float(height_m),
            f["height_max"]: float(height_m), "width": float(width_m),
            "length": float(length_m)},
        "protocolLimits": {
            f["strings"]: {}, f["arrays"]: {},
            "timing": {f["order_interval"]: 0.0, f["state_interval"]: 0.0,
                       "defaultStateInterval": float(state_period_s)}},
        "protocolFeatures": {"optionalParameters": [], f["actions"]: actions},
        f["geometry"]: {"envelopes2d": [{f["envelope_id"]: "body", f["vertices"]: box}]},
        "loadSpecification": {"loadSets": [{
            "setName": "default", "loadType": load_type, f["weight"]: float(max_load_kg),
            "pickTime": float(pick_s), "dropTime": float(drop_s)}]},
    }
    validate(message, "factsheet", v)
    return message


def parse_factsheet(message: Mapping[str, Any],
                    version: str | ProtocolVersion) -> Factsheet:
    """Validate and parse a ``factsheet`` message.

    Raises:
        Vda5050ValidationError: not a valid factsheet of ``version``.
    """
    v = protocol_version(version)
    validate(message, "factsheet", v)
    f = FIELDS[v.name]
    phys, ts = message["physicalParameters"], message["typeSpecification"]
    sets = message["loadSpecification"].get("loadSets") or [{}]
    pick, drop = sets[0].get("pickTime"), sets[0].get("dropTime")
    return Factsheet(
        manufacturer=message["manufacturer"], serial_number=message["serialNumber"],
        series_name=ts["seriesName"], robot_class=ts[f["class"]],
        speed_max_mps=float(phys[f["speed_max"]]), length_m=float(phys["length"]),
        width_m=float(phys["width"]), height_max_m=float(phys[f["height_max"]]),
        action_types=tuple(a["actionType"]
                           for a in message["protocolFeatures"][f["actions"]]),
        pick_s=None if pick is None else float(pick),
        drop_s=None if drop is None else float(drop))


def plant_conflicts(f: Factsheet, speed_mps: float, length_m: float | None = None,
                    width_m: float | None = None) -> list[str]:
    """Where the factsheet contradicts the plant file: the plant's ``speed_mps`` and the
    AGV's body (``agv_length_m`` x ``agv_width_m``, or its fleet entry's); [] when none."""
    out = []
    if f.speed_max_mps < speed_mps - 1e-9:
        out.append(f"its factsheet's maximum speed {f.speed_max_mps:.2f} m/s is below the "
                   f"plant's speed_mps {speed_mps:.2f}: it cannot keep the plans' timing")
    if length_m is not None and width_m is not None and (
            f.length_m > length_m + 1e-9 or f.width_m > width_m + 1e-9):
        out.append(f"its factsheet's body {f.length_m:.2f} x {f.width_m:.2f} m is larger "
                   f"than the plant's {length_m:.2f} x {width_m:.2f} m (params agv_length_m"
                   ", agv_width_m or its fleet entry): the safety distance does not cover it")
    missing = [k for k in ("pick", "drop") if k not in f.action_types]
    if missing:
        out.append(f"its factsheet lists no {' or '.join(missing)} action: station-to-"
                   "station tasks will be refused (INVALID_ORDER_ACTION)")
    return out
