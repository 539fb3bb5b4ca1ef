"""One planning cycle: the controller plans (on a worker thread with a deadline, or inline for
lockstep hosts), and whatever comes back is checked once by an independent validator before
it may be handed out; a late, failed, infeasible or rejected plan goes down the one fallback
ladder: the previous plan's remainder if it still validates, else everyone holds.

Controllers only plan: they neither validate nor fall back (a controller that finds nothing
feasible raises :class:`NoPlanError`), so every host gets the same check and the same ladder.
"""

from __future__ import annotations

import concurrent.futures
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..core.cells import CellGraph
from ..core.types import FleetSnapshot, Plan, PlanningConfig
from ..core.validator import PlanValidator


class NoPlanError(RuntimeError):
    """A controller found no feasible plan (every backend failed or found none); the
    message says why. The cycle then falls back."""


@dataclass
class CycleOutcome:
    """A cycle's plan (always validated) and what happened."""

    plan: Plan
    fallback: str  # '' when the controller's own plan was used unchanged
    solve_wall_s: float
    requested: str  # name of the controller asked
    validation_ok: bool
    notes: list[str] = field(default_factory=list)
    rejected: bool = False  # the validator rejected the controller's plan (never handed out)


class PlanningCycle:
    """Runs ``controller.plan(snapshot)`` on a worker thread, waits at most the deadline, and
    returns a plan that an independent validator accepts.

    A solve that misses the deadline keeps running on its worker (threads cannot be killed);
    until it ends, later cycles fall back at once. Fallbacks: the previous plan's remainder
    (shifted to now) if it still validates, else everyone holds.

    Args:
        controller: anything with ``plan(FleetSnapshot) -> Plan`` and a ``name``.
        cells, config: plant cells and planning parameters (for validation and fallbacks).
    """

    def __init__(self, controller, cells: CellGraph, config: PlanningConfig):
        self.cells = cells
        self.config = config
        self.validator = PlanValidator(cells, config.safety_distance_m, config.speed_mps,
                                       config.dt_s)
        self._controller = controller
        self._pending = None
        self._lock = threading.Lock()
        self._pool = self._new_pool()
        self._busy: concurrent.futures.Future | None = None
        self._previous: tuple[float, Plan] | None = None  # (plan time, plan) last returned
        self._discarded: tuple[float, Plan] | None = None

    @staticmethod
    def _new_pool() -> concurrent.futures.ThreadPoolExecutor:
        return concurrent.futures.ThreadPoolExecutor(max_workers=1,
                                                     thread_name_prefix="planner-solve")

    @property
    def controller(self):
        return self._controller

    def set_controller(self, controller) -> None:
        """Use ``controller`` from the next cycle on (thread-safe)."""
        with self._lock:
            self._pending = controller

    def set_controller_factory(self, factory: Callable[[object], object]) -> None:
        """From the next cycle on use ``factory(current_controller)``, called on the cycle's
        thread (building a controller can take a while: never in a ROS callback)."""
        with self._lock:
            self._pending = _Factory(factory)

    def shutdown(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _take_pending(self) -> tuple[object, str]:
        """Switch to a controller set since the last cycle; (the controller, why a switch
        failed or '')."""
        with self._lock:
            pending, self._pending = self._pending, None
        switch_error = ""
        if isinstance(pending, _Factory):
            try:
                pending = pending.fn(self._controller)
            except Exception as exc:  # keep the current controller, say why
                pending = None
                switch_error = f"controller switch failed: {type(exc).__name__}: {exc}"
        with self._lock:
            if pending is not None:
                self._controller = pending
                if self._busy is not None and not self._busy.done():
                    self._pool.shutdown(wait=False)  # abandon the stuck worker
                    self._pool, self._busy = self._new_pool(), None
            return self._controller, switch_error

    def run(self, snapshot: FleetSnapshot, deadline_s: float) -> CycleOutcome:
        """The cycle with the controller on its worker, waiting at most ``deadline_s``
        (wall s)."""
        controller, switch_error = self._take_pending()
        requested = getattr(controller, "name", type(controller).__name__)
        t0 = time.perf_counter()
        notes: list[str] = [switch_error] if switch_error else []
        plan = None
        why = ""
        if self._busy is not None and not self._busy.done():
            why = "the previous solve is still running past its deadline"
        else:
            self._busy = None
            fut = self._pool.submit(controller.plan, snapshot)
            try:
                plan = fut.result(timeout=deadline_s)
            except concurrent.futures.TimeoutError:
                self._busy = fut
                why = f"{requested} missed its deadline of {deadline_s:g} s"
            except NoPlanError as exc:
                why = str(exc)
            except Exception as exc:  # a controller bug must not stop the fleet
                why = f"{requested} failed: {type(exc).__name__}: {exc}"
        return self._finish(snapshot, plan, why, requested, time.perf_counter() - t0, notes)

    def run_inline(self, snapshot: FleetSnapshot) -> CycleOutcome:
        """The cycle with the controller on this thread and no deadline (lockstep hosts:
        the simulator)."""
        controller, switch_error = self._take_pending()
        requested = getattr(controller, "name", type(controller).__name__)
        notes: list[str] = [switch_error] if switch_error else []
        t0 = time.perf_counter()
        plan, why = None, ""
        try:
            plan = controller.plan(snapshot)
        except NoPlanError as exc:
            why = str(exc)
        return self._finish(snapshot, plan, why, requested, time.perf_counter() - t0, notes)

    def _finish(self, snapshot: FleetSnapshot, plan: Plan | None, why: str, requested: str,
                solve_wall: float, notes: list[str]) -> CycleOutcome:
        """Validate once; down the fallback ladder if there is no plan or it is rejected.
        The plan's ``timing_s`` gets the validation time (``validate``, and in ``total``)."""
        fallback, rejected = "", False
        t_v = time.perf_counter()
        if plan is not None:
            verdict = self._check(snapshot, plan)
            if verdict is None:
                fallback = plan.fallback
            else:
                why = f"validator rejected {requested}'s plan: {verdict}"
                plan, rejected = None, True
        if plan is None:
            plan, used = self._fallback(snapshot)
            fallback = f"{used}: {why}"
            notes.append(fallback)
            plan.timing_s["total"] = solve_wall
        dt_v = time.perf_counter() - t_v
        plan.timing_s["validate"] = dt_v
        plan.timing_s["total"] = plan.timing_s.get("total", solve_wall) + dt_v
        ok = plan.validation is not None and plan.validation.ok
        self._discarded, self._previous = self._previous, (snapshot.time_s, plan)
        return CycleOutcome(plan, fallback, solve_wall, requested, ok, notes, rejected)

    def hold(self, snapshot: FleetSnapshot, why: str) -> CycleOutcome:
        """Everyone holds this cycle (no solve), e.g. while an AGV's position is unknown."""
        K = self.config.horizon_steps
        start = np.array([a.cell for a in snapshot.agvs], dtype=np.int64)
        traj = np.repeat(start[:, None], K + 1, axis=1)
        v = self.validator.validate(snapshot, traj, allow_preexisting=True)
        plan = self._as_plan(snapshot, traj, "hold", v)
        self._discarded, self._previous = self._previous, (snapshot.time_s, plan)
        return CycleOutcome(plan, f"hold in place: {why}", 0.0, "hold", v.ok, [why])

    def discard(self) -> None:
        """The last plan was not published (e.g. it came too late): the one before it is
        what the AGVs follow, so fallbacks continue from that one."""
        self._previous = self._discarded

    def _check(self, snapshot: FleetSnapshot, plan: Plan) -> str | None:
        """Why ``plan`` must not be published, or None."""
        ids = tuple(a.agv_id for a in snapshot.agvs)
        K = self.config.horizon_steps
        traj = np.asarray(plan.trajectories)
        if tuple(plan.agv_ids) != ids or traj.shape != (len(ids), K + 1):
            return (f"plan is for {list(plan.agv_ids)} with shape {traj.shape}, snapshot has "
                    f"{list(ids)} and {K + 1} steps")
        # A closeness already there at the start is tolerated only between two AGVs that
        # both hold still over the whole plan (a local emergency hold, two fixed obstacles):
        # the plan does not make it worse. Every other pair is checked in full.
        verdict = self.validator.validate(snapshot, traj, allow_preexisting=True)
        if not verdict.ok:
            return verdict.summary()
        plan.validation = verdict
        return None

    def _fallback(self, snapshot: FleetSnapshot) -> tuple[Plan, str]:
        K, dt = self.config.horizon_steps, self.config.dt_s
        ids = tuple(a.agv_id for a in snapshot.agvs)
        start = np.array([a.cell for a in snapshot.agvs], dtype=np.int64)
        if self._previous is not None:
            t_prev, prev = self._previous
            shift = int(round((snapshot.time_s - t_prev) / dt))
            if tuple(prev.agv_ids) == ids and 0 < shift <= K:
                rest = np.asarray(prev.trajectories)[:, shift:]
                traj = np.concatenate([rest, np.repeat(rest[:, -1:], K + 1 - rest.shape[1],
                                                       axis=1)], axis=1)
                inactive_move = any(not a.active and (traj[i] != traj[i, 0]).any()
                                    for i, a in enumerate(snapshot.agvs))
                if (traj[:, 0] == start).all() and not inactive_move:
                    v = self.validator.validate(snapshot, traj)
                    if v.ok:
                        return self._as_plan(snapshot, traj, "previous", v), (
                            "previous plan's remainder")
        traj = np.repeat(start[:, None], K + 1, axis=1)
        v = self.validator.validate(snapshot, traj, allow_preexisting=True)
        return self._as_plan(snapshot, traj, "hold", v), "hold in place"

    def _as_plan(self, snapshot, traj, backend, verdict) -> Plan:
        adv = (traj[:, 1:] != traj[:, :-1]).sum(axis=1)
        return Plan(snapshot.cycle, tuple(a.agv_id for a in snapshot.agvs), traj, adv,
                    float(adv.sum()), backend, "", verdict, {"total": 0.0})


@dataclass(frozen=True)
class _Factory:
    fn: Callable[[object], object]
