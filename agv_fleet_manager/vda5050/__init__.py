"""VDA 5050 (2.1 and 3.0) for the fleet manager: messages, orders from plans, a mock vehicle.

Modules (all pure except :mod:`.mqtt`, the only one that imports the MQTT client, and
:mod:`.broker`, which starts Mosquitto as a child process):

- :mod:`.protocol`: per-version topic layout, headers, field names and :func:`validate`
  against the official JSON schemas (``schemas/2.1.0``, ``schemas/3.0.0``, copied verbatim,
  see ``schemas/SOURCE.md``);
- :mod:`.orders`: ``order`` messages from receding-horizon plans (base and horizon, order
  updates stitched at the decision point, edge speed limits) and ``instantActions``;
- :mod:`.state`: ``state`` and ``connection`` parsed into small domain values;
  :mod:`.factsheet`: the ``factsheet`` made (mock vehicle) and read (bridge);
- :mod:`.vehicle` (with :mod:`.vehicle_actions`): the mock vehicle's logic, stepped by time
  (§6.1.4 order rejection; pick, drop and instant actions);
- :mod:`.bridge` (with :mod:`.vehicle_link`, :mod:`.cell_nodes` and
  :mod:`.station_actions`): the master bridge's logic, vehicles' states for the planner, its
  route commands as orders, a transport task's pick and drop as node actions (the ROS node
  is :mod:`agv_fleet_manager.ros.vda5050_bridge_node`);
- :mod:`.endpoint`: broker URL and credentials; :mod:`.mqtt`: paho-mqtt client, the bridge's
  connection and the vehicle runner; :mod:`.mock_vehicle`: its command line;
  :mod:`.broker`: Mosquitto for tests.

Why these libraries (evaluated December 2026):

- **Models and validation: our own frozen dataclasses plus jsonschema on the official
  schemas**, not a VDA 5050 package from PyPI. ``vda5050-sdk`` 0.2.0 (alpha, one author)
  is asyncio-only (aiomqtt), knows 2.x only (its bundled schemas are exactly the 2.1.0 ones,
  its pydantic models carry 2.1 field names such as ``maxSpeed``, ``agvPosition``), so 3.0
  would need a fork; ``vda5050-core`` 0.1.0rc2 is a C++ library (pybind11) that needs
  Paho C++, fmt, nlohmann_json and ROS message packages to build, a release candidate
  without wheels. Both would pull in a second model of the protocol next to the schemas the
  issue names as the authority. Validating with ``jsonschema`` (Draft 2020-12, what the
  schemas declare) against the schemas as published means there is one source of truth per
  version; the few dataclasses here hold only what the fleet manager uses, and the version
  differences (a short table in :mod:`.protocol`) are data, not two model hierarchies.
  pydantic models generated from the schemas were the other option: they would duplicate
  the schemas in code, need regenerating for each version, and still not check the rules
  the schemas cannot express (sequenceIds, base before horizon), which :func:`validate`
  does.
- **MQTT client: paho-mqtt 2.x, threaded** (``CallbackAPIVersion.VERSION2``,
  ``loop_start``): the reference Python client (Eclipse), reconnects by itself, last will,
  TLS, MQTT 3.1.1 (the standard's minimum) and 5. The fleet manager's ROS nodes are
  threaded rclpy programs, so a threaded client fits without an asyncio loop; ``aiomqtt``
  is asyncio on top of paho (no gain here), ``gmqtt`` asyncio only.
- **Broker: Mosquitto** (Debian's package), what plants run; tests start their own on a
  free loopback port with a password file (and one with TLS), never a shared one.
"""

from .orders import NodeAction, OrderBuilder, Route, RouteNode
from .protocol import (
    VERSIONS,
    Headers,
    ProtocolVersion,
    Vda5050ValidationError,
    parse_topic,
    protocol_version,
    subscription,
    topic,
    validate,
)
from .state import Connection, VehicleState, parse_connection, parse_state
from .vehicle import MockVehicle, Outcome

__all__ = [
    "VERSIONS",
    "Connection",
    "Headers",
    "MockVehicle",
    "NodeAction",
    "OrderBuilder",
    "Outcome",
    "ProtocolVersion",
    "Route",
    "RouteNode",
    "Vda5050ValidationError",
    "VehicleState",
    "parse_connection",
    "parse_state",
    "parse_topic",
    "protocol_version",
    "subscription",
    "topic",
    "validate",
]
