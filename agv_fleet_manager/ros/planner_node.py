"""The ``planner`` node: AGV states and tasks in, one timed route per AGV out, every period.

Wiring only: the brain is :class:`agv_fleet_manager.control.fleet.FleetManager` (route
progress, coordination, the cycle with its deadline and fallbacks), the same object the
simulator and bag replay drive. Threads: the executor (``rclpy.spin``, main
thread) runs subscriptions, the timer (sim time) and parameter callbacks, all short. On wall
time a clock thread of its own, not the executor's timer, marks each cycle's instant (an
rclpy timer waits behind a thousand state callbacks). The timer or the clock only
hands the cycle's instant to the *cycle thread*, which runs
:class:`~agv_fleet_manager.control.report_cycle.ReportCycle` (a short bounded wait for the
AGVs' states of that instant; the plan's instant, ahead of it when the clock runs on; the
fleet manager's cycle with the controller on a worker with a deadline; the commands) and
publishes commands, status and diagnostics.

Topics (``/agv`` is ``agv_topic_prefix``): subscribes ``/agv/<id>/state`` (AgvState) and
``/tasks`` (Task); publishes ``/agv/<id>/route_command`` (RouteCommand),
``/planner/status`` (PlannerStatus), ``/tasks/status`` (TaskStatus: one message per answer
and per transition of each task) and ``/diagnostics`` (DiagnosticArray). Services:
``/planner/submit_tasks`` (SubmitTasks: one answer per task, in order) and
``/planner/cancel_task`` (CancelTask). Tasks without ``agv_id`` are transport orders: the
task desk (:class:`~agv_fleet_manager.control.task_desk.TaskDesk`) assigns them. QoS: see
:mod:`agv_fleet_manager.ros`.

Parameters: :data:`agv_fleet_manager.control.params.PLANNER_PARAMS` (``solver`` — any
registered backend, ``NAME+split`` too, or ``conventional`` —, ``backend_options``,
``split_workers``, ``time_limit_s``, ``deadline_s``, ``stale_after_s``, ``detours`` and the
coordination settings, ... may change while running; a change is validated first and
refused with the reason).
"""

from __future__ import annotations

import re
import threading
import time
from dataclasses import replace

from agv_fleet_msgs.msg import AgvState, PlannerStatus, RouteCommand, Task, TaskStatus
from agv_fleet_msgs.srv import CancelTask, SubmitTasks
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from ..control.collector import collector_paused, freeze_long_lived
from ..control.factory import make_fleet_manager, planner_controller
from ..control.messages import InputProblem, executed_working_rate
from ..control.optimising import OptimisingController
from ..control.report_cycle import ReportCycle
from ..control.task_board import TaskEvent, TaskState, TransitionError
from ..control.task_desk import TaskDesk
from ..core.cells import CellGraph
from ..core.plant import load_plant
from ..core.routes import RouteDatabase
from ..solvers.registry import get_backend
from . import _node, convert, qos
from .cdr import route_command_cdr
from .config import (
    PLANNER_PARAMS,
    PlannerNodeConfig,
    planner_config_from_params,
    resolve_plant_file,
    solver_refusal,
)
from .executor import BatchingExecutor, Gate, auto_batch_s


class ProblemLog:
    """Bad inputs since the last cycle (for the status) and a log throttle per (kind, AGV)."""

    def __init__(self, logger, every_s: float = 10.0):
        self.logger = logger
        self.every_s = every_s
        self._last: dict[tuple[str, str], float] = {}
        self._pending: dict[tuple[str, str], InputProblem] = {}
        self._lock = threading.Lock()
        self.total = 0

    def add(self, p: InputProblem) -> None:
        key = (p.kind, p.agv_id)
        now = time.monotonic()
        with self._lock:
            self.total += 1
            self._pending[key] = p
            log = now - self._last.get(key, -1e9) >= self.every_s
            if log:
                self._last[key] = now
        if log:
            self.logger.warning(f"bad input ({p.kind}) for {p.agv_id}: {p.detail}")

    def take(self) -> list[InputProblem]:
        with self._lock:
            out, self._pending = list(self._pending.values()), {}
            return out


class PlannerNode(Node):
    """Args:
        controller_factory: ``f(name, config) -> controller`` (anything with
            ``plan(FleetSnapshot) -> Plan`` and ``name``); default: :func:`make_controller`.
            Tests inject one.
        node_name, kwargs: passed to :class:`rclpy.node.Node`.
    """

    def __init__(self, controller_factory=None, node_name: str = "planner", **kwargs):
        super().__init__(node_name, **kwargs)
        values = _node.declare(self, PLANNER_PARAMS)
        self.plant = load_plant(resolve_plant_file(values["plant_file"]))
        self._fleet_ids = [f.agv_id for f in self.plant.fleet]
        cfg = planner_config_from_params(values, self.plant.params, self._fleet_ids)
        self.cfg: PlannerNodeConfig = cfg
        self.cells = CellGraph(self.plant, cfg.planning.cell_length_m)
        self.routes = RouteDatabase(self.cells)
        self._factory = controller_factory or self._make_controller
        why = solver_refusal(cfg.solver)
        if why:
            self.get_logger().error(f"{why}; each cycle will use the backup solver "
                                    f"{cfg.backup_solver!r}")
        self.manager = make_fleet_manager(cfg, self.plant, self.cells, self.routes,
                                          self._factory(cfg.solver, cfg))
        self.tracker = self.manager.tracker
        self.desk = TaskDesk(self.manager)
        self.reporter = ReportCycle(self.manager, self.desk)
        self.problems = ProblemLog(self.get_logger())
        self._task_pub_lock = threading.Lock()
        prefix = cfg.agv_topic_prefix
        self._cmd_pubs = {a: self.create_publisher(RouteCommand, qos.command_topic(prefix, a),
                                                   qos.command_qos()) for a in cfg.agv_ids}
        self._status_pub = self.create_publisher(
            PlannerStatus, qos.STATUS_TOPIC, qos.status_qos())
        self._diag_pub = self.create_publisher(DiagnosticArray, qos.DIAGNOSTICS_TOPIC,
                                               qos.diagnostics_qos())
        depth = qos.state_queue_depth(len(cfg.agv_ids), values["state_queue_depth"])
        for a in cfg.agv_ids:
            self.create_subscription(AgvState, qos.state_topic(prefix, a),
                                     lambda m, a=a: self._on_state(m, a),
                                     qos.state_latest_reader_qos(depth))
        self.create_subscription(Task, qos.TASK_TOPIC, self._on_task, qos.task_qos())
        self._task_status_pub = self.create_publisher(TaskStatus, qos.TASK_STATUS_TOPIC,
                                                      qos.task_status_qos())
        self.create_service(SubmitTasks, qos.SUBMIT_TASKS_SERVICE, self._on_submit_tasks)
        self.create_service(CancelTask, qos.CANCEL_TASK_SERVICE, self._on_cancel_task)
        self._state_topic_re = re.compile(re.escape(prefix) + r"/([^/]+)/state$")
        self.add_on_set_parameters_callback(self._validate_params)
        self.add_post_set_parameters_callback(self._apply_params)

        self._batch_s = auto_batch_s(len(cfg.agv_ids), values["executor_batch_s"])
        # On wall time the executor holds while a cycle plans and publishes (see
        # .executor); on sim time it must not: the clock's own callback would wait too.
        self._gate = None if self.get_parameter("use_sim_time").value else Gate()
        freeze_long_lived()  # the plant and the fleet's tables: never scanned again
        self._overruns = 0
        self._due: float | None = None
        self._late = 0.0  # how late the last cycle woke after its instant (s; 0 on sim time)
        self._wake = threading.Event()
        self._busy = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._cycle_loop, name="planner-cycle",
                                        daemon=True)
        self._thread.start()
        if self._gate is None:  # sim time: the ROS clock's timer (lockstep: /clock)
            self._timer = self.create_timer(cfg.planning.period_s, self._on_timer)
        else:  # wall time: a clock of its own, not behind the executor's callbacks
            threading.Thread(target=self._clock_loop, args=(cfg.planning.period_s,),
                             name="planner-clock", daemon=True).start()
        self._publish_status(self._now_s(), 0, "", 0.0, 0.0, True, "", 0.0, 0, [],
                             f"started: {len(cfg.agv_ids)} AGVs, solver {cfg.solver}, period "
                             f"{cfg.planning.period_s} s; waiting for the first cycle")
        self.get_logger().info(
            f"planning for {list(cfg.agv_ids)} on plant {self.plant.name!r} every "
            f"{cfg.planning.period_s} s (horizon {cfg.planning.horizon_s} s, solver "
            f"{cfg.solver}, deadline {cfg.deadline_s} s)")

    def make_executor(self) -> BatchingExecutor:
        """The executor :func:`main` spins this node with (see :mod:`.executor`)."""
        return BatchingExecutor(self._batch_s, self._gate)

    # -- controllers ----------------------------------------------------------------------

    def _make_controller(self, name: str, cfg: PlannerNodeConfig):
        return planner_controller(name, cfg, self.plant, self.cells)

    # -- callbacks (executor thread) ------------------------------------------------------

    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_state(self, msg: AgvState, topic_agv: str) -> None:
        """Take an AGV's state; a bad one is reported, never fatal."""
        try:
            report = convert.state_report_from_msg(msg)
        except (TypeError, ValueError) as exc:
            self.problems.add(InputProblem("malformed", topic_agv, f"cannot read: {exc}"))
            return
        now = self._now_s()  # 0: on sim time before the first /clock: no judge of stamps
        p = self.manager.report_state(report, topic_agv, now_s=now if now > 0 else None)
        if p is not None:
            self.problems.add(p)
            if p.kind == "agv_error":
                self._send_holds()

    def _send_holds(self) -> None:
        """The out-of-cycle holds an AGV's stop called for (control.hazard), sent at once."""
        holds = self.manager.take_holds()
        for c in holds:
            pub = self._cmd_pubs.get(c.agv_id)
            if pub is not None:
                pub.publish(route_command_cdr(c))
        if holds:
            self.get_logger().warning(
                f"an AGV stopped (STATUS_ERROR): held at once {len(holds)} AGV(s) whose "
                f"commands came near it: {', '.join(c.agv_id for c in holds[:10])}")

    def _submit(self, msg: Task) -> TaskEvent:
        ev = self.desk.submit(convert.task_spec_from_msg(msg), self._now_s())
        if ev.state == TaskState.REJECTED:
            self.problems.add(InputProblem("bad_task", msg.agv_id or "?",
                                           f"task {ev.task_id!r} rejected: {ev.reason}"))
        return ev

    def _on_task(self, msg: Task) -> None:
        """Submit a task to the desk; its answer and lifecycle go out on /tasks/status."""
        ev = self._submit(msg)
        if ev.state == TaskState.ACCEPTED and not ev.reason:
            self.get_logger().info(f"task {msg.task_id!r} accepted"
                                   + (f" for {msg.agv_id}" if msg.agv_id else
                                      " (transport order: an AGV will be assigned)"))
        self._publish_task_events()

    def _on_submit_tasks(self, req, resp):
        """Service: one answer per task, in order (also published on /tasks/status)."""
        answers = [self._submit(t) for t in req.tasks]
        resp.answers = [self._status_of(ev) for ev in answers]
        self._publish_task_events()
        return resp

    def _on_cancel_task(self, req, resp):
        now = self._now_s()
        try:
            ev = self.desk.cancel(req.task_id, now, reason=req.reason or "cancelled on request")
            resp.ok = True
        except TransitionError as exc:  # unknown, or finished already
            rec = self.desk.state_of(req.task_id)
            ev = TaskEvent(req.task_id, rec.state if rec is not None else TaskState.REJECTED,
                           rec.agv_id if rec is not None else "", str(exc), now)
            resp.ok = False
        resp.status = self._status_of(ev)
        self._publish_task_events()
        return resp

    def _status_of(self, ev: TaskEvent) -> TaskStatus:
        rec = self.desk.state_of(ev.task_id) if ev.state != TaskState.REJECTED else None
        return convert.task_status_msg(ev, rec.spec if rec is not None else None)

    def _publish_task_events(self) -> None:
        with self._task_pub_lock:
            for ev in self.desk.drain_events():
                self._task_status_pub.publish(self._status_of(ev))

    def _on_timer(self) -> None:
        """Sim time: the cycle is due now (a lockstep clock jumps to the instant)."""
        self._on_due(self._now_s(), 0.0)

    def _on_due(self, due_s: float, late_s: float) -> None:
        """Hand the cycle instant to the cycle thread (never plans here); ``late_s``: how
        long after ``due_s`` this runs."""
        if self._busy.is_set():
            self._overruns += 1
            self.get_logger().warning("planning cycle overrun: the previous cycle is still "
                                      "running; this one is skipped")
            return
        self._late, self._due = late_s, due_s
        self._busy.set()
        self._wake.set()

    def _clock_loop(self, period_s: float) -> None:
        """Wall time: the cycle's clock, a thread of its own. An rclpy timer fires only when
        the executor gets to it: with a thousand state subscriptions its callback ran 0.7 s
        (p50) after the instant it was due (``benchmarks/node_load.py``), and the cycle
        planned that much later. This one wakes at each instant ``k * period_s`` from its
        start; an instant missed while a cycle runs is an overrun, as with the timer."""
        nxt = self._now_s() + period_s
        while not self._stop.is_set():
            wait = nxt - self._now_s()
            if wait > 0:
                self._stop.wait(min(wait, 0.5))  # bounded, so shutdown is noticed
                continue
            now = self._now_s()
            self._on_due(nxt, now - nxt)
            nxt += period_s
            while nxt <= now:  # instants long past (a clock jump, a stall): not replayed
                nxt += period_s

    def _validate_params(self, params) -> SetParametersResult:
        """Refuse a change that would not give a valid config (or an unusable solver)."""
        vals = _node.values(self, PLANNER_PARAMS)
        for p in params:
            if p.name in vals:
                vals[p.name] = list(p.value) if isinstance(p.value, (list, tuple)) else p.value
        try:
            planner_config_from_params(vals, self.plant.params, self._fleet_ids)
        except (TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        for p in params:
            if p.name in ("solver", "backup_solver") and p.value:
                why = solver_refusal(p.value)
                if why:
                    return SetParametersResult(successful=False, reason=why)
        try:  # the backend takes these options (an unknown one is refused here)
            cfg = planner_config_from_params(vals, self.plant.params, self._fleet_ids)
            if cfg.solver != "conventional":
                get_backend(cfg.solver, **cfg.solver_options(cfg.solver))
        except (TypeError, ValueError) as exc:
            return SetParametersResult(successful=False,
                                       reason=f"solver {vals.get('solver')!r}: {exc}")
        return SetParametersResult(successful=True)

    def _apply_params(self, params) -> None:
        """Freeze the new values; controller changes take effect at the next cycle."""
        old = self.cfg
        new = planner_config_from_params(_node.values(self, PLANNER_PARAMS),
                                         self.plant.params, self._fleet_ids)
        self.cfg = new
        self.tracker.off_plant_tolerance_m = new.off_plant_tolerance_m
        if new.detours != old.detours:
            self.manager.set_policy(new.detours)
            self.get_logger().info(f"coordination rules: {new.detours}")
        if (new.solver, new.backup_solver, new.time_limit_s, new.backend_options,
                new.split_workers) != (old.solver, old.backup_solver, old.time_limit_s,
                                       old.backend_options, old.split_workers):
            self.manager.cycle.set_controller_factory(lambda cur, cfg=new: self._switch(cur, cfg))
            self.get_logger().info(f"solver {old.solver} -> {new.solver} (time limit "
                                   f"{new.time_limit_s} s) from the next cycle")

    def _switch(self, current, new: PlannerNodeConfig):
        """The controller for ``new`` (runs on the cycle thread, before the next solve)."""
        if (isinstance(current, OptimisingController) and new.solver != "conventional"
                and self._factory == self._make_controller):
            # same planner, new backend: it keeps its previous plan for its own fallback
            current.set_backend(get_backend(new.solver, **new.solver_options(new.solver)))
            current.backup = (get_backend(new.backup_solver)
                              if new.backup_solver and new.backup_solver != new.solver
                              else None)
            current.options = replace(current.options, time_limit_s=new.time_limit_s)
            return current
        return self._factory(new.solver, new)

    # -- the cycle (cycle thread) ---------------------------------------------------------

    def _cycle_loop(self) -> None:
        while not self._stop.is_set():
            if not self._wake.wait(timeout=0.5):  # bounded, so shutdown is noticed
                continue
            self._wake.clear()
            if self._stop.is_set():  # woken by close()
                return
            due = self._due
            try:
                self._run_cycle(due)
            except Exception as exc:  # keep planning; say what went wrong
                if self._stop.is_set() or not self.context.ok():
                    return  # shutting down
                self.get_logger().error(f"planning cycle failed: {type(exc).__name__}: {exc}")
            finally:
                if self._due == due:  # else the next cycle is due already (see _publish_status)
                    self._busy.clear()

    def _unknown_topics(self) -> list[InputProblem]:
        ids = []
        for name, _types in self.get_topic_names_and_types():
            m = self._state_topic_re.match(name)
            if m:
                ids.append(m.group(1))
        return self.tracker.unknown_ids(ids)

    def _run_cycle(self, t: float) -> None:
        try:
            with collector_paused():  # (its collections: up to ~200 ms in a 1000-AGV cycle)
                self._plan_and_publish(t)
        finally:
            if self._gate is not None:
                self._gate.open()

    def _plan_and_publish(self, t: float) -> None:
        cfg = self.cfg
        for p in self._unknown_topics():
            self.problems.add(p)
        res = self.reporter.run(t, cfg, self._now_s,
                                taking=self._gate.close if self._gate is not None else None)
        self._publish_task_events()
        cycle, decision, snap = res.cycle, res.decision, res.decision.snapshot
        problems = self.problems.take()
        notes = res.stops + list(snap.notes) + res.notes  # (the status shows the first few)
        if self._overruns:
            notes.append(f"{self._overruns} cycle overrun(s) so far")
        instant = res.instant_s
        if decision.outcome is None:
            self._publish_status(t, cycle, "", 0.0, 0.0, True, "no plan: no AGV has reported "
                                 "a usable state", 0.0, 0, snap.stale,
                                 self._message(0, problems, notes), inputs=snap.inputs,
                                 instant_s=instant, due_s=t)
            return
        out = decision.outcome
        plan = out.plan
        if res.not_published:
            self.get_logger().warning(f"cycle {cycle}: {res.not_published}")
            self._publish_status(self._now_s(), cycle, "previous", out.solve_wall_s,
                                 plan.objective, True, res.not_published, 0.0,
                                 len(plan.agv_ids), snap.stale,
                                 self._message(0, problems, notes), problems=problems,
                                 inputs=snap.inputs, instant_s=instant, due_s=t)
            return
        if out.fallback:
            self.get_logger().warning(f"cycle {cycle}: fallback: {out.fallback}")
        for c in res.commands:
            pub = self._cmd_pubs.get(c.agv_id)
            if pub is not None:
                pub.publish(route_command_cdr(c))  # the bytes of convert.command_msg(c)
        out_s = self._now_s()  # the commands are out
        if self._gate is not None:  # take states again
            self._gate.open()
        self.reporter.handed_out(res, out_s)
        active = sum(1 for a in snap.snapshot.agvs if a.active)
        self._publish_status(
            self._now_s(), cycle, plan.backend or out.requested, out.solve_wall_s,
            plan.objective, out.validation_ok, out.fallback,
            executed_working_rate(plan, snap.snapshot, cfg.planning.execute_steps),
            len(plan.agv_ids), snap.stale, self._message(active, problems, notes),
            requested=out.requested, problems=problems, inputs=snap.inputs,
            instant_s=instant, due_s=t, out_s=out_s, ready_s=res.ready_s,
            built_s=res.built_s)

    def _message(self, active: int, problems: list[InputProblem], notes: list[str]) -> str:
        parts = [f"{active} active"]
        parts += [f"input {p}" for p in problems[:5]]
        if len(problems) > 5:
            parts.append(f"and {len(problems) - 5} more input problems")
        parts += notes[:5]
        return "; ".join(parts)[:2000]

    def _publish_status(self, stamp_s, cycle, backend, solve_s, objective, feasible, fallback,
                        working_rate, agv_count, stale, message, requested="",
                        problems=(), inputs=(), instant_s=0.0, due_s=None,
                        out_s=None, ready_s=None, built_s=None) -> None:
        if cycle > 0:  # the cycle's last step: idle before the status lets a lockstep clock
            # advance, else the next instant's timer found the cycle busy and skipped it
            self._busy.clear()
        self._status_pub.publish(convert.status_msg(
            stamp_s=stamp_s, cycle=cycle, backend=backend, solve_time_s=solve_s,
            objective=objective, feasible=feasible, fallback=fallback,
            working_rate=working_rate, agv_count=agv_count, stale_agvs=stale,
            message=message, inputs=inputs, cycle_instant_s=instant_s))
        d = DiagnosticStatus()
        d.name = f"{self.get_name()}: planning"
        d.hardware_id = "agv_fleet_manager"
        if not feasible:
            d.level = DiagnosticStatus.ERROR
        elif fallback or stale or problems:
            d.level = DiagnosticStatus.WARN
        else:
            d.level = DiagnosticStatus.OK
        d.message = (fallback or message)[:500]
        kv = {"cycle": cycle, "solver": self.cfg.solver, "backend_used": backend,
              "solve_time_s": f"{solve_s:.4f}", "feasible": feasible, "fallback": fallback,
              "stale_agvs": ",".join(stale), "input_problems": len(problems),
              "input_problems_total": self.problems.total, "overruns": self._overruns,
              "working_rate": f"{working_rate:.3f}", "message": message}
        if due_s is not None:  # when the cycle's timer was due (its states were taken then)
            kv["cycle_due_s"] = f"{due_s:.6f}"
            kv["cycle_timer_late_s"] = f"{self._late:.4f}"  # the cycle woke this much later
        if ready_s is not None:  # when its plan was solved and validated
            kv["plan_ready_s"] = f"{ready_s:.6f}"
        if built_s is not None:  # when its commands were built
            kv["commands_built_s"] = f"{built_s:.6f}"
        if out_s is not None:  # when its last command was handed to the middleware
            kv["commands_out_s"] = f"{out_s:.6f}"
        d.values = [KeyValue(key=k, value=str(v)) for k, v in kv.items()]
        arr = DiagnosticArray()
        arr.header.stamp = convert.s_to_time(stamp_s)
        arr.status = [d]
        self._diag_pub.publish(arr)

    def close(self) -> None:
        """Stop the cycle thread (bounded join) and the solver worker."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=5.0)
        self.manager.shutdown()


def _spin(node: PlannerNode) -> None:
    import rclpy

    rclpy.spin(node, executor=node.make_executor())


def main(args=None) -> int:
    return _node.run(PlannerNode, args, spin=_spin)


if __name__ == "__main__":
    raise SystemExit(main())
