"""What the planner node does with its inputs, without ROS: turn AGV states and tasks into a
:class:`FleetSnapshot`, run a cycle with a deadline, and turn the plan into commands.

* :class:`FleetTracker` maps each pose to a cell and tracks the AGV's progress along its task
  route (a route can pass a cell twice: the occurrence at or after the last known index wins),
  flags stale, missing, malformed, off-plant and unknown AGVs, and builds the snapshot.
  An AGV whose data is stale or bad is planned as a fixed obstacle (``active=False``) at its
  last good cell.
* :class:`PlanningCycle` runs the controller on a worker thread with a wall-clock deadline;
  a late or failed solve falls back to the previous plan's remainder or to holding. Every
  plan it returns has passed an independent :class:`PlanValidator` check.
* :func:`build_commands` turns a plan into one timed route per AGV.
"""

from __future__ import annotations

import concurrent.futures
import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..core.cells import CellGraph, CellId
from ..core.routes import NoRouteError, RouteDatabase
from ..core.types import AgvSnapshot, FleetSnapshot, Plan, PlanningConfig
from ..core.validator import PlanValidator

EPS_T = 1e-6  # s: stamps closer than this are the same instant

STATUS_IDLE, STATUS_MOVING, STATUS_HOLDING, STATUS_ERROR = 0, 1, 2, 3


@dataclass(frozen=True)
class StateReport:
    """An AgvState, as plain values (m, s, m/s)."""

    agv_id: str
    stamp_s: float
    x: float
    y: float
    speed_mps: float = 0.0
    status: int = STATUS_IDLE
    quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    task_id: str = ""


@dataclass(frozen=True)
class TaskSpec:
    """A Task: visit ``stations`` in order (``loop``: forever), or follow route ``route``."""

    task_id: str
    agv_id: str
    stations: tuple[str, ...] = ()
    loop: bool = True
    route: str = ""


@dataclass(frozen=True)
class InputProblem:
    """Bad input, reported on the status topic and logged: ``detail`` has the bad value and
    the fix."""

    kind: str  # malformed | off_plant | unknown_agv | off_route | bad_task
    agv_id: str
    detail: str

    def __str__(self) -> str:
        return f"{self.kind} {self.agv_id}: {self.detail}"


def check_state_report(r: StateReport, topic_agv: str | None = None) -> InputProblem | None:
    """A problem with ``r`` that makes it unusable, or None.

    ``topic_agv`` is the AGV whose topic the report came on (ids must match).
    """
    who = topic_agv or r.agv_id or "?"
    if not isinstance(r.agv_id, str) or not r.agv_id:
        return InputProblem("malformed", who, "empty agv_id; set AgvState.agv_id to the "
                            "AGV's id")
    if topic_agv is not None and r.agv_id != topic_agv:
        return InputProblem("malformed", who, f"state on {topic_agv!r}'s topic says agv_id "
                            f"{r.agv_id!r}; each AGV publishes on its own topic")
    for name, v in (("header.stamp", r.stamp_s), ("pose.position.x", r.x),
                    ("pose.position.y", r.y), ("speed_mps", r.speed_mps)):
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            return InputProblem("malformed", who, f"{name} = {v!r} is not a finite number; "
                                "fix the AGV's state publisher")
    if not all(math.isfinite(q) for q in r.quaternion):
        return InputProblem("malformed", who, f"orientation {r.quaternion!r} is not finite")
    if r.stamp_s < 0:
        return InputProblem("malformed", who, f"header.stamp = {r.stamp_s} s is negative")
    if r.speed_mps < 0:
        return InputProblem("malformed", who, f"speed_mps = {r.speed_mps} is negative; "
                            "report the speed magnitude (>= 0)")
    if r.status not in (STATUS_IDLE, STATUS_MOVING, STATUS_HOLDING, STATUS_ERROR):
        return InputProblem("malformed", who, f"status = {r.status} is not one of "
                            "AgvState.STATUS_* (0..3)")
    return None


@dataclass
class AgvTrack:
    """What the planner knows about one AGV.

    The task route is ``path``; from ``loop_start`` on it repeats (``None``: it ends), so the
    AGV's cell is ``cell_at(index)`` with ``index`` only ever growing.
    """

    agv_id: str
    task: TaskSpec | None = None
    path: tuple[CellId, ...] | None = None
    loop_start: int | None = None
    index: int = 0
    cell: CellId | None = None  # last good cell
    stamp_s: float = -math.inf  # stamp of the last good state
    bad: InputProblem | None = None  # the latest report was unusable
    heard_s: float = -math.inf  # stamp of the newest report of any kind (replay input)
    task_problem: str = ""
    command: CommandSpec | None = None  # the last command sent to it

    def cell_at(self, i: int) -> CellId | None:
        L = len(self.path)
        if i < L:
            return self.path[i]
        if self.loop_start is None:
            return None
        return self.path[self.loop_start + (i - self.loop_start) % (L - self.loop_start)]

    def segments_ahead(self) -> int:
        """Path segments from ``index`` on worth searching for the AGV (one full lap)."""
        if self.loop_start is None:
            return max(0, len(self.path) - 1 - self.index)
        return len(self.path) - self.loop_start + max(0, self.loop_start - self.index)


@dataclass
class SnapshotResult:
    snapshot: FleetSnapshot
    stale: tuple[str, ...]  # planned as fixed obstacles (stale or bad data) or left out
    missing: tuple[str, ...]  # never reported: not in the snapshot at all
    notes: tuple[str, ...]  # why, per AGV
    # (AGV, stamp of the newest state heard or None, task id or '') per expected AGV: what
    # the snapshot was built from, published with the status so a bag replays exactly
    inputs: tuple[tuple[str, float | None, str], ...] = ()


class FleetTracker:
    """Latest state, task and route progress of every expected AGV; thread-safe.

    Args:
        cells: the discretised plant.
        routes: route database (loop routes and shortest paths).
        agv_ids: the AGVs to plan for, in snapshot order.
        config: planning parameters (horizon, follower look-ahead).
        off_plant_tolerance_m: farther than this from every cell centre is off the plant.
    """

    def __init__(self, cells: CellGraph, routes: RouteDatabase, agv_ids: Sequence[str],
                 config: PlanningConfig, off_plant_tolerance_m: float = 0.5):
        self.cells = cells
        self.routes = routes
        self.config = config
        self.off_plant_tolerance_m = float(off_plant_tolerance_m)
        self.tracks: dict[str, AgvTrack] = {a: AgvTrack(a) for a in agv_ids}
        self.lookahead = max(config.horizon_steps,
                             int(round(config.follower_lookahead_m / config.cell_length_m))) + 1
        self._cv = threading.Condition()

    @property
    def agv_ids(self) -> tuple[str, ...]:
        return tuple(self.tracks)

    def _unknown(self, agv_id: str) -> InputProblem:
        return InputProblem(
            "unknown_agv", agv_id,
            f"AGV id {agv_id!r} is not in this planner's fleet {sorted(self.tracks)}; add it "
            "to the planner's 'agv_ids' parameter (or the plant file's fleet) or fix the id",
        )

    def unknown_ids(self, ids: Iterable[str]) -> list[InputProblem]:
        return [self._unknown(a) for a in sorted(set(ids) - set(self.tracks))]

    # -- tasks ----------------------------------------------------------------------------

    def set_task(self, task: TaskSpec) -> InputProblem | None:
        """Adopt ``task`` for its AGV; its cell path is resolved at once when the AGV's
        position is known, else with the first good state."""
        with self._cv:
            tr = self.tracks.get(task.agv_id)
            if tr is None:
                return self._unknown(task.agv_id) if task.agv_id else InputProblem(
                    "bad_task", "?", f"task {task.task_id!r} has no agv_id; this planner does "
                    "not assign AGVs, set Task.agv_id")
            plant = self.cells.plant
            if task.route:
                if task.route not in plant.routes:
                    return InputProblem(
                        "bad_task", task.agv_id, f"task {task.task_id!r} names route "
                        f"{task.route!r}; the plant has {sorted(plant.routes)}")
            elif not task.stations:
                return InputProblem("bad_task", task.agv_id, f"task {task.task_id!r} has "
                                    "neither a route nor stations")
            else:
                bad = [s for s in task.stations if s not in plant.stations]
                if bad:
                    return InputProblem(
                        "bad_task", task.agv_id, f"task {task.task_id!r}: unknown station(s) "
                        f"{bad}; the plant has {sorted(plant.stations)}")
            if tr.task == task and tr.path is not None:
                return None  # the same task again (transient-local replay)
            tr.task, tr.path, tr.loop_start, tr.index, tr.task_problem = task, None, None, 0, ""
            if tr.cell is not None:
                self._resolve(tr)
            return None

    def _resolve(self, tr: AgvTrack) -> None:
        """Cell path of ``tr.task`` from where the AGV is (``tr.cell``)."""
        task, c = tr.task, tr.cell
        plant = self.cells.plant
        try:
            if task.route:
                route = plant.routes[task.route]
                path = self.routes.loop(task.route)
                if c not in path:
                    raise NoRouteError(f"AGV {tr.agv_id} at cell {c} is not on route "
                                       f"{task.route!r}; drive it onto the route or give it "
                                       "a station task")
                tr.path, tr.index = path, path.index(c)
                tr.loop_start = 0 if route.loop else None
            else:
                nodes = [plant.stations[s] for s in task.stations]
                head = list(self.path_from_cell(c, nodes[0]))
                tour = [head.pop()]  # the first station
                hops = list(zip(nodes, nodes[1:] + (nodes[:1] if task.loop else [])))
                for a, b in hops:
                    tour.extend(self.routes.shortest(a, b)[1:])
                if task.loop and len(tour) > 1:
                    tour.pop()  # back at the first station: the tour repeats from there
                tr.path, tr.index = tuple(head + tour), 0
                tr.loop_start = len(head) if task.loop and len(tour) > 1 else None
            tr.task_problem = ""
        except (NoRouteError, ValueError) as exc:
            tr.path, tr.loop_start, tr.task_problem = None, None, str(exc)

    def path_from_cell(self, c: CellId, node) -> tuple[CellId, ...]:
        """Cells from cell ``c`` (on a node or inside a lane) to plant node ``node``, along
        the lanes (shortest)."""
        loc = self.cells.locations[c]
        if loc.v is None:
            return self.routes.shortest(loc.u, node)
        best = None
        for a, b in ((loc.u, loc.v), (loc.v, loc.u)):
            seq = self.cells.lane_cells.get((a, b))
            if seq is None:
                continue
            try:
                rest = self.routes.shortest(b, node)
            except NoRouteError:
                continue
            cand = seq[seq.index(c):] + rest[1:]
            if best is None or len(cand) < len(best):
                best = cand
        if best is None:
            raise NoRouteError(f"no lane path from cell {c} to node {node!r}")
        return best

    # -- states ---------------------------------------------------------------------------

    def update_state(self, r: StateReport, topic_agv: str | None = None
                     ) -> InputProblem | None:
        """Take a state report; returns the problem when it is unusable (the AGV then counts
        as bad, a fixed obstacle at its last good cell, until a good report arrives)."""
        problem = check_state_report(r, topic_agv)
        key = topic_agv or r.agv_id
        with self._cv:
            tr = self.tracks.get(key)
            if tr is None:
                return problem or self._unknown(key)
            if math.isfinite(r.stamp_s):
                tr.heard_s = max(tr.heard_s, r.stamp_s)
            if problem is None:
                problem = self._apply_pose(tr, r)
            if problem is not None and r.stamp_s >= tr.stamp_s - EPS_T:
                tr.bad = problem  # the newest news about it is bad: an obstacle until fixed
            self._cv.notify_all()
            return problem

    def _apply_pose(self, tr: AgvTrack, r: StateReport) -> InputProblem | None:
        c, d = self.cells.nearest_cell(r.x, r.y)
        if d > self.off_plant_tolerance_m:  # reported even when out of order
            return InputProblem(
                "off_plant", tr.agv_id,
                f"pose ({r.x:.3f}, {r.y:.3f}) m is {d:.3f} m from the nearest lane cell {c} "
                f"at ({self.cells.xy[c, 0]:.2f}, {self.cells.xy[c, 1]:.2f}) (tolerance "
                f"{self.off_plant_tolerance_m} m); check the AGV's localisation and frame, "
                "or raise 'off_plant_tolerance_m'",
            )
        if r.stamp_s < tr.stamp_s - EPS_T:
            return None  # out of order (best-effort, several writers): keep the newer one
        if tr.path is not None:
            idx = self._locate(tr, np.array([r.x, r.y]))
            if idx is not None:
                tr.index, c = idx, tr.cell_at(idx)
            else:  # left its route: start the task again from where it is
                tr.path, tr.loop_start = None, None
        tr.cell, tr.stamp_s, tr.bad = c, r.stamp_s, None
        if tr.task is not None and tr.path is None:
            self._resolve(tr)
        return None

    def _locate(self, tr: AgvTrack, p: np.ndarray) -> int | None:
        """Index on the task path of the cell the AGV is at: the nearest point of the path's
        segments at or after the last known index (ties: the earliest), rounded to the
        nearer end. None when no segment is within the off-plant tolerance.

        The segments just ahead (a few horizons) are searched first, then one full lap."""
        xy = self.cells.xy
        n_seg = tr.segments_ahead()
        if n_seg == 0:
            d = float(np.hypot(*(p - xy[tr.cell_at(tr.index)])))
            return tr.index if d <= self.off_plant_tolerance_m else None
        window = 4 * (self.config.horizon_steps + 1)
        for n in sorted({min(n_seg, window), n_seg}):
            idx = [tr.cell_at(tr.index + k) for k in range(n + 1)]
            a, b = xy[idx[:-1]], xy[idx[1:]]
            d = b - a
            dd = np.einsum("ij,ij->i", d, d)
            s = np.clip(np.einsum("ij,ij->i", p - a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
            dist = np.hypot(*(p - (a + s[:, None] * d)).T)
            k = int(np.flatnonzero(dist <= dist.min() + 1e-9)[0])  # earliest of the nearest
            if dist[k] <= self.off_plant_tolerance_m:
                return tr.index + k + (1 if s[k] > 0.5 + 1e-9 else 0)
        return None

    def fresh(self, t_s: float, stale_after_s: float) -> tuple[set[str], set[str]]:
        """(AGVs with a good state stamped at or after ``t_s``, AGVs still expected to report:
        a good state within ``stale_after_s`` before ``t_s``)."""
        with self._cv:
            have = {a for a, tr in self.tracks.items() if tr.stamp_s >= t_s - EPS_T}
            live = {a for a, tr in self.tracks.items()
                    if tr.stamp_s >= t_s - stale_after_s - EPS_T}
            return have, live

    def wait_fresh(self, t_s: float, stale_after_s: float, timeout_s: float) -> bool:
        """Block (condition variable, no polling) until every live AGV has reported its state
        for instant ``t_s``, at most ``timeout_s`` wall seconds. True when all have."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while True:
                have, live = self.fresh(t_s, stale_after_s)
                if live <= have:
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)

    # -- snapshot -------------------------------------------------------------------------

    def snapshot(self, now_s: float, cycle: int, stale_after_s: float) -> SnapshotResult:
        """The fleet at ``now_s``: AGVs with fresh good data and a route are active; stale or
        bad ones are fixed obstacles at their last good cell; never-seen ones are left out
        (and listed as missing)."""
        agvs, stale, missing, notes = [], [], [], []
        with self._cv:
            for a, tr in self.tracks.items():
                if tr.cell is None:
                    missing.append(a)
                    stale.append(a)
                    notes.append(f"{a}: no usable state yet" + (f" ({tr.bad})" if tr.bad
                                                                 else ""))
                    continue
                age = now_s - tr.stamp_s
                if tr.bad is not None or age > stale_after_s + EPS_T:
                    # Under the command protocol it has followed its last command since (or
                    # stopped at its expiry): hold it there, as a fixed obstacle.
                    stale.append(a)
                    pred = self._predict(tr, now_s, anywhere=True)
                    cell = tr.cell if pred is None else pred[1]
                    why = (f"bad input: {tr.bad}" if tr.bad is not None
                           else f"state {age:.2f} s old (> {stale_after_s} s)")
                    notes.append(f"{a}: fixed obstacle at cell {cell}"
                                 + (f" (by its plan {tr.command.plan_id})" if pred else "")
                                 + f": {why}")
                    agvs.append(AgvSnapshot(a, (cell,), active=False))
                    continue
                if tr.path is None:
                    notes.append(f"{a}: no task" if tr.task is None else
                                 f"{a}: task {tr.task.task_id!r}: {tr.task_problem}")
                    agvs.append(AgvSnapshot(a, (tr.cell,), active=False))
                    continue
                index = tr.index
                if age > EPS_T:  # lagging (not stale): where its command has taken it by now
                    pred = self._predict(tr, now_s)
                    if pred is not None:
                        index = pred[0]
                        notes.append(f"{a}: state {age:.2f} s old; at cell {pred[1]} by its "
                                     f"plan {tr.command.plan_id}")
                ahead = []
                for k in range(self.lookahead):
                    c = tr.cell_at(index + k)
                    if c is None:
                        break
                    ahead.append(c)
                agvs.append(AgvSnapshot(a, tuple(ahead), active=len(ahead) > 1))
            inputs = tuple((a, tr.heard_s if math.isfinite(tr.heard_s) else None,
                            tr.task.task_id if tr.task is not None else "")
                           for a, tr in self.tracks.items())
        return SnapshotResult(FleetSnapshot(tuple(agvs), time_s=now_s, cycle=cycle),
                              tuple(stale), tuple(missing), tuple(notes), inputs)

    def note_commands(self, commands: Iterable[CommandSpec]) -> None:
        """Remember what each AGV was told (to predict where a lagging AGV is)."""
        with self._cv:
            for c in commands:
                tr = self.tracks.get(c.agv_id)
                if tr is not None:
                    tr.command = c

    def _predict(self, tr: AgvTrack, now_s: float, anywhere: bool = False
                 ) -> tuple[int | None, CellId] | None:
        """(path index, cell) of an AGV at ``now_s`` whose last state is older: under the
        command protocol it follows its last valid command, and stops at its expiry. None
        when the state does not show it following the command (then it stands where it was
        seen). ``anywhere``: also when the cell is not ahead on its task path (index None)."""
        cmd = tr.command
        if cmd is None or not cmd.waypoints:
            return None
        then = command_cell_at(cmd, tr.stamp_s)
        nxt = command_cell_at(cmd, tr.stamp_s + self.config.dt_s)
        if tr.cell not in (then, nxt):
            return None
        c_now = command_cell_at(cmd, now_s)
        if c_now is None or c_now == tr.cell:
            return None
        if tr.path is not None:
            for k in range(1, 2 * (self.config.horizon_steps + 1)):
                if tr.cell_at(tr.index + k) == c_now:
                    return tr.index + k, c_now
        return (None, c_now) if anywhere else None

    def task_done(self, agv_id: str) -> bool:
        """The AGV's task path has ended (a non-loop task) and it is at its last cell."""
        with self._cv:
            tr = self.tracks[agv_id]
            return (tr.path is not None and tr.loop_start is None
                    and tr.index >= len(tr.path) - 1)


# ---------------------------------------------------------------------------------------------
# Commands


@dataclass(frozen=True)
class WaypointSpec:
    stamp_s: float
    x: float
    y: float
    cell: CellId


@dataclass(frozen=True)
class CommandSpec:
    """A RouteCommand as plain values: be at ``waypoints[k]`` at its stamp; expires at
    ``stamp_s + valid_for_s``."""

    agv_id: str
    plan_id: int
    stamp_s: float
    waypoints: tuple[WaypointSpec, ...]
    valid_for_s: float
    hold: bool
    frame_id: str = "map"

    @property
    def expires_s(self) -> float:
        return self.stamp_s + self.valid_for_s


def command_cell_at(cmd: CommandSpec, t_s: float) -> CellId | None:
    """The cell an AGV following ``cmd`` has reached at ``t_s``: the last waypoint stamped at
    or before ``min(t_s, expiry)`` (it stops at expiry); None before the first waypoint."""
    t = min(t_s, cmd.expires_s)
    cell = None
    for w in cmd.waypoints:
        if w.stamp_s <= t + EPS_T:
            cell = w.cell
        else:
            break
    return cell


def build_commands(plan: Plan, plan_time_s: float, cells: CellGraph, dt_s: float,
                   valid_for_s: float, plan_id: int, frame_id: str = "map"
                   ) -> list[CommandSpec]:
    """One timed route per AGV of ``plan``: waypoint k at ``plan_time_s + k·dt_s`` is the
    plan's cell at step k; ``hold`` when the AGV does not move over the whole horizon."""
    out = []
    for i, a in enumerate(plan.agv_ids):
        traj = [int(c) for c in plan.trajectories[i]]
        wps = tuple(WaypointSpec(plan_time_s + k * dt_s, float(cells.xy[c, 0]),
                                 float(cells.xy[c, 1]), c) for k, c in enumerate(traj))
        out.append(CommandSpec(a, plan_id, plan_time_s, wps, valid_for_s,
                               all(c == traj[0] for c in traj), frame_id))
    return out


def executed_working_rate(plan: Plan, snapshot: FleetSnapshot, execute_steps: int) -> float:
    """Fraction of the AGVs with a task (active) that advance in the executed part of the
    plan (steps 0..E)."""
    active = [i for i, a in enumerate(snapshot.agvs) if a.active]
    if not active:
        return 0.0
    tr = plan.trajectories
    moved = sum(1 for i in active if (tr[i, 1:execute_steps + 1] != tr[i, :execute_steps]).any())
    return moved / len(active)


# ---------------------------------------------------------------------------------------------
# One planning cycle, with a deadline


@dataclass
class CycleOutcome:
    """A cycle's plan (always validated) and what happened."""

    plan: Plan
    fallback: str  # '' when the controller's own plan was used unchanged
    solve_wall_s: float
    requested: str  # name of the controller asked
    validation_ok: bool
    notes: list[str] = field(default_factory=list)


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

    def run(self, snapshot: FleetSnapshot, deadline_s: float) -> CycleOutcome:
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
            controller = self._controller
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
            except Exception as exc:  # a controller bug must not stop the fleet
                why = f"{requested} failed: {type(exc).__name__}: {exc}"
        solve_wall = time.perf_counter() - t0
        fallback = ""
        if plan is not None:
            verdict = self._check(snapshot, plan)
            if verdict is None:
                fallback = plan.fallback
            else:
                why = f"validator rejected {requested}'s plan: {verdict}"
                plan = None
        if plan is None:
            plan, used = self._fallback(snapshot)
            fallback = f"{used}: {why}"
            notes.append(fallback)
        ok = plan.validation is not None and plan.validation.ok
        self._discarded, self._previous = self._previous, (snapshot.time_s, plan)
        return CycleOutcome(plan, fallback, solve_wall, requested, ok, notes)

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
        emergency = bool(plan.info.get("emergency")) or (traj == traj[:, :1]).all()
        verdict = self.validator.validate(snapshot, traj, allow_preexisting=emergency)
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
