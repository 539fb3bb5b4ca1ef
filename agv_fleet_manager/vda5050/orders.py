"""VDA 5050 ``order`` and ``instantActions`` messages from receding-horizon plans (pure).

A vehicle's route is a :class:`Route`: plant nodes with positions (m) on one map, an edge
between each two consecutive nodes. Node ``i`` of an order's route always has sequenceId
``2 i`` and the edge from node ``i`` to node ``i + 1`` has ``2 i + 1`` (§6.1.1 in 3.0: the
first node 0, the first edge 1, ...).

Every planning cycle the planner says how far the vehicle may go: up to route node
``release_to``. :class:`OrderBuilder` turns that into messages, per the standard's order
update procedure (§6.1.2 in 3.0, §6.6.2 in 2.1; its Figures 4 and 5 are checked in
``test/test_vda5050.py``):

- :meth:`OrderBuilder.start`: a new order (new ``orderId``, ``orderUpdateId`` 0), nodes
  ``0..release_to`` released (the base), the rest of the route unreleased (the horizon);
- :meth:`OrderBuilder.release`: the next cycle, an order update: same ``orderId``,
  ``orderUpdateId`` + 1, its first node the last base node of the previous message (the
  decision point, resent unchanged with its sequenceId), then the newly released nodes and
  edges and the horizon. A hold (``release_to`` at the decision point) releases nothing: no
  message, the vehicle stops at the end of its base by itself;
- :meth:`OrderBuilder.reroute`: an order update whose horizon is a different path from the
  decision point (the base cannot change);
- ``max_speed_mps``: the edge speed limit (``maxSpeed`` in 2.1, ``maximumSpeed`` in 3.0) on
  the edges released in that message, where the plan slows the vehicle;
- :meth:`OrderBuilder.cancel`, :meth:`OrderBuilder.pause`, :meth:`OrderBuilder.resume`: the
  ``instantActions`` ``cancelOrder``, ``startPause``, ``stopPause``.

Every message is validated (:func:`~.protocol.validate`) before it is returned.
"""

from __future__ import annotations

import copy
import math
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from .protocol import Headers, ProtocolVersion, protocol_version, validate

__all__ = ["NodeAction", "OrderBuilder", "Route", "RouteNode", "instant_actions_message"]

#: the node actions this layer sends (and the mock vehicle performs)
NODE_ACTION_TYPES = ("pick", "drop")
_BLOCKING = ("NONE", "SINGLE", "SOFT", "HARD")


@dataclass(frozen=True)
class NodeAction:
    """An action on a node, e.g. ``pick`` or ``drop`` at a station.

    ``parameters``: ``(key, value)`` pairs (``("stationType", "floor")``); ``blocking_type``
    'HARD' (nothing else, no driving), 'SOFT' (no driving), 'NONE'; 'SINGLE' is 3.0 only.
    ``action_id``: the actionId to send; None makes one from the order, the node's sequenceId
    and the action's place (a stable id given here is the same in every order update, so the
    vehicle knows the action it already has).
    """

    action_type: str
    blocking_type: str = "HARD"
    parameters: tuple[tuple[str, Any], ...] = ()
    action_id: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.action_type, str) or not self.action_type:
            raise ValueError(f"action_type must be a non-empty string, got "
                             f"{self.action_type!r}")
        if self.action_id is not None and (not isinstance(self.action_id, str)
                                           or not self.action_id):
            raise ValueError(f"action_id must be a non-empty string or None, got "
                             f"{self.action_id!r}")
        if self.blocking_type not in _BLOCKING:
            raise ValueError(f"blocking_type {self.blocking_type!r}; use one of {_BLOCKING}")


@dataclass(frozen=True)
class RouteNode:
    """One node of a route: plant node id, position (m) and map, optional heading (rad) the
    vehicle must have there, and the actions to run on arrival."""

    node_id: str
    x_m: float
    y_m: float
    map_id: str
    theta_rad: float | None = None
    actions: tuple[NodeAction, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.node_id, str) or not self.node_id:
            raise ValueError(f"node_id must be a non-empty string, got {self.node_id!r}")
        if not isinstance(self.map_id, str) or not self.map_id:
            raise ValueError(f"node {self.node_id}: map_id must be a non-empty string, got "
                             f"{self.map_id!r}")
        for name in ("x_m", "y_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ValueError(f"node {self.node_id}: {name} = {value!r} is not a finite "
                                 "number (m)")
        if self.theta_rad is not None and not -math.pi <= self.theta_rad <= math.pi:
            raise ValueError(f"node {self.node_id}: theta_rad = {self.theta_rad!r} is outside "
                             "[-pi, pi]")


@dataclass(frozen=True)
class Route:
    """A vehicle's route: nodes in driving order; edge ``i`` joins nodes ``i`` and ``i + 1``
    and is called ``edge_ids[i]`` (default ``"<from>-<to>"``)."""

    nodes: tuple[RouteNode, ...]
    edge_ids: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "nodes", tuple(self.nodes))
        if not self.nodes:
            raise ValueError("a route needs at least one node")
        for n in self.nodes:
            if not isinstance(n, RouteNode):
                raise TypeError(f"route nodes must be RouteNode, got {type(n).__name__}")
        if self.edge_ids is not None:
            object.__setattr__(self, "edge_ids", tuple(self.edge_ids))
            if len(self.edge_ids) != len(self.nodes) - 1:
                raise ValueError(f"{len(self.edge_ids)} edge ids for {len(self.nodes)} nodes; "
                                 "give one per pair of consecutive nodes (or none)")

    @classmethod
    def from_points(cls, map_id: str, points) -> Route:
        """A route from ``(node_id, x_m, y_m)`` triples on map ``map_id``."""
        return cls(tuple(RouteNode(str(i), float(x), float(y), map_id) for i, x, y in points))

    def edge_id(self, i: int) -> str:
        if self.edge_ids is not None:
            return self.edge_ids[i]
        return f"{self.nodes[i].node_id}-{self.nodes[i + 1].node_id}"

    def __len__(self) -> int:
        return len(self.nodes)


def _speed(value: float, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{what} = {value!r}; give a positive speed in m/s (or None for no "
                         "limit)")
    return float(value)


def instant_actions_message(headers: Headers, actions: list[dict]) -> dict:
    """An ``instantActions`` message with ``actions`` (validated)."""
    message = {**headers.next("instantActions"), "actions": actions}
    validate(message, "instantActions", headers.version)
    return message


class OrderBuilder:
    """The orders and instant actions the master sends one vehicle (see the module doc).

    Args:
        version: "2.1" or "3.0".
        order_id_prefix: orderIds are ``<prefix>-<n>``; None gives a random prefix, so a
            restarted master never reuses an orderId a vehicle still holds.
        allowed_deviation_m: sent as every node's ``allowedDeviationXY`` (a radius in 2.1,
            a circle ``{a, b, theta}`` in 3.0); None leaves it out (the vehicle's own
            tolerance).
        clock: the header clock (aware datetimes), for tests.
    """

    def __init__(self, version: str | ProtocolVersion, manufacturer: str, serial_number: str,
                 order_id_prefix: str | None = None, allowed_deviation_m: float | None = None,
                 clock: Callable[[], datetime] | None = None) -> None:
        self.version = protocol_version(version)
        self.headers = Headers(self.version, manufacturer, serial_number, clock)
        self.prefix = order_id_prefix if order_id_prefix is not None else uuid.uuid4().hex[:8]
        if not isinstance(self.prefix, str) or not self.prefix:
            raise ValueError(f"order_id_prefix must be a non-empty string, got {self.prefix!r}")
        if allowed_deviation_m is not None and (
                not isinstance(allowed_deviation_m, (int, float))
                or not math.isfinite(allowed_deviation_m) or allowed_deviation_m < 0):
            raise ValueError(f"allowed_deviation_m = {allowed_deviation_m!r}; give a distance "
                             ">= 0 in m, or None")
        self.allowed_deviation_m = allowed_deviation_m
        self._orders = 0
        self._instant_count = 0
        self._last_from = 0
        self._stitch = 0
        self.order_id: str | None = None
        self.order_update_id = 0
        self.cancelled = False
        self._nodes: list[RouteNode] = []
        self._edge_ids: list[str] = []
        self._decision = 0  # index of the last base node
        self._sent: dict[int, dict] = {}  # released nodes as first sent, by index
        self._speeds: dict[int, float] = {}  # released edges' limits, by index

    # --- what the vehicle holds ------------------------------------------------------------

    @property
    def route(self) -> Route:
        """The order's route since sequenceId 0 (the base so far, then the horizon)."""
        if self.order_id is None:
            raise ValueError("no order yet; start one with start(route, release_to)")
        return Route(tuple(self._nodes), tuple(self._edge_ids))

    @property
    def decision_index(self) -> int:
        """Route index of the decision point (the last base node)."""
        return self._decision

    def sent_action_ids(self, i: int) -> tuple[str, ...]:
        """The actionIds of route node ``i`` as the vehicle has it: as first sent once the
        node is released (a released node is resent unchanged), else as it will be sent."""
        if i in self._sent:
            return tuple(a["actionId"] for a in self._sent[i]["actions"])
        n = self._nodes[i]
        return tuple(a.action_id or f"{self.order_id}-{2 * i}-{k}-{a.action_type}"
                     for k, a in enumerate(n.actions))

    @property
    def finished(self) -> bool:
        """Whether the whole route is released (no horizon left)."""
        return self.order_id is not None and self._decision == len(self._nodes) - 1

    # --- orders ---------------------------------------------------------------------------

    def start(self, route: Route, release_to: int = 0,
              max_speed_mps: float | Mapping[int, float] | None = None,
              order_id: str | None = None) -> dict:
        """A new order for ``route`` with nodes ``0..release_to`` released.

        The vehicle takes it only when idle, standing within the deviation range of
        ``route.nodes[0]`` (§6.1.4); it refuses a new order while another is active.

        Args:
            max_speed_mps: limit on the released edges (one value, or by edge index).
            order_id: the orderId; None gives ``<prefix>-<n>``.
        """
        if not isinstance(route, Route):
            raise TypeError(f"route must be a Route, got {type(route).__name__}")
        return self._atomic(lambda: self._start(route, release_to, max_speed_mps, order_id))

    def _start(self, route, release_to, max_speed_mps, order_id) -> dict:
        self._orders += 1
        self.order_id = order_id if order_id is not None else f"{self.prefix}-{self._orders}"
        if not isinstance(self.order_id, str) or not self.order_id:
            raise ValueError(f"order_id must be a non-empty string, got {order_id!r}")
        self.order_update_id = 0
        self.cancelled = False
        self._nodes = list(route.nodes)
        self._edge_ids = [route.edge_id(i) for i in range(len(route) - 1)]
        self._sent, self._speeds = {}, {}
        self._decision = 0
        self._release(release_to, max_speed_mps)
        return self._message(0)

    def release(self, release_to: int,
                max_speed_mps: float | Mapping[int, float] | None = None) -> dict | None:
        """The order update that releases the route up to node ``release_to`` (a route index,
        see :attr:`route`), or None for a hold (``release_to`` is the decision point: nothing
        new to release, the vehicle stops at the end of its base).

        Raises:
            ValueError: no active order, or ``release_to`` before the decision point (the
                base cannot be taken back: cancel instead) or past the route's end.
        """
        self._need_order()
        if release_to == self._decision:
            return None

        def update() -> dict:
            self._release(release_to, max_speed_mps)
            return self._update()

        return self._atomic(update)

    def reroute(self, tail: Route, release_to: int = 0,
                max_speed_mps: float | Mapping[int, float] | None = None) -> dict:
        """The order update whose horizon is ``tail`` (which starts at the decision point),
        released up to ``tail.nodes[release_to]``.

        Raises:
            ValueError: ``tail`` does not start at the decision point's node.
        """
        self._need_order()
        if not isinstance(tail, Route):
            raise TypeError(f"tail must be a Route, got {type(tail).__name__}")
        at = self._nodes[self._decision]
        if tail.nodes[0].node_id != at.node_id:
            raise ValueError(f"the new path starts at {tail.nodes[0].node_id!r} but the "
                             f"vehicle's base ends at {at.node_id!r} (the decision point); "
                             "start the path there, or cancel the order")
        if not isinstance(release_to, int) or not 0 <= release_to < len(tail):
            raise ValueError(f"release_to = {release_to!r}: an index into the new path "
                             f"(0..{len(tail) - 1})")
        return self._atomic(lambda: self._reroute(at, tail, release_to, max_speed_mps))

    def _reroute(self, at, tail, release_to, max_speed_mps) -> dict:
        d = self._decision
        self._nodes = self._nodes[:d] + [at] + list(tail.nodes[1:])
        self._edge_ids = self._edge_ids[:d] + [tail.edge_id(i) for i in range(len(tail) - 1)]
        for i in [k for k in self._speeds if k >= d]:
            del self._speeds[i]
        self._release(d + release_to, max_speed_mps)
        return self._update()

    def resend(self) -> dict:
        """The last order message again with a new header (same orderId and orderUpdateId:
        a vehicle that has it ignores it, one that missed it takes it)."""
        self._need_order()
        return self._message(self._last_from, new_update=False)

    # --- instant actions ------------------------------------------------------------------

    def _instant(self, action_type: str, parameters: list[dict] | None = None) -> dict:
        self._instant_count += 1
        action = {"actionId": f"{self.prefix}-ia-{self._instant_count}", "actionType": action_type,
                  "blockingType": "NONE"}
        if parameters:
            action["actionParameters"] = parameters
        return instant_actions_message(self.headers, [action])

    def cancel(self) -> dict:
        """``cancelOrder`` (3.0: with the orderId): the vehicle stops as soon as it can and
        drops its order; the next order is a new one (:meth:`start`)."""
        self._need_order()
        params = ([{"key": "orderId", "value": self.order_id}] if self.version.major >= 3
                  else None)
        self.cancelled = True
        return self._instant("cancelOrder", params)

    def pause(self) -> dict:
        """``startPause``: the vehicle stops where it is and keeps its order."""
        return self._instant("startPause")

    def resume(self) -> dict:
        """``stopPause``: the vehicle goes on with its order."""
        return self._instant("stopPause")

    # --- inside ---------------------------------------------------------------------------

    def _atomic(self, build: Callable[[], dict]) -> dict:
        """``build()``, or on any error this builder as it was before (nothing half-done)."""
        saved = {k: (v.copy() if isinstance(v, (list, dict)) else v)
                 for k, v in self.__dict__.items()}
        try:
            return build()
        except BaseException:
            self.__dict__.clear()
            self.__dict__.update(saved)
            raise

    def _need_order(self) -> None:
        if self.order_id is None:
            raise ValueError("no order yet; start one with start(route, release_to)")
        if self.cancelled:
            raise ValueError(f"order {self.order_id} was cancelled (an update would be refused "
                             "as ORDER_UPDATE_FOLLOWING_CANCEL); start a new order")

    def _release(self, release_to: int, max_speed) -> None:
        if isinstance(release_to, bool) or not isinstance(release_to, int):
            raise TypeError(f"release_to must be a route index (int), got {release_to!r}")
        if release_to < self._decision:
            raise ValueError(f"release_to = {release_to} is before the decision point "
                             f"{self._decision}: a released base cannot be taken back "
                             "(VDA 5050 §6.1.2); cancel the order to stop sooner")
        if release_to >= len(self._nodes):
            raise ValueError(f"release_to = {release_to} is past the route's last node "
                             f"{len(self._nodes) - 1}")
        new_edges = range(self._decision, release_to)
        if isinstance(max_speed, Mapping):
            for i, s in max_speed.items():
                if i not in new_edges:
                    raise ValueError(f"max_speed_mps for edge {i}: only the edges released "
                                     f"now ({list(new_edges)}) can get a limit")
                self._speeds[i] = _speed(s, f"max_speed_mps[{i}]")
        elif max_speed is not None:
            s = _speed(max_speed, "max_speed_mps")
            for i in new_edges:
                self._speeds[i] = s
        self._decision = release_to

    def _update(self) -> dict:
        self.order_update_id += 1
        return self._message(self._stitch)

    def _node(self, i: int) -> dict:
        if i in self._sent:
            return self._sent[i]
        n = self._nodes[i]
        pos: dict[str, Any] = {"x": float(n.x_m), "y": float(n.y_m), "mapId": n.map_id}
        if n.theta_rad is not None:
            pos["theta"] = float(n.theta_rad)
        d = self.allowed_deviation_m
        if d is not None:
            pos["allowedDeviationXY"] = ({"a": float(d), "b": float(d), "theta": 0.0}
                                         if self.version.deviation_is_ellipse else float(d))
        actions = []
        for k, a in enumerate(n.actions):
            action_id = a.action_id or f"{self.order_id}-{2 * i}-{k}-{a.action_type}"
            act: dict[str, Any] = {"actionId": action_id, "actionType": a.action_type,
                                   "blockingType": a.blocking_type}
            if a.blocking_type == "SINGLE" and self.version.major < 3:
                raise ValueError(f"node {n.node_id}: blocking type 'SINGLE' is VDA 5050 3.0 "
                                 "only; use 'HARD' for 2.1")
            if a.parameters:
                act["actionParameters"] = [{"key": key, "value": v} for key, v in a.parameters]
            actions.append(act)
        out = {"nodeId": n.node_id, "sequenceId": 2 * i, "released": i <= self._decision,
               "nodePosition": pos, "actions": actions}
        if out["released"]:
            self._sent[i] = out  # the decision point is resent exactly as first sent
        return out

    def _edge(self, i: int) -> dict:
        out: dict[str, Any] = {"edgeId": self._edge_ids[i], "sequenceId": 2 * i + 1,
                               "released": i + 1 <= self._decision, "actions": []}
        if self.version.edge_has_node_ids:
            out["startNodeId"] = self._nodes[i].node_id
            out["endNodeId"] = self._nodes[i + 1].node_id
        if i in self._speeds and out["released"]:
            out[self.version.edge_max_speed] = self._speeds[i]
        return out

    def _message(self, first: int, new_update: bool = True) -> dict:
        if new_update:
            self._last_from = first
        message = {
            **self.headers.next("order"),
            "orderId": self.order_id,
            "orderUpdateId": self.order_update_id,
            "nodes": [self._node(i) for i in range(first, len(self._nodes))],
            "edges": [self._edge(i) for i in range(first, len(self._nodes) - 1)],
        }
        self._stitch = self._decision
        validate(message, "order", self.version)
        return copy.deepcopy(message)
