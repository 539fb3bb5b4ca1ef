"""Route progress from state reports: each pose is mapped to a cell and located along the
AGV's route (a route can pass a cell twice: the occurrence at or after the last known index
wins); stale, missing, malformed, off-plant and unknown AGVs are flagged, and the snapshot is
built. An AGV whose data is stale or bad is planned as a fixed obstacle (``active=False``) at
its last good cell (or where its last command has taken it by now)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ..core.cells import CellGraph, CellId
from ..core.routes import NoRouteError, RouteDatabase
from ..core.types import AgvSnapshot, FleetSnapshot, PlanningConfig
from .messages import (
    EPS_T,
    STATUS_ERROR,
    STATUS_WORKING,
    CommandSpec,
    InputProblem,
    StateReport,
    TaskSpec,
    check_state_report,
    command_cell_at,
    command_xy_at,
)
from .vehicle import Vehicle

#: a state stamped more than this plus one period ahead of the host's clock is refused (s;
#: the period: a simulated clock may advance once per cycle, after the states for it)
FUTURE_TOLERANCE_S = 0.5
#: a state stamped more than this behind the host's clock is refused (s)
PAST_LIMIT_S = 30.0
#: an AGV whose reports jump impossibly this many times within DUPLICATE_WINDOW_S (s) has a
#: duplicate id; it counts as one until no report has jumped for DUPLICATE_WINDOW_S
DUPLICATE_JUMPS = 3
DUPLICATE_WINDOW_S = 10.0
#: an AGV farther than this many cells (and at least 0.6 m) from where its command puts it
COMPLIANCE_TOLERANCE_CELLS = 1.2
#: ... in COMPLIANCE_STRIKES commands in a row is non-compliant, and stays so this long
#: (s, report stamps) after it last was
COMPLIANCE_HOLD_S = 10.0
COMPLIANCE_STRIKES = 2  # commands in a row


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
        self.tracks: dict[str, Vehicle] = {a: Vehicle(a) for a in agv_ids}
        self.lookahead = max(config.horizon_steps,
                             int(round(config.follower_lookahead_m / config.cell_length_m))) + 1
        self._cv = threading.Condition()

    @property
    def lock(self) -> threading.Condition:
        """Held while the tracks change (re-entrant): the fleet manager holds it too."""
        return self._cv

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

    def _resolve(self, tr: Vehicle) -> None:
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

    def update_state(self, r: StateReport, topic_agv: str | None = None,
                     now_s: float | None = None) -> InputProblem | None:
        """Take a state report; returns the problem when it is unusable (the AGV then counts
        as bad, a fixed obstacle at its last good cell, until a good report arrives).
        ``now_s``: the host's clock when the report arrived; a stamp more than
        FUTURE_TOLERANCE_S + one period ahead of it or PAST_LIMIT_S behind it is refused as
        such."""
        problem = check_state_report(r, topic_agv)
        key = topic_agv or r.agv_id
        if problem is None and now_s is not None and math.isfinite(now_s):
            problem = self._check_stamp(r, key, now_s,
                                        FUTURE_TOLERANCE_S + self.config.period_s)
        with self._cv:
            tr = self.tracks.get(key)
            if tr is None:
                return problem or self._unknown(key)
            if math.isfinite(r.stamp_s):
                tr.heard_s = max(tr.heard_s, r.stamp_s)
            if problem is None:
                problem = self._apply_pose(tr, r)
                if problem is None and r.stamp_s >= tr.stamp_s - EPS_T:  # the newest
                    tr.working = r.status == STATUS_WORKING
                    problem = self._compliance(tr, r)
                if problem is None and r.status == STATUS_ERROR:
                    problem = InputProblem(
                        "agv_error", tr.agv_id, f"it reports STATUS_ERROR at cell {tr.cell} "
                        "(broken down, stopped, not in automatic mode or its connection lost: "
                        "its adapter's log says which); a fixed obstacle there until it "
                        "reports another status")
            if problem is not None and r.stamp_s >= tr.stamp_s - EPS_T:
                tr.bad = problem  # the newest news about it is bad: an obstacle until fixed
            self._cv.notify_all()
            return problem

    @staticmethod
    def _check_stamp(r: StateReport, agv: str, now_s: float, tolerance_s: float
                     ) -> InputProblem | None:
        ahead = r.stamp_s - now_s
        if ahead > tolerance_s:
            return InputProblem(
                "future_stamp", agv, f"header.stamp {r.stamp_s:.3f} s is {ahead:.2f} s in the "
                f"future of the planner's clock ({now_s:.3f} s; tolerance "
                f"{tolerance_s:g} s); synchronise the AGV's clock with the planner's "
                "(NTP/PTP, or both on /clock with use_sim_time)")
        if -ahead > PAST_LIMIT_S:
            return InputProblem(
                "past_stamp", agv, f"header.stamp {r.stamp_s:.3f} s is {-ahead:.1f} s in the "
                f"past of the planner's clock ({now_s:.3f} s; limit {PAST_LIMIT_S} s): a "
                "delayed or replayed state, or an unsynchronised clock; synchronise the "
                "AGV's clock with the planner's")
        return None

    def _duplicate(self, tr: Vehicle, r: StateReport, c: int) -> InputProblem | None:
        """Reports that cannot all come from one vehicle: a pose farther from the last one
        than the AGV can drive in the time between, again and again (two publishers of one
        id, two vehicles with the same id). Then every report is refused until none has
        jumped for DUPLICATE_WINDOW_S; the cells they came from are obstacles
        (:attr:`Vehicle.ghost_cells`)."""
        last, tr.pose_xy = tr.pose_xy, (r.x, r.y, r.stamp_s)  # the previous report's
        if tr.cell is None or last is None:
            return None
        dt = max(r.stamp_s - last[2], 0.0)
        reach = 1.5 * self.config.speed_mps * dt + self.config.cell_length_m + 0.5
        jump = math.hypot(r.x - last[0], r.y - last[1])
        if jump > reach:
            tr.jumps = [t for t in tr.jumps if t > r.stamp_s - DUPLICATE_WINDOW_S]
            tr.jumps.append(r.stamp_s)
            tr.jump_cells.add(int(c))
            if len(tr.jumps) >= DUPLICATE_JUMPS:
                tr.duplicate_until = r.stamp_s + DUPLICATE_WINDOW_S
        if r.stamp_s < tr.duplicate_until:
            tr.ghost_cells = frozenset(tr.jump_cells | {int(c)}) - {tr.cell}
            return InputProblem(
                "duplicate_id", tr.agv_id,
                f"duplicate id: reports under {tr.agv_id!r} jump between ({last[0]:.2f}, "
                f"{last[1]:.2f}) and ({r.x:.2f}, {r.y:.2f}) m, {len(tr.jumps)} times in "
                f"{DUPLICATE_WINDOW_S} s, farther than it can drive: two publishers or two "
                "vehicles use this id; give each vehicle its own id. Until no report has "
                f"jumped for {DUPLICATE_WINDOW_S} s it is an obstacle at cells "
                f"{sorted(tr.ghost_cells | {tr.cell})}")
        if tr.ghost_cells:
            tr.ghost_cells, tr.jump_cells, tr.jumps = frozenset(), set(), []
        return None

    def _compliance(self, tr: Vehicle, r: StateReport) -> InputProblem | None:
        """An AGV that does not follow its commands (moving when told to hold, too fast, off
        its route, not moving) is non-compliant: an uncontrolled obstacle where it reports
        itself, until it has complied for COMPLIANCE_HOLD_S. Each plan starts where the AGV
        is, so one command shows little: a command ends with a strike when some report
        during it was farther than the tolerance (COMPLIANCE_TOLERANCE_CELLS cells, at
        least 0.6 m) from where it put the AGV at that report's stamp; COMPLIANCE_STRIKES
        commands in a row, or one report three tolerances off, make it non-compliant."""
        cmd = tr.command
        tol = max(0.6, COMPLIANCE_TOLERANCE_CELLS * self.config.cell_length_m)
        if cmd is None or not cmd.waypoints or r.stamp_s < cmd.waypoints[0].stamp_s - EPS_T:
            return self._still_noncompliant(tr, r, None)
        if tr.off_plan != cmd.plan_id:  # the previous command is over: judge it
            if tr.off_plan is not None:
                tr.strikes = tr.strikes + 1 if tr.max_off > tol else 0
            tr.off_plan, tr.max_off = cmd.plan_id, 0.0
        ex, ey = command_xy_at(cmd, r.stamp_s)
        off = math.hypot(r.x - ex, r.y - ey)
        tr.max_off = max(tr.max_off, off)
        strikes = tr.strikes + (1 if tr.max_off > tol else 0)
        if strikes < COMPLIANCE_STRIKES and off <= 3 * tol:
            return self._still_noncompliant(tr, r, None)
        tr.noncompliant_until = r.stamp_s + COMPLIANCE_HOLD_S
        how = ("moving while told to hold" if cmd.hold else
               "not where its commands put it (standing, too slow or too fast, or off its "
               "route)")
        return self._still_noncompliant(tr, r, InputProblem(
            "non_compliant", tr.agv_id,
            f"non-compliant: at ({r.x:.2f}, {r.y:.2f}) m, {off:.2f} m from where plan "
            f"{cmd.plan_id} puts it at {r.stamp_s:.2f} s ({ex:.2f}, {ey:.2f}), off by more "
            f"than {tol:.2f} m in {strikes} command(s) in a row: {how}; planned as an "
            "uncontrolled obstacle where it reports itself until it has followed its "
            f"commands for {COMPLIANCE_HOLD_S} s; check its drive, its localisation and that "
            "it runs this planner's commands"))

    @staticmethod
    def _still_noncompliant(tr: Vehicle, r: StateReport, p: InputProblem | None
                            ) -> InputProblem | None:
        if p is not None:
            tr.noncompliant = p
            return p
        if tr.noncompliant is not None and r.stamp_s < tr.noncompliant_until:
            return tr.noncompliant  # not yet long enough compliant again
        tr.noncompliant = None
        return None

    def _apply_pose(self, tr: Vehicle, r: StateReport) -> InputProblem | None:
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
        dup = self._duplicate(tr, r, c)
        if dup is not None:
            return dup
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

    def _locate(self, tr: Vehicle, p: np.ndarray) -> int | None:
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
                    # not along its command: it does not follow it
                    own = tr.bad is not None and tr.bad.kind == "non_compliant"
                    pred = None if own else self._predict(tr, now_s, anywhere=True)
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

    def _predict(self, tr: Vehicle, now_s: float, anywhere: bool = False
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


