"""``python -m agv_fleet_manager.vda5050.mock_vehicle``: one mock VDA 5050 vehicle on a broker.

    python -m agv_fleet_manager.vda5050.mock_vehicle --broker mqtt://vehicle@127.0.0.1:1883 \\
        --manufacturer ACME --serial agv-1 --version 3.0 --x 0 --y 0 --map-id plant

The password comes from the environment variable named by ``--password-env``
(``VDA5050_MQTT_PASSWORD``), never from the command line. SIGTERM or Ctrl-C stops it cleanly
(``connection`` 'OFFLINE'); a kill leaves the broker to publish its last will. The logic is
:class:`~.vehicle.MockVehicle`, the MQTT side :class:`~.mqtt.VehicleRunner`.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading

from .endpoint import parse_broker_url
from .protocol import VERSIONS
from .vehicle import MockVehicle


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agv_fleet_manager.vda5050.mock_vehicle",
                                description="A mock VDA 5050 vehicle on an MQTT broker.")
    p.add_argument("--broker", required=True,
                   help="mqtt://user@host:port or mqtts://user@host:port")
    p.add_argument("--password-env", default="VDA5050_MQTT_PASSWORD",
                   help="environment variable with the broker password")
    p.add_argument("--ca-file", help="CA certificate of the broker (mqtts://)")
    p.add_argument("--version", choices=sorted(VERSIONS), default="3.0",
                   help="VDA 5050 version")
    p.add_argument("--interface", help="interfaceName of the topics (default: uagv for 2.1, "
                   "vda5050 for 3.0)")
    p.add_argument("--manufacturer", required=True)
    p.add_argument("--serial", required=True, help="serialNumber (A-Z a-z 0-9 _ . : -)")
    p.add_argument("--x", type=float, default=0.0, help="start x (m)")
    p.add_argument("--y", type=float, default=0.0, help="start y (m)")
    p.add_argument("--theta", type=float, default=0.0, help="start heading (rad)")
    p.add_argument("--map-id", default="map")
    p.add_argument("--last-node-id", default="", help="the node it stands on at start")
    p.add_argument("--speed", type=float, default=1.0, help="m/s")
    p.add_argument("--action-duration", type=float, default=2.0,
                   help="seconds a pick or drop takes (unless --pick-s / --drop-s)")
    p.add_argument("--pick-s", type=float, help="seconds a pick takes")
    p.add_argument("--drop-s", type=float, help="seconds a drop takes")
    p.add_argument("--length", type=float, default=1.0, help="body length (m, factsheet)")
    p.add_argument("--width", type=float, default=0.6, help="body width (m, factsheet)")
    p.add_argument("--series", default="mock", help="the factsheet's seriesName")
    p.add_argument("--tolerance", type=float, default=0.1,
                   help="m: how close a node must be to count as reached")
    p.add_argument("--state-period", type=float, default=1.0,
                   help="longest time between state messages (s)")
    p.add_argument("--tick", type=float, default=0.05, help="control step (s)")
    p.add_argument("--max-runtime", type=float, default=86400.0,
                   help="stop after this many seconds")
    p.add_argument("--log-level", default="INFO")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    from .mqtt import MqttConnectError, VehicleRunner  # the MQTT client only when run

    try:
        endpoint = parse_broker_url(args.broker, os.environ.get(args.password_env),
                                    args.ca_file)
        vehicle = MockVehicle(args.version, args.manufacturer, args.serial, x_m=args.x,
                              y_m=args.y, theta_rad=args.theta, map_id=args.map_id,
                              speed_mps=args.speed, action_duration_s=args.action_duration,
                              tolerance_m=args.tolerance, last_node_id=args.last_node_id,
                              pick_s=args.pick_s, drop_s=args.drop_s, length_m=args.length,
                              width_m=args.width, series=args.series,
                              state_period_s=args.state_period)
        runner = VehicleRunner(vehicle, endpoint, args.interface, args.state_period,
                               args.tick)
    except ValueError as e:
        print(f"mock_vehicle: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        runner.run(stop, args.max_runtime)
    except MqttConnectError as e:
        print(f"mock_vehicle: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
