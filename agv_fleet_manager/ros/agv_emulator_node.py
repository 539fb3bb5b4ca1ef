"""The ``agv_emulator`` node: many emulated AGVs in one process, each reporting at its own rate
with jitter from a random phase (wall clock by default), not in step with the planner, and
faults per AGV (issue 15 item 6). Logic: :class:`agv_fleet_manager.sim.emulator.Emulator`
with the mock AGV's motion (:class:`~agv_fleet_manager.ros.mock_vehicle.MockAgv`); its
parameters: :data:`agv_fleet_manager.ros.emulator_config.EMULATOR_PARAMS`.

Publishes ``/agv/<id>/state``; subscribes ``/agv/<id>/route_command`` and, with
``watch_planner``, ``/planner/status`` and ``/diagnostics``, which it relays. One timer
(``tick_hz``) sends whatever is due; another (``check_hz``) checks the true bodies against
each other (independent of the planner). Several processes: give each its own node name
(``-r __node:=agv_emulator_2``) and its own ``agv_ids``.

JSON lines on stdout: ``ready``, ``status``, ``diagnostics``, ``command`` (with
``emit_commands``), ``ok`` (a stdin command done, with what happened), ``report``,
``truth``, ``error``. With ``truth_file``, every body's true pose at each instant
``k * truth_every_s`` of the clock goes to that file (exact: see
:meth:`~agv_fleet_manager.sim.emulator.Emulator.truth_grid`), so that the true bodies of
several emulator processes can be checked against each other. JSON lines on stdin (``agv``
omitted: every AGV):
``{"cmd": "fault", "agv": "agv01", "drop": 0.5, "delay_s": 1.0}`` (merged into its faults;
``jump`` and ``share_id`` take ``[x, y]`` or ``"random"``), ``{"cmd": "clear", "agv": ...}``,
``{"cmd": "rate", "agv": ..., "rate_hz": 1.0, "jitter": 0.2}``,
``{"cmd": "report", "reset": false, "samples": false}`` (``samples``: every latency sample
too), ``{"cmd": "truth"}``, ``{"cmd": "quit"}``; an ``id``
is echoed back. Faults can also be set through the ``faults`` parameter (replaces all).
"""

from __future__ import annotations

import json
import queue
import sys
import threading

import numpy as np
import rclpy
from agv_fleet_msgs.msg import AgvState, PlannerStatus, RouteCommand
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.node import Node

from ..core.cells import CellGraph
from ..core.plant import load_plant
from ..sim.emulator import Emulator
from . import _node, convert, qos
from .config import resolve_plant_file
from .emulator_config import EMULATOR_PARAMS, EmulatorConfig, emulator_config_from_params
from .mock_vehicle import MockAgv

LIVE_PARAMS = ("faults", "rate_hz", "agv_rates", "jitter")


class AgvEmulatorNode(Node):
    def __init__(self, node_name: str = "agv_emulator", out=None, **kwargs):
        super().__init__(node_name, **kwargs)
        vals = _node.declare(self, EMULATOR_PARAMS)
        plant = load_plant(resolve_plant_file(vals["plant_file"]))
        self._fleet_ids = [f.agv_id for f in plant.fleet]
        cfg = self.cfg = emulator_config_from_params(vals, self._fleet_ids)
        cells = CellGraph(plant, plant.params.speed_mps * 1.0)  # as the mock AGVs cut it
        starts = self._starts(plant, cells, cfg)
        now = self._now_s()
        self.emu = Emulator(cells, starts, plant.params.speed_mps, MockAgv,
                            dict(cfg.rates_hz), cfg.jitter, plant.params.safety_distance_m,
                            {a: plant.footprint(a) for a in starts}, now, cfg.seed)
        for agv, changes in cfg.faults:
            self.emu.set_faults(agv, changes, now)
        if cfg.truth_file:
            self._truth = open(cfg.truth_file, "w", encoding="utf-8")  # noqa: SIM115
            self._truth_keys: list[str] | None = None
            self.emu.truth_grid(cfg.truth_every_s, self._write_truth, now)
        self._out = out or sys.stdout
        self._lock = threading.Lock()
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._last_refusal: dict[str, str] = {}
        self._make_entities(cfg)
        self.add_on_set_parameters_callback(self._validate_params)
        self.add_post_set_parameters_callback(self._apply_params)
        threading.Thread(target=self._read_stdin, name="emulator-stdin", daemon=True).start()
        self.emit({"event": "ready", "agvs": len(starts), "t": now})
        self.get_logger().info(f"emulating {len(starts)} AGVs on plant {plant.name!r} at "
                               f"{sorted(set(dict(cfg.rates_hz).values()))} Hz, jitter "
                               f"{cfg.jitter}; faults: {[a for a, _ in cfg.faults]}")

    @staticmethod
    def _starts(plant, cells: CellGraph, cfg: EmulatorConfig) -> dict[str, int]:
        fleet = {f.agv_id: f for f in plant.fleet}
        out = {}
        for i, a in enumerate(cfg.agv_ids):
            if cfg.start_nodes:
                node = cfg.start_nodes[i]
                if node not in cells.node_cell:
                    raise ValueError(f"parameter 'start_nodes': {node!r} (AGV {a}) is not a "
                                     f"node of plant {plant.name!r}")
                out[a] = cells.node_cell[node]
            elif a in fleet:
                out[a] = cells.nearest_cell(*plant.start_xy(fleet[a]))[0]
            else:
                raise ValueError(f"AGV {a!r} has no start: set parameter 'start_nodes' or add "
                                 "it to the plant file's fleet section")
        return out

    def _make_entities(self, cfg: EmulatorConfig) -> None:
        quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)
        quiet_sub = SubscriptionEventCallbacks(use_default_callbacks=False)
        p = cfg.agv_topic_prefix
        self._pubs = {a: self.create_publisher(AgvState, qos.state_topic(p, a),
                                               qos.state_writer_qos(), event_callbacks=quiet_pub)
                      for a in cfg.agv_ids}
        for a in cfg.agv_ids:
            self.create_subscription(RouteCommand, qos.command_topic(p, a),
                                     lambda m, info, a=a: self._on_command(m, info, a),
                                     qos.command_qos(), event_callbacks=quiet_sub)
        if cfg.watch_planner:
            self.create_subscription(PlannerStatus, qos.STATUS_TOPIC, self._on_status,
                                     qos.status_qos())
            self.create_subscription(DiagnosticArray, qos.DIAGNOSTICS_TOPIC, self._on_diag,
                                     qos.diagnostics_qos())
        self.create_timer(1.0 / cfg.tick_hz, self._tick)
        if cfg.check_hz > 0:
            self.create_timer(1.0 / cfg.check_hz, lambda: self.emu.check(self._now_s()))

    def _write_truth(self, t: float, keys, xy, yaw) -> None:
        """One grid instant of the truth file: ``{"t": t, "v": [x, y, yaw, x, y, yaw, ...]}``
        in the order of the last line that had ``"k"`` (the bodies' keys: given whenever
        they change)."""
        row = {"t": round(t, 6)}
        if keys != self._truth_keys:
            self._truth_keys = row["k"] = list(keys)
        row["v"] = np.round(np.column_stack([xy, yaw]), 4).ravel().tolist()
        self._truth.write(json.dumps(row) + "\n")
        self._truth.flush()

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def emit(self, obj: dict) -> None:
        with self._lock:
            self._out.write(json.dumps(_node.json_clean(obj)) + "\n")
            self._out.flush()

    # -- callbacks (executor thread) ------------------------------------------------------

    def _tick(self) -> None:
        """Do the stdin commands that came in, then send every state that is due."""
        while True:
            try:
                c = self._inbox.get_nowait()
            except queue.Empty:
                break
            self._do(c)
        frame = self.cfg.frame_id
        for st in self.emu.due(self._now_s()):
            self._pubs[st.agv_id].publish(convert.agv_state_msg(st, frame))

    def _on_command(self, msg: RouteCommand, info, a: str) -> None:
        """Hand a route command to its AGV (the emulator measures its latency)."""
        now = self._now_s()
        dds = info.get("received_timestamp") if isinstance(info, dict) else None
        spec = convert.command_spec_from_msg(msg)
        why = self.emu.on_command(a, spec, now, dds * 1e-9 if dds else None)
        if why not in ("", "ignored") and self._last_refusal.get(a) != why[:40]:
            self._last_refusal[a] = why[:40]
            self.get_logger().warning(f"{a}: refused route command {msg.plan_id}: {why}")
        if self.cfg.emit_commands:
            self.emit({"event": "command", "agv": a, "t": now, "plan_id": msg.plan_id,
                       "stamp": spec.stamp_s, "hold": msg.hold, "result": why,
                       "cells": [w.cell for w in spec.waypoints]})

    def _on_status(self, m: PlannerStatus) -> None:
        """Relay the planner's status; pair its input stamps with our sends."""
        now = self._now_s()
        stale = list(m.stale_agvs)
        self.emu.metrics.status(m.cycle, m.backend, m.cycle_instant_s, m.input_agvs,
                                m.input_state_stamps_s, stale, now)
        self.emit({"event": "status", "t": convert.time_to_s(m.header.stamp), "recv": now,
                   "cycle": m.cycle, "backend": m.backend, "instant": m.cycle_instant_s,
                   "feasible": m.feasible, "fallback": m.fallback, "stale": stale,
                   "agv_count": m.agv_count, "solve_time_s": m.solve_time_s,
                   "without_task": sum(1 for k in m.input_task_ids if not k),
                   "message": m.message})

    def _on_diag(self, m: DiagnosticArray) -> None:
        for s in m.status:
            level = int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else \
                int(s.level)
            values = {kv.key: kv.value for kv in s.values}
            try:
                self.emu.metrics.due(int(values["cycle"]), float(values["cycle_due_s"]))
            except (KeyError, ValueError):
                pass  # not a planner's cycle diagnostics
            self.emit({"event": "diagnostics", "name": s.name, "level": level,
                       "message": s.message, "values": values})

    # -- commands (stdin thread reads, executor thread does) ------------------------------

    def _read_stdin(self) -> None:
        for line in sys.stdin:
            line = line.strip()
            if not line:
                continue
            try:
                c = json.loads(line)
                if not isinstance(c, dict):
                    raise ValueError("a command is a JSON object with 'cmd'")
                self._inbox.put(c)
            except ValueError as exc:
                self.emit({"event": "error", "line": line[:200], "error": str(exc)})

    def _do(self, c: dict) -> None:
        kind, agv, now = c.get("cmd"), c.get("agv"), self._now_s()
        extra = {k: v for k, v in c.items() if k not in ("cmd", "agv", "id")}
        try:
            if kind == "fault":
                done = self.emu.set_faults(agv, extra, now)
            elif kind == "clear":
                done = self.emu.clear(agv, now) or []
            elif kind == "rate":
                self.emu.set_rate(agv, extra.get("rate_hz"), extra.get("jitter"))
                done = []
            elif kind == "report":
                self.emit({"event": "report", "id": c.get("id"), **self.emu.metrics.report(
                    now, samples=bool(extra.get("samples")))})
                if extra.get("reset"):
                    self.emu.metrics.reset(now)
                return
            elif kind == "truth":
                keys, xy, yaw = self.emu.true_xy(now)
                self.emit({"event": "truth", "id": c.get("id"), "t": now, "poses": {
                    k: [float(xy[i, 0]), float(xy[i, 1]), float(yaw[i])]
                    for i, k in enumerate(keys)}})
                return
            elif kind == "quit":
                rclpy.try_shutdown()
                return
            else:
                raise ValueError(f"unknown cmd {kind!r}; use fault, clear, rate, report, "
                                 "truth, quit")
        except (KeyError, TypeError, ValueError) as exc:
            self.emit({"event": "error", "id": c.get("id"), "line": json.dumps(c)[:200],
                       "error": f"{type(exc).__name__}: {exc}"})
            return
        self.emit({"event": "ok", "id": c.get("id"), "cmd": kind, "agv": agv, "t": now,
                   "done": done})

    # -- parameters -----------------------------------------------------------------------

    def _validate_params(self, params) -> SetParametersResult:
        """Refuse a change that would not give a valid config."""
        vals = _node.values(self, EMULATOR_PARAMS)
        for p in params:
            if p.name in vals:
                vals[p.name] = list(p.value) if isinstance(p.value, (list, tuple)) else p.value
        try:
            emulator_config_from_params(vals, self._fleet_ids)
        except (TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_params(self, params) -> None:
        """New faults replace all; new rates and jitter apply from each AGV's next report."""
        cfg = self.cfg = emulator_config_from_params(_node.values(self, EMULATOR_PARAMS),
                                                     self._fleet_ids)
        names = {p.name for p in params}
        now = self._now_s()
        if "faults" in names:
            self.emu.clear(None, now)
            for agv, changes in cfg.faults:
                self.emu.set_faults(agv, changes, now)
        if names & {"rate_hz", "agv_rates", "jitter"}:
            for a, hz in cfg.rates_hz:
                self.emu.set_rate(a, hz, cfg.jitter)


def main(args=None) -> int:
    return _node.run(AgvEmulatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
