"""The mock vehicle's actions (pure): node actions ``pick`` and ``drop``, instant actions, the
load it carries and its factsheet. :class:`VehicleActions` is the base class of
:class:`~.vehicle.MockVehicle`, which keeps orders, driving and the messages.

Node actions (§6.2.2 and §6.2.3 in 3.0; §6.12 and §6.8 in 2.1): an order's actions are
'WAITING' until their node is reached, then run one at a time in order: 'INITIALIZING' for the
first quarter of their time (the lift), 'RUNNING' for the rest (``pick_s``, ``drop_s``), then
'FINISHED'. No driving while a 'SOFT' or 'HARD' one waits or runs. A pick loads (``loads`` in
the state: the pick's ``loadType`` and ``loadId`` parameters), a drop unloads. A pick while it
carries a load, or a drop with none, is 'FAILED' at once with the reason in the action's
result and an error (2.1 ``pickFailed`` / ``dropFailed``, 3.0 ``PICK_FAILED`` /
``DROP_FAILED``, level WARNING, until the next order is accepted; "failed pick operations
should correspond with an error"). A pause pauses them ('PAUSED'; 2.1 has no such status and
reports 'RUNNING').

Instant actions: ``cancelOrder`` (stops at once, drops nodes, edges and waiting actions,
keeps orderId and orderUpdateId; 'FAILED' with 'NO_ORDER_TO_CANCEL' when there is no active
order, §6.1.3 [§6.6.3]), ``startPause``/``stopPause`` (``paused``; actions pause too),
``stateRequest``, ``factsheetRequest`` (:attr:`VehicleActions.factsheet_due`: the runner then
publishes :meth:`VehicleActions.factsheet_message`, retained), and in 3.0
``clearInstantActions``; any other is 'FAILED' (3.0 also reports 'INVALID_INSTANT_ACTION').
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .factsheet import factsheet_message
from .orders import NODE_ACTION_TYPES

__all__ = ["DONE", "INSTANT_ACTION_TYPES", "VehicleAction", "VehicleActions"]

DONE = ("FINISHED", "FAILED")
MAX_INSTANT_STATES = 200  # instant action states kept (3.0 keeps them until cleared)
INSTANT_ACTION_TYPES = ("cancelOrder", "startPause", "stopPause", "stateRequest",
                        "factsheetRequest")
_INIT_SHARE = 0.25  # of a pick's or drop's time spent INITIALIZING


@dataclass
class VehicleAction:
    """One action the vehicle holds; ``remaining_s`` of its ``duration_s`` still to run."""

    action_id: str
    action_type: str
    blocking: str
    status: str
    remaining_s: float
    instant: bool = False
    parameters: dict = field(default_factory=dict)
    duration_s: float = 0.0
    result: str = ""


class VehicleActions:
    """Action handling of :class:`~.vehicle.MockVehicle` (see the module doc). The subclass
    sets ``version``, ``headers``, ``paused``, ``driving``, ``cancelled``, ``order_id``,
    ``speed_mps``, ``pick_s``, ``drop_s``, ``length_m``, ``width_m``, ``series``,
    ``state_period_s``, ``load``, ``_actions``, ``_instant``, ``_queue``, ``_errors``, and
    has ``idle``, ``_refuse`` and ``_clear_order``."""

    factsheet_due = False  # a factsheetRequest came: publish the factsheet

    def _duration(self, kind: str) -> float:
        return {"pick": self.pick_s, "drop": self.drop_s}.get(kind, 0.0)

    def _order_action(self, a: Mapping[str, Any]) -> VehicleAction:
        """A node action of a received order, 'WAITING'."""
        params = {p["key"]: p["value"] for p in a.get("actionParameters", ())}
        d = self._duration(a["actionType"])
        return VehicleAction(a["actionId"], a["actionType"], a["blockingType"], "WAITING", d,
                             parameters=params, duration_s=d)

    def _unsupported_action(self, message) -> tuple[str, str] | None:
        for kind in ("nodes", "edges"):
            for i, item in enumerate(message[kind]):
                for a in item["actions"]:
                    if kind == "edges" or a["actionType"] not in NODE_ACTION_TYPES:
                        where = "an edge" if kind == "edges" else "a node"
                        return a["actionId"], (
                            f"{kind}[{i}]: action {a['actionType']!r} on {where}; this "
                            f"vehicle performs {list(NODE_ACTION_TYPES)} on nodes only")
        return None

    # --- instant actions ------------------------------------------------------------------

    def _instant_action(self, a: Mapping[str, Any]) -> None:
        kind, action_id = a["actionType"], a["actionId"]
        act = VehicleAction(action_id, kind, a["blockingType"], "RUNNING", 0.0, instant=True)
        store = self._instant if self.version.instant_actions_apart else self._actions
        store[action_id] = act
        self._trim(store)
        params = {p["key"]: p["value"] for p in a.get("actionParameters", ())}
        if kind == "cancelOrder":
            wanted = params.get("orderId")
            if self.idle or self.cancelled or (wanted is not None and wanted != self.order_id):
                act.status = "FAILED"
                self._refuse("NO_ORDER_TO_CANCEL", {}, "instantActions",
                             "no active order to cancel" if wanted is None or self.idle
                             else f"order {wanted} is not the active one ({self.order_id})",
                             action_id=action_id)
                return
            self._clear_order()
            self.cancelled = True
        elif kind == "startPause":
            self.paused, self.driving = True, False
            for x in self._actions.values():
                if x.status in ("INITIALIZING", "RUNNING") and not x.instant:
                    x.status = "PAUSED"
        elif kind == "stopPause":
            self.paused = False
            for x in self._actions.values():
                if x.status == "PAUSED":
                    x.status = "RUNNING"
        elif kind == "factsheetRequest":
            self.factsheet_due = True
        elif kind == "clearInstantActions" and self.version.instant_actions_apart:
            for k in [k for k, x in self._instant.items() if x.status in DONE]:
                del self._instant[k]
            self._instant[action_id] = act
        elif kind != "stateRequest":
            act.status = "FAILED"
            self._refuse("INVALID_INSTANT_ACTION", {}, "instantActions",
                         f"instant action {kind!r} is not supported; this vehicle does "
                         f"{', '.join(INSTANT_ACTION_TYPES)}", action_id=action_id)
            return
        act.status = "FINISHED"
        self._errors = [(c, e) for c, e in self._errors if c != "instant"]

    @staticmethod
    def _trim(store: dict[str, VehicleAction]) -> None:
        for k in [k for k, a in store.items() if a.status in DONE][
                : max(0, len(store) - MAX_INSTANT_STATES)]:
            del store[k]

    def _action_state(self, a: VehicleAction) -> dict:
        status = a.status
        if status not in self.version.action_statuses:  # 2.1's schema has no PAUSED
            status = "RUNNING"
        out = {"actionId": a.action_id, "actionType": a.action_type, "actionStatus": status}
        if a.result:
            out[self.version.action_result_field] = a.result
        return out

    # --- node actions ---------------------------------------------------------------------

    def _blocked(self) -> bool:
        """Whether a triggered SOFT or HARD action keeps the vehicle from driving."""
        return any(self._actions[k].blocking in ("SOFT", "HARD") for k in self._queue)

    def _work(self, t: float, until_unblocked: bool = False) -> float:
        """Run the triggered actions for ``t`` s, one at a time; the time left."""
        for _ in range(len(self._queue) + 1):
            if t <= 1e-9 or not self._queue or (until_unblocked and not self._blocked()):
                break
            a = self._actions[self._queue[0]]
            if a.status == "WAITING" and not self._can_start(a):
                self._queue.pop(0)
                continue
            use = min(t, a.remaining_s)
            a.remaining_s -= use
            t -= use
            a.status = "INITIALIZING" if a.remaining_s > (1 - _INIT_SHARE) * a.duration_s \
                else "RUNNING"
            if a.remaining_s <= 1e-9:
                self._finish(a)
                self._queue.pop(0)
        return t

    def _can_start(self, a: VehicleAction) -> bool:
        """Whether a pick or drop can start now; if not it FAILED (with an error)."""
        why = ""
        if a.action_type == "pick" and self.load is not None:
            why = f"it already carries a load ({_describe(self.load)}); drop it first"
        elif a.action_type == "drop" and self.load is None:
            why = "it carries no load to drop"
        if not why:
            return True
        a.status, a.result = "FAILED", why
        kind = a.action_type.upper() + "_FAILED" if self.version.major >= 3 else \
            a.action_type + "Failed"
        error = {"errorType": kind,
                 "errorLevel": "WARNING", "errorDescription": f"{a.action_type} failed: {why}",
                 "errorReferences": [{"referenceKey": "actionId",
                                      "referenceValue": a.action_id}]}
        self._errors.append(("order", error))
        return False

    def _finish(self, a: VehicleAction) -> None:
        a.status = "FINISHED"
        if a.action_type == "pick":
            self.load = {k: str(a.parameters[k]) for k in ("loadId", "loadType")
                         if k in a.parameters}
            a.result = f"picked {_describe(self.load)}"
        elif a.action_type == "drop":
            a.result, self.load = f"dropped {_describe(self.load)}", None

    # --- factsheet ------------------------------------------------------------------------

    def factsheet_message(self) -> dict:
        """The vehicle's ``factsheet`` (validated); clears :attr:`factsheet_due`."""
        self.factsheet_due = False
        return factsheet_message(self.headers, series=self.series, speed_mps=self.speed_mps,
                                 length_m=self.length_m, width_m=self.width_m,
                                 pick_s=self.pick_s, drop_s=self.drop_s,
                                 state_period_s=self.state_period_s)


def _describe(load: Mapping[str, str] | None) -> str:
    if not load:
        return "a load"
    return " ".join(f"{k} {v}" for k, v in load.items())
