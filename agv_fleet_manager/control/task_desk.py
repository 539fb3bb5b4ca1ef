"""The fleet's task desk (issue 15 item 3, issue 16 item 4): every task goes in here, gets one
answer, and has its lifecycle reported; transport orders (no ``agv_id``) get an AGV. Pure: no
ROS, no clock (each call takes the host's time ``now_s``); thread-safe (the board's lock).

It joins three parts: the :class:`~.task_board.TaskBoard` (states, answers, events, limits),
the :class:`~.assignment.TransportAssigner` (which free AGV takes which order) and the
:class:`~.fleet.FleetManager` (which drives the AGVs), through the fleet manager's public
calls only (``set_task``, ``vehicles``).

* **Submission** (:meth:`TaskDesk.submit`): the board's answer. A task that names its AGV is
  handed to the fleet manager at once (as the planner node always did: bags replay the same);
  a transport order waits for the next :meth:`TaskDesk.step`.
* **Each cycle** (:meth:`TaskDesk.step`, before the snapshot): legs reached are noted and the
  next one handed out, finished tasks reported ``done``, held tasks of AGVs that stayed
  unavailable fail (or time out), and one assignment round hands queued orders to free AGVs.
* **Legs**: a task that visits stations and does not loop is driven one station at a time
  (the fleet manager gets a one-station :class:`~.messages.TaskSpec` with the task's id), so
  a detour that passes a later station first never counts as arriving there; the next leg is
  handed out at the first cycle after the AGV stands at its station (for a pick or a drop it
  stops there anyway), and once it no longer reports ``STATUS_WORKING`` (a vehicle doing
  its pick or drop: the VDA 5050 bridge reports the station actions it attached so).
  Looping tasks and routes go to the fleet manager whole; a looping task
  stays ``active`` until it is superseded or cancelled, a route that ends is ``done`` at its
  end.
* **Cancel** (:meth:`TaskDesk.cancel`): the task is ``cancelled`` at once; an AGV that holds
  it drives on to the station of its current leg (a place to stop) and parks there, and is
  free again only then. An AGV on a cancelled loop or route task parks where it is at the
  next cycle.
* **Free AGVs** for orders: a good, fresh state, no task on the board and nothing left to
  drive (no task, or parked at the end of its route), not in a maneuver.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from .assignment import AssignmentPolicy, FreeAgv, TransportAssigner
from .messages import TaskSpec
from .task_board import (
    FINAL,
    BoardLimits,
    TaskBoard,
    TaskCatalog,
    TaskEvent,
    TaskState,
    UnknownTaskError,
)

AgvId = str


@dataclass
class _Leg:
    """What a desk-driven AGV is doing: ``leg`` (the spec the fleet manager has) for task
    ``task_id``, then ``rest`` (stations). ``task_id`` empty: the task was cancelled and the
    AGV finishes this leg, then parks."""

    task_id: str
    leg: TaskSpec
    rest: tuple[str, ...]


class TaskDesk:
    """The task intake and lifecycle of one fleet (see the module docstring).

    Args:
        manager: the fleet manager that drives the AGVs (a
            :class:`~.fleet.FleetManager`).
        limits: the board's memory bounds and failure times.
        policy: the assignment's age window and unreachable timeout.
        speed_mps: cruise speed for the travel times (default: the manager's config).
    """

    def __init__(self, manager, limits: BoardLimits | None = None,
                 policy: AssignmentPolicy | None = None, speed_mps: float | None = None):
        self.manager = manager
        plant = manager.cells.plant
        ids = [v.agv_id for v in manager.vehicles]
        self.board = TaskBoard(TaskCatalog.of_plant(plant, ids), limits)
        self.assigner = TransportAssigner(
            manager.cells, speed_mps if speed_mps is not None else manager.config.speed_mps,
            policy)
        self._legs: dict[AgvId, _Leg] = {}
        self._lock = self.board.lock

    # -- intake ---------------------------------------------------------------------------

    def submit(self, spec: TaskSpec, now_s: float) -> TaskEvent:
        """The answer to one task (``accepted``, ``rejected`` with the reason, or a known
        task's state). A task naming its AGV is then handed out at once: its ``assigned``
        and ``active`` (or ``failed``) events follow in :meth:`drain_events`."""
        with self._lock:
            ev = self.board.submit(spec, now_s)
            if ev.state == TaskState.ACCEPTED and ev.reason == "" and spec.agv_id:
                self._hand_direct(now_s)
            return ev

    def submit_many(self, specs: Iterable[TaskSpec], now_s: float) -> list[TaskEvent]:
        """:meth:`submit` each, in order, as one step: one answer per spec."""
        with self._lock:
            return [self.submit(s, now_s) for s in specs]

    def cancel(self, task_id: str, now_s: float, reason: str = "cancelled on request"
               ) -> TaskEvent:
        """Cancel a task that has not finished.

        Raises:
            UnknownTaskError: no such task (never accepted, or forgotten).
            TransitionError: it has finished already (the message says how).
        """
        with self._lock:
            ev = self.board.cancel(task_id, now_s, reason=reason)
            for leg in self._legs.values():
                if leg.task_id == task_id:
                    leg.task_id, leg.rest = "", ()
            return ev

    def drain_events(self) -> list[TaskEvent]:
        """Every task event since the last drain, in order (for the task-status topic)."""
        return self.board.drain_events()

    def state_of(self, task_id: str):
        """The board's record of ``task_id`` (None: unknown or forgotten)."""
        return self.board.get(task_id)

    # -- each cycle -----------------------------------------------------------------------

    def step(self, now_s: float, unavailable: Mapping[AgvId, str] | None = None) -> None:
        """Once a cycle, before the snapshot: progress, timeouts, one assignment round.
        ``unavailable``: AGVs that cannot work now (stale, bad data, ...) and why."""
        unavailable = dict(unavailable or {})
        with self._lock:
            self._progress(now_s)
            for ev in self.board.tick(now_s, unavailable):
                if ev.state in FINAL:
                    leg = self._legs.get(ev.agv_id)
                    if leg is not None and leg.task_id == ev.task_id:
                        leg.task_id, leg.rest = "", ()
            d = self.assigner.dispatch(self.board, self._free(unavailable), now_s)
            for a in d.assignments:
                self._hand_out(a.task_id, a.agv_id, a.spec, now_s)

    def unavailable(self, now_s: float, stale_after_s: float) -> dict[AgvId, str]:
        """The AGVs a host fed by state reports should pass to :meth:`step`: no good state
        within ``stale_after_s`` before ``now_s``, or a bad latest report."""
        tr = self.manager.tracker
        _have, live = tr.fresh(now_s, stale_after_s)
        out = {}
        with tr.lock:
            for v in self.manager.vehicles:
                if v.bad is not None:
                    out[v.agv_id] = f"bad input: {v.bad.detail}"
                elif v.agv_id not in live:
                    out[v.agv_id] = (f"no good state within stale_after_s {stale_after_s} s"
                                     if v.cell is not None else "no state yet")
        return out

    def _progress(self, now_s: float) -> None:
        m = self.manager
        for agv in list(self._legs):
            leg = self._legs[agv]
            v = m.vehicles[m.by_id[agv]]
            if v.task != leg.leg:
                # someone else gave it a task (a host call past the desk): the desk lets go
                del self._legs[agv]
                if leg.task_id:
                    self.board.fail(leg.task_id, f"superseded: AGV {agv!r} was given task "
                                    f"{getattr(v.task, 'task_id', None)!r} past the task "
                                    "desk", now_s)
                continue
            if not leg.task_id and (leg.leg.loop or leg.leg.route):
                self._park(v)  # a cancelled endless task: stop where it is
                del self._legs[agv]
                continue
            if not self._arrived(v, leg.leg):
                continue
            if leg.rest and leg.task_id:
                nxt = TaskSpec(leg.task_id, agv, leg.rest[:1], loop=False)
                leg.leg, leg.rest = nxt, leg.rest[1:]
                p = m.set_task(nxt)
                why = p.detail if p is not None else v.task_problem
                if why:
                    del self._legs[agv]
                    self.board.fail(leg.task_id, f"no route: station {nxt.stations[0]!r}: "
                                    f"{why}", now_s)
                continue
            del self._legs[agv]
            if leg.task_id:
                self.board.finish(leg.task_id, now_s)

    def _arrived(self, v, leg: TaskSpec) -> bool:
        """At the end of its (non-looping) route, which is the leg's station (not a refuge
        it gives way in, not a move-aside), not busy with a maneuver, and not working at
        the station (a pick or drop it reports as STATUS_WORKING)."""
        if (v.maneuver is not None or v.aside or v.yield_to is not None or v.path is None
                or v.loop_start is not None or v.working):
            return False
        if leg.stations:
            cells = self.manager.cells
            if v.cell != cells.node_cell[cells.plant.stations[leg.stations[-1]]]:
                return False
        return v.done or v.index >= len(v.path) - 1

    def _park(self, v) -> None:
        with self.manager.tracker.lock:
            if v.cell is not None and v.maneuver is None:
                v.park()

    def _free(self, unavailable: Mapping[AgvId, str]) -> list[FreeAgv]:
        busy = self.board.busy_agvs()
        out = []
        for v in self.manager.vehicles:
            if (v.agv_id in busy or v.agv_id in self._legs or v.agv_id in unavailable
                    or v.cell is None or v.bad is not None or v.maneuver is not None):
                continue
            if v.path is None or (v.loop_start is None and (v.done or v.at_end)):
                out.append(FreeAgv(v.agv_id, v.cell))
        return out

    def _hand_direct(self, now_s: float) -> None:
        d = self.assigner.dispatch(self.board, (), now_s)
        for a in d.assignments:
            self._hand_out(a.task_id, a.agv_id, a.spec, now_s)

    def _hand_out(self, task_id: str, agv: AgvId, spec: TaskSpec, now_s: float) -> None:
        """Give the AGV the task's first leg (or the whole task) and mark it active."""
        m = self.manager
        legs = not spec.route and not spec.loop and len(spec.stations) > 1
        first = TaskSpec(task_id, agv, spec.stations[:1], loop=False) if legs else spec
        p = m.set_task(first)
        v = m.vehicles[m.by_id[agv]]
        why = p.detail if p is not None else v.task_problem
        if why:
            self._legs.pop(agv, None)
            self.board.fail(task_id, f"refused: {why}", now_s)
            return
        self._legs[agv] = _Leg(task_id, v.task, tuple(spec.stations[1:]) if legs else ())
        self.board.start(task_id, now_s)

    # -- what the host shows --------------------------------------------------------------

    def counts(self) -> dict[str, int]:
        """Kept tasks per state, and rejections so far (for the status and diagnostics)."""
        c = {s.value: n for s, n in self.board.counts().items()}
        c["rejected"] = self.board.rejections
        return c


__all__ = ["TaskDesk", "UnknownTaskError"]
