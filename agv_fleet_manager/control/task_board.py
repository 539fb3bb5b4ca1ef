"""The task lifecycle of the whole fleet (issue 15 item 3, issue 16 item 4): pure and
thread-safe, no ROS and no clock (each call takes the host's time ``now_s``).

Each submission gets exactly one immediate answer, :class:`TaskEvent` ``accepted`` or
``rejected`` (the bad value and the fix), and each transition one event (:data:`TRANSITIONS`:
accepted -> assigned -> active -> done; any non-final state -> failed or cancelled; an
assigned or active transport order may be requeued, keeping its age). Events are returned by
the call that caused them and queued for :meth:`TaskBoard.drain_events`. A rejected task is
not kept, so its id stays free for the corrected task. The same id and content again is
answered with the task's current state (reason ``duplicate: ...``) and not queued twice;
other content under a known id is answered ``rejected`` (reason ``duplicate id: ...``) and
the existing task is left as it is: both are answers, not transitions. Memory bounds:
:class:`BoardLimits`.
"""

from __future__ import annotations

import enum
import itertools
import threading
from collections import deque
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass, replace

from .messages import TaskSpec

AgvId = str
TaskId = str


class TaskState(enum.StrEnum):
    """A task's state on the task-status interface (the value is what is published)."""

    ACCEPTED = "accepted"  # valid, queued (waiting for its AGV or for an assignment)
    REJECTED = "rejected"  # invalid (reason); not kept
    ASSIGNED = "assigned"  # an AGV is chosen (agv_id)
    ACTIVE = "active"  # the AGV has the task and is on its way / executing it
    DONE = "done"
    FAILED = "failed"  # reason: AGV lost, no route, unreachable, timed out ...
    CANCELLED = "cancelled"


S = TaskState
FINAL: frozenset[TaskState] = frozenset({S.REJECTED, S.DONE, S.FAILED, S.CANCELLED})
#: state -> the states it may become (submission makes ``accepted`` or ``rejected``)
TRANSITIONS: Mapping[TaskState, frozenset[TaskState]] = {
    S.ACCEPTED: frozenset({S.ASSIGNED, S.FAILED, S.CANCELLED}),
    S.ASSIGNED: frozenset({S.ACTIVE, S.ACCEPTED, S.FAILED, S.CANCELLED}),
    S.ACTIVE: frozenset({S.DONE, S.ACCEPTED, S.FAILED, S.CANCELLED}),
    **{f: frozenset() for f in FINAL},
}
HELD = frozenset({S.ASSIGNED, S.ACTIVE})  # an AGV holds the task


@dataclass(frozen=True)
class TaskEvent:
    """One answer or transition, for the task-status interface (``agv_id``/``reason`` empty
    when none; ``stamp_s`` is the host's time of the change)."""

    task_id: TaskId
    state: TaskState
    agv_id: AgvId
    reason: str
    stamp_s: float


@dataclass(frozen=True)
class TaskRecord:
    """What the board knows of one task: ``spec`` as submitted (``agv_id`` empty for a
    transport order), its state, the AGV holding it, and when (s, host time)."""

    spec: TaskSpec
    state: TaskState
    agv_id: AgvId
    reason: str
    submitted_s: float
    changed_s: float
    seq: int  # submission order: lower is older (the assignment's age rule)

    @property
    def task_id(self) -> TaskId:
        return self.spec.task_id

    @property
    def transport(self) -> bool:
        """A transport order: no AGV was named; the fleet manager assigns one."""
        return not self.spec.agv_id


class TransitionError(ValueError):
    """A transition the lifecycle does not allow (the message says which are allowed)."""


class UnknownTaskError(TransitionError):
    """No such task on the board (never accepted, or forgotten)."""


@dataclass(frozen=True)
class TaskCatalog:
    """The names a task may use: the plant's stations and routes, the fleet's AGVs."""

    stations: frozenset[str]
    routes: frozenset[str]
    agv_ids: frozenset[AgvId]

    @classmethod
    def of_plant(cls, plant, agv_ids: Iterable[AgvId]) -> TaskCatalog:
        """From a :class:`~agv_fleet_manager.core.plant_model.Plant` and the fleet's ids."""
        return cls(frozenset(plant.stations), frozenset(plant.routes), frozenset(agv_ids))


def _some(names: Collection[str], n: int = 10) -> str:
    shown = sorted(names)[:n]
    more = f" and {len(names) - n} more" if len(names) > n else ""
    return f"{shown}{more}"


#: (test, what is wrong and the fix) for the fields of a TaskSpec, in order
_MALFORMED = (
    (lambda t: isinstance(t.task_id, str) and t.task_id,
     "task_id = {t.task_id!r}; give every task a unique non-empty id"),
    (lambda t: isinstance(t.agv_id, str), "agv_id = {t.agv_id!r} is not a string (empty: "
     "have one assigned)"),
    (lambda t: isinstance(t.route, str), "route = {t.route!r} is not a string"),
    (lambda t: isinstance(t.loop, bool), "loop = {t.loop!r} is not true/false"),
    (lambda t: isinstance(t.stations, (tuple, list))
     and all(isinstance(s, str) and s for s in t.stations),
     "stations = {t.stations!r}; give a list of station names"),
    (lambda t: not (t.route and t.stations), "both route and stations are set; give one"),
    (lambda t: t.route or t.stations, "neither route nor stations is set; give one"),
)


def _malformed(t: TaskSpec) -> str | None:
    return next((f"malformed: {why.format(t=t)}" for ok, why in _MALFORMED if not ok(t)),
                None)


def check_task(t: TaskSpec, catalog: TaskCatalog) -> str | None:
    """Why ``t`` cannot be accepted (the bad value and the fix), or None."""
    why = _malformed(t)
    if why is not None:
        return why
    bad = [s for s in t.stations if s not in catalog.stations]
    if t.agv_id and t.agv_id not in catalog.agv_ids:
        return (f"unknown AGV {t.agv_id!r}; the fleet has {_some(catalog.agv_ids)}: fix the id, "
                "or leave agv_id empty to have one assigned")
    if t.route and t.route not in catalog.routes:
        return f"unknown route {t.route!r}; the plant has {_some(catalog.routes)}"
    if bad:
        return f"unknown station(s) {bad}; the plant has {_some(catalog.stations)}"
    if not t.agv_id and (t.route or t.loop):
        return (f"route {t.route!r} without agv_id: only station orders are assigned; name "
                "the AGV for a route task, or give stations (pickup first)" if t.route else
                "loop = true without agv_id: a looping transport order never ends and would "
                "keep its AGV for good; set loop false, or name the AGV")
    return None


@dataclass(frozen=True)
class BoardLimits:
    """How long the board remembers, and when held tasks fail (s are host time). A final
    task is forgotten (its id free again) once more than ``keep_final`` tasks are final or it
    has been final longer than ``keep_final_s``, whichever is first; non-final tasks are
    always kept. The outbox holds the events since the last drain.

    Args:
        keep_final: at most this many final tasks are remembered.
        keep_final_s: a final task is forgotten this long after it became final.
        agv_lost_after_s: a held task fails when its AGV has been unavailable (bad, stale,
            non-compliant: what the host reports to :meth:`TaskBoard.tick`) this long.
        active_timeout_s: an active task that has not finished this long fails (None: never).
    """

    keep_final: int = 10_000
    keep_final_s: float = 3600.0
    agv_lost_after_s: float = 30.0
    active_timeout_s: float | None = None

    def __post_init__(self):
        k = self.keep_final
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"keep_final must be an integer >= 0, got {k!r}")
        for name in ("keep_final_s", "agv_lost_after_s", "active_timeout_s"):
            v = getattr(self, name)
            if (v is not None or name != "active_timeout_s") and (
                    isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0):
                raise ValueError(f"{name} must be a number of seconds >= 0, got {v!r}")


class TaskBoard:
    """Every task of one fleet and its state (see the module docstring); thread-safe.

    Args:
        catalog: the names a task may use (:meth:`TaskCatalog.of_plant`).
        limits: memory bounds and failure times.
        outbox: queue every event for :meth:`drain_events` (besides returning it).
    """

    def __init__(self, catalog: TaskCatalog, limits: BoardLimits | None = None,
                 outbox: bool = True):
        self.catalog = catalog
        self.limits = limits or BoardLimits()
        self._tasks: dict[TaskId, TaskRecord] = {}
        # where the tasks are, kept in step by _move: accepted transport orders and accepted
        # tasks naming an AGV (ids as keys, oldest first), AGV -> the task it holds, and the
        # final tasks in the order they became final (with when)
        self._orders: dict[TaskId, None] = {}
        self._orders_sorted = True  # False after a requeue (it goes back by age)
        self._direct: dict[TaskId, None] = {}
        self._held: dict[AgvId, TaskId] = {}
        self._final: deque[tuple[TaskId, float]] = deque()
        self._counts = {s: 0 for s in TaskState if s != S.REJECTED}
        self.rejections = 0  # answers 'rejected' so far (rejected tasks are not kept)
        self._seq = itertools.count()
        self._outbox: deque[TaskEvent] | None = deque() if outbox else None
        self._unavailable_since: dict[AgvId, float] = {}
        self._lock = threading.RLock()

    @property
    def lock(self) -> threading.RLock:
        """Held by every call (re-entrant): hold it to make several calls one step."""
        return self._lock

    def submit(self, spec: TaskSpec, now_s: float) -> TaskEvent:
        """The answer: ``accepted``, ``rejected`` (reason), or for a repeated identical
        submission the task's current state. Raises TypeError for a non-TaskSpec."""
        if not isinstance(spec, TaskSpec):
            raise TypeError(f"submit takes a TaskSpec, got {type(spec).__name__}")
        if isinstance(spec.stations, list):
            spec = replace(spec, stations=tuple(spec.stations))
        with self._lock:
            old = self._tasks.get(spec.task_id) if isinstance(spec.task_id, str) else None
            if old is not None:
                return self._emit(self._duplicate(old, spec, now_s))
            why = check_task(spec, self.catalog)
            tid = spec.task_id if isinstance(spec.task_id, str) else repr(spec.task_id)
            if why is not None:
                self.rejections += 1
                return self._emit(TaskEvent(tid, S.REJECTED, "", why, now_s))
            rec = TaskRecord(spec, S.ACCEPTED, "", "", now_s, now_s, next(self._seq))
            self._tasks[tid] = rec
            self._counts[S.ACCEPTED] += 1
            (self._direct if spec.agv_id else self._orders)[tid] = None
            self._expire(now_s)
            return self._emit(TaskEvent(tid, S.ACCEPTED, spec.agv_id, "", now_s))

    def submit_many(self, specs: Iterable[TaskSpec], now_s: float) -> list[TaskEvent]:
        """:meth:`submit` each, in order, as one step: one answer per spec."""
        with self._lock:
            return [self.submit(s, now_s) for s in specs]

    def _duplicate(self, old: TaskRecord, spec: TaskSpec, now_s: float) -> TaskEvent:
        if old.spec == spec:
            return TaskEvent(spec.task_id, old.state, old.agv_id,
                             f"duplicate: task {spec.task_id!r} is already known ({old.state}); "
                             "not queued again", now_s)
        self.rejections += 1
        return TaskEvent(spec.task_id, S.REJECTED, "",
                         f"duplicate id: task_id {spec.task_id!r} is already used by a "
                         f"different task ({old.state}: {old.spec}); the existing task is "
                         "unchanged: send this one under a new id", now_s)

    def assign(self, task_id: TaskId, agv_id: AgvId, now_s: float) -> TaskEvent:
        """``accepted`` -> ``assigned`` to ``agv_id`` (a task naming an AGV: that AGV)."""
        with self._lock:
            rec = self._get(task_id)
            if rec.spec.agv_id and rec.spec.agv_id != agv_id:
                raise TransitionError(f"task {task_id!r} names AGV {rec.spec.agv_id!r}; it "
                                      f"cannot be assigned to {agv_id!r}")
            if agv_id not in self.catalog.agv_ids:
                raise TransitionError(f"unknown AGV {agv_id!r} for task {task_id!r}; the "
                                      f"fleet has {_some(self.catalog.agv_ids)}")
            other = self._held.get(agv_id)
            if other is not None and rec.state == S.ACCEPTED:
                raise TransitionError(
                    f"AGV {agv_id!r} already holds task {other!r} "
                    f"({self._tasks[other].state}); finish, fail, cancel or requeue it first")
            return self._move(rec, S.ASSIGNED, now_s, agv_id=agv_id)

    def start(self, task_id: TaskId, now_s: float) -> TaskEvent:
        """``assigned`` -> ``active``: the AGV has the task (its route is set)."""
        with self._lock:
            return self._move(self._get(task_id), S.ACTIVE, now_s)

    def finish(self, task_id: TaskId, now_s: float) -> TaskEvent:
        """``active`` -> ``done``: the AGV reached the task's last station."""
        with self._lock:
            return self._move(self._get(task_id), S.DONE, now_s)

    def fail(self, task_id: TaskId, reason: str, now_s: float) -> TaskEvent:
        """Any non-final state -> ``failed`` with ``reason`` (what went wrong, the fix)."""
        if not isinstance(reason, str) or not reason:
            raise ValueError(f"fail needs a reason (what went wrong), got {reason!r}")
        with self._lock:
            return self._move(self._get(task_id), S.FAILED, now_s, reason=reason)

    def cancel(self, task_id: TaskId, now_s: float, reason: str = "cancelled on request"
               ) -> TaskEvent:
        """Any non-final state -> ``cancelled``. The event names the AGV that held it: the
        host takes the task off that AGV."""
        with self._lock:
            return self._move(self._get(task_id), S.CANCELLED, now_s, reason=reason)

    def requeue(self, task_id: TaskId, reason: str, now_s: float) -> TaskEvent:
        """A transport order back to ``accepted`` (its AGV gave it up, e.g. before the
        pickup); it keeps its age. Tasks naming an AGV cannot be requeued."""
        with self._lock:
            rec = self._get(task_id)
            if not rec.transport:
                raise TransitionError(f"task {task_id!r} names AGV {rec.spec.agv_id!r}: only "
                                      "transport orders (no agv_id) go back to the queue; "
                                      "fail or cancel it instead")
            return self._move(rec, S.ACCEPTED, now_s, reason=f"requeued: {reason}")

    def _get(self, task_id: TaskId) -> TaskRecord:
        rec = self._tasks.get(task_id)
        if rec is None:
            raise UnknownTaskError(f"unknown task {task_id!r}: never accepted, or final and "
                                   f"forgotten (limits {self.limits}); check the id")
        return rec

    def _move(self, rec: TaskRecord, to: TaskState, now_s: float, *,
              agv_id: AgvId | None = None, reason: str = "") -> TaskEvent:
        """The one place a task changes state: legality, indexes, counts, the event."""
        if to not in TRANSITIONS[rec.state]:
            raise TransitionError(
                f"task {rec.task_id!r} is {rec.state}; it cannot become {to} (from "
                f"{rec.state} it may become {sorted(TRANSITIONS[rec.state]) or 'nothing'})")
        tid = rec.task_id
        if rec.state == S.ACCEPTED:
            (self._direct if rec.spec.agv_id else self._orders).pop(tid, None)
        if rec.state in HELD and to not in HELD:
            self._held.pop(rec.agv_id, None)
        agv = rec.agv_id if agv_id is None else agv_id
        if to == S.ACCEPTED:  # requeued: it has no AGV now, and goes back by age
            agv, self._orders_sorted, self._orders[tid] = "", False, None
        elif to == S.ASSIGNED:
            self._held[agv] = tid
        self._tasks[tid] = replace(rec, state=to, agv_id=agv, reason=reason, changed_s=now_s)
        self._counts[rec.state] -= 1
        self._counts[to] += 1
        ev = TaskEvent(tid, to, agv or rec.agv_id, reason, now_s)
        if to in FINAL:
            self._final.append((tid, now_s))
            self._expire(now_s)
        return self._emit(ev)

    def _emit(self, ev: TaskEvent) -> TaskEvent:
        if self._outbox is not None:
            self._outbox.append(ev)
        return ev

    def tick(self, now_s: float, unavailable: Mapping[AgvId, str] | None = None
             ) -> list[TaskEvent]:
        """Once a cycle: ``unavailable`` maps each AGV that cannot work now (bad or stale
        data, non-compliant, parked for maintenance) to why. A held task fails when its AGV
        has been unavailable for ``agv_lost_after_s`` in a row, an active one when it has run
        ``active_timeout_s``; forgotten final tasks are dropped. Returns the events."""
        unavailable = dict(unavailable or {})
        lim, out = self.limits, []
        with self._lock:
            old = self._unavailable_since
            since = self._unavailable_since = {a: old.get(a, now_s) for a in unavailable}
            for agv, tid in list(self._held.items()):
                rec = self._tasks[tid]
                gone = now_s - since.get(agv, now_s)
                if agv in unavailable and gone >= lim.agv_lost_after_s:
                    out.append(self._move(rec, S.FAILED, now_s, reason=(
                        f"agv lost: AGV {agv!r} unavailable for {gone:.1f} s (>= agv_lost_after_s "
                        f"{lim.agv_lost_after_s} s): {unavailable[agv]}")))
                elif (lim.active_timeout_s is not None and rec.state == S.ACTIVE
                      and now_s - rec.changed_s >= lim.active_timeout_s):
                    out.append(self._move(rec, S.FAILED, now_s, reason=(
                        f"timeout: active for {now_s - rec.changed_s:.1f} s without finishing "
                        f"(active_timeout_s {lim.active_timeout_s} s) on AGV {agv!r}")))
            self._expire(now_s)
        return out

    def _expire(self, now_s: float) -> None:
        fin, lim = self._final, self.limits
        while fin and (len(fin) > lim.keep_final or now_s - fin[0][1] > lim.keep_final_s):
            tid, _ = fin.popleft()
            rec = self._tasks.pop(tid)
            self._counts[rec.state] -= 1

    def get(self, task_id: TaskId) -> TaskRecord | None:
        """The task as the board knows it, or None (never accepted, or forgotten)."""
        with self._lock:
            return self._tasks.get(task_id)

    def queued_orders(self) -> list[TaskRecord]:
        """Accepted transport orders, oldest first (submission order)."""
        with self._lock:
            if not self._orders_sorted:
                self._orders = dict.fromkeys(sorted(self._orders,
                                                    key=lambda t: self._tasks[t].seq))
                self._orders_sorted = True
            return [self._tasks[t] for t in self._orders]

    def queued_direct(self) -> list[TaskRecord]:
        """Accepted tasks that name their AGV, oldest first."""
        with self._lock:
            return [self._tasks[t] for t in self._direct]

    def held_by(self, agv_id: AgvId) -> TaskRecord | None:
        """The task AGV ``agv_id`` holds (assigned or active), or None."""
        with self._lock:
            tid = self._held.get(agv_id)
            return None if tid is None else self._tasks[tid]

    def busy_agvs(self) -> frozenset[AgvId]:
        """AGVs that hold a task."""
        with self._lock:
            return frozenset(self._held)

    def counts(self) -> dict[TaskState, int]:
        """Kept tasks per state (a final task leaves its count when it is forgotten;
        rejections are not kept: :attr:`rejections` counts them)."""
        with self._lock:
            return dict(self._counts)

    def drain_events(self) -> list[TaskEvent]:
        """Every event since the last drain, in order (empty when ``outbox`` is off)."""
        with self._lock:
            if self._outbox is None:
                return []
            out, self._outbox = list(self._outbox), deque()
            return out
