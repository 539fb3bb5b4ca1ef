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
from dataclasses import dataclass, field, replace

import numpy as np

from ..core.cells import CellGraph, CellId
from ..core.routes import NoRouteError, RouteDatabase
from ..core.types import AgvSnapshot, FleetSnapshot, PlanningConfig
from .chain import fold, predict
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
    yaw_of,
)
from .regions import STANDING_MPS, straddled, trail, uncontrolled_region
from .report_checks import FUTURE_TOLERANCE_S, check_stamp, judge_compliance, judge_duplicate
from .vehicle import Vehicle

#: an AGV's state is stale after this many of its own report intervals (at least
#: stale_after_s); the interval counts up to MAX_INTERVAL_S (s)
STALE_INTERVALS = 2.5
#: commands remembered per AGV, to judge a state by the one in force at its stamp
COMMAND_HISTORY = 4
MAX_INTERVAL_S = 10.0
#: a route segment locates an AGV only within this share of a cell of its distance to the
#: plant's nearest cell (_locate)
LOCATE_SLACK = 0.25


@dataclass
class SnapshotResult:
    snapshot: FleetSnapshot
    stale: tuple[str, ...]  # planned as fixed obstacles (stale or bad data) or left out
    missing: tuple[str, ...]  # never reported: not in the snapshot at all
    notes: tuple[str, ...]  # why, per AGV
    # (AGV, stamp of the newest state heard or None, task id or '') per expected AGV: what
    # the snapshot was built from, published with the status so a bag replays exactly
    inputs: tuple[tuple[str, float | None, str], ...] = ()
    # cells the others keep the safety distance from, per AGV: where it may be besides its
    # entry's cell (an old state's uncertainty, a non-compliant AGV's region; :mod:`.regions`)
    regions: dict[str, frozenset[int]] = field(default_factory=dict)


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
        # the host's clock runs on while it plans (wall time; set by the cycle): a state
        # stamped ahead of its arrival is taken as of its arrival (as_of_arrival)
        self.clock_runs = False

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
            problem = check_stamp(r, key, now_s, FUTURE_TOLERANCE_S + self.config.period_s)
            r = self.as_of_arrival(r, now_s)
        with self._cv:
            tr = self.tracks.get(key)
            if tr is None:
                return problem or self._unknown(key)
            if math.isfinite(r.stamp_s):
                tr.heard_s = max(tr.heard_s, r.stamp_s)
            if problem is None:
                problem = self._apply_pose(tr, r)
                if (problem is None and r.stamp_s >= tr.stamp_s - EPS_T  # the newest
                        and r.status != STATUS_ERROR):  # (stopped: said below)
                    tr.working = r.status == STATUS_WORKING
                    problem = judge_compliance(tr, r, self.config)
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

    def as_of_arrival(self, r: StateReport, now_s: float | None) -> StateReport:
        """``r`` stamped no later than its arrival ``now_s`` while the clock runs on
        (``clock_runs``): a state cannot come from the future, so a stamp ahead of the host's
        clock is the AGV's clock running fast, and the pose is where it was on arrival.
        Taken at its word, the AGV would be planned from there at an instant it has driven
        past (the soak's future_s breaches). While the clock stands still (lockstep) a stamp
        up to a period ahead is the AGVs' clock tick arriving before the planner's, and
        kept."""
        if (self.clock_runs and now_s is not None and math.isfinite(now_s)
                and math.isfinite(r.stamp_s) and r.stamp_s > now_s + EPS_T):
            return replace(r, stamp_s=float(now_s))
        return r

    def _apply_pose(self, tr: Vehicle, r: StateReport) -> InputProblem | None:
        c, d = self.cells.nearest_cell(r.x, r.y, tr.cell)  # (tr.cell: a hint, no more)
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
        tr.pose_yaw = yaw_of(r.quaternion)  # (pose_xy: judge_duplicate sets it)
        dup = judge_duplicate(tr, r, c, self.config)
        if dup is not None:
            return dup
        tr.pose_speed_mps = float(r.speed_mps)
        if tr.path is not None:
            idx = self._locate(tr, np.array([r.x, r.y]), d)
            if idx is not None:
                tr.index, c = idx, tr.cell_at(idx)
            else:  # left its route: start the task again from where it is
                tr.path, tr.loop_start = None, None
        gap = r.stamp_s - tr.stamp_s
        if EPS_T < gap < math.inf:  # the report rate, to judge staleness by
            tr.interval_s = gap if tr.interval_s <= 0 else 0.8 * tr.interval_s + 0.2 * gap
        repeat = abs(gap) <= EPS_T  # the newest state again (sent twice, replayed)
        tr.cell, tr.stamp_s, tr.bad = c, r.stamp_s, None
        if not repeat:  # (a repeat would lose the chain: its command may have left the
            # history since)
            then = tr.command_at(r.stamp_s)
            dt = self.config.dt_s
            tr.followed = then if then is not None and c in (
                command_cell_at(then, r.stamp_s), command_cell_at(then, r.stamp_s + dt)
            ) else None
            tr.idle_seen = then is None
            tr.chain, tr.chain_broken = None, False  # the chain begins again from this state
            tr.chain_cells = {}
        if tr.task is not None and tr.path is None:
            self._resolve(tr)
        return None

    def _locate(self, tr: Vehicle, p: np.ndarray, near_m: float = 0.0) -> int | None:
        """Index on the task path of the cell the AGV is at: the nearest point of the path's
        segments at or after the last known index (ties: the earliest), rounded to the
        nearer end. None when no segment is within the off-plant tolerance.

        The segment that ends at the last known index counts too, on its three quarters
        nearer that index (an AGV rounded up to its next cell is still on it, or a little
        behind by its localisation's noise), unless the way on turns back over it. Without
        it, a tour that comes back over the same cells (a spur, a two-way aisle) passes the
        AGV's point again later, nearer than the cell it was rounded to, and the index
        jumped to the way back (bug B of the soak). The segments just ahead (a few horizons)
        are searched first, then one full lap. A segment counts only within LOCATE_SLACK
        of a cell of ``near_m`` (the distance to the nearest cell of the plant): one that
        merely passes within the tolerance of the AGV, which stands on a cell of the route
        further on (after an off-route fault), put it on the wrong cell, and every command
        was refused."""
        xy = self.cells.xy
        n_seg = tr.segments_ahead()
        within = min(self.off_plant_tolerance_m,
                     near_m + LOCATE_SLACK * self.config.cell_length_m)
        if n_seg == 0:
            d = float(np.hypot(*(p - xy[tr.cell_at(tr.index)])))
            return tr.index if d <= within else None
        back = 1 if tr.index > 0 else 0
        window = 4 * (self.config.horizon_steps + 1)
        for n in sorted({min(n_seg, window), n_seg}):
            idx = [tr.cell_at(tr.index + k) for k in range(-back, n + 1)]
            a, b = xy[idx[:-1]], xy[idx[1:]]
            d = b - a
            dd = np.einsum("ij,ij->i", d, d)
            s = np.clip(np.einsum("ij,ij->i", p - a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
            dist = np.hypot(*(p - (a + s[:, None] * d)).T)
            if back and (s[0] < 0.25 or idx[0] == idx[2]):
                dist[0] = np.inf  # at the cell before (it does not drive backwards), or the
                # way on turns back over it (a dead end, a detour out and back): it is on that
            k = int(np.flatnonzero(dist <= dist.min() + 1e-9)[0])  # earliest of the nearest
            if dist[k] <= within:
                return max(tr.index, tr.index - back + k + (1 if s[k] > 0.5 + 1e-9 else 0))
        return None

    @staticmethod
    def stale_limit(tr: Vehicle, stale_after_s: float) -> float:
        """Age (s) beyond which ``tr``'s state is stale: ``stale_after_s``, or
        STALE_INTERVALS of its own report interval for an AGV that reports more slowly
        (a 0.2 Hz reporter is not stale between two reports)."""
        return max(stale_after_s, STALE_INTERVALS * min(tr.interval_s, MAX_INTERVAL_S))

    def fresh(self, t_s: float, stale_after_s: float) -> tuple[set[str], set[str]]:
        """(AGVs with a good state stamped at or after ``t_s``, AGVs still expected to report:
        a good state within ``stale_after_s`` before ``t_s``)."""
        with self._cv:
            have = {a for a, tr in self.tracks.items() if tr.stamp_s >= t_s - EPS_T}
            live = {a for a, tr in self.tracks.items()
                    if tr.stamp_s >= t_s - self.stale_limit(tr, stale_after_s) - EPS_T}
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
        regions: dict[str, frozenset[int]] = {}
        lagging = []  # (age, AGV, cell, plan) of those planned where their command puts them
        with self._cv:
            for a, tr in self.tracks.items():
                if tr.cell is None:
                    missing.append(a)
                    stale.append(a)
                    notes.append(f"{a}: no usable state yet" + (f" ({tr.bad})" if tr.bad
                                                                 else ""))
                    continue
                age = now_s - tr.stamp_s
                limit = self.stale_limit(tr, stale_after_s)
                if tr.bad is not None or age > limit + EPS_T:
                    # Under the command protocol it has followed its last command since (or
                    # stopped at its expiry): hold it there, as a fixed obstacle.
                    stale.append(a)
                    # Not along its command when it does not follow it (non-compliant), or
                    # says it has stopped (STATUS_ERROR: broken down, or it refused a command)
                    own = tr.bad is not None and tr.bad.kind == "non_compliant"
                    stopped = tr.bad is not None and tr.bad.kind == "agv_error"
                    pred = (None if own or stopped
                            else predict(tr, now_s, self.config, anywhere=True))
                    cell = tr.cell if pred is None else pred[1]
                    why = (f"bad input: {tr.bad}" if tr.bad is not None
                           else f"state {age:.2f} s old (> {limit:g} s)")
                    if own:
                        regions[a] = uncontrolled_region(self.cells, self.config, tr, now_s)
                    elif pred is not None:  # it may have stopped anywhere since its state
                        regions[a] = trail(tr, now_s, 0.0, cell) | ({tr.cell} - {cell})
                    elif stopped and (between := straddled(self.cells, tr)):
                        regions[a] = between  # stopped between two cells' centres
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
                    pred = predict(tr, now_s, self.config)
                    if pred is not None:
                        index = pred[0]
                        behind = trail(tr, now_s, self.config.dt_s, pred[1])
                        if behind:
                            regions[a] = behind
                        lagging.append((age, a, pred[1], tr.command.plan_id))
                if (a not in regions and abs(tr.pose_speed_mps) < STANDING_MPS
                        and (tr.command is None or tr.command.hold)
                        and (between := straddled(self.cells, tr))):
                    regions[a] = between  # told to stand, between two cells' centres
                ahead = tr.path_ahead(self.lookahead, index)
                agvs.append(AgvSnapshot(a, ahead, active=len(ahead) > 1))
            inputs = tuple((a, tr.heard_s if math.isfinite(tr.heard_s) else None,
                            tr.task.task_id if tr.task is not None else "")
                           for a, tr in self.tracks.items())
        if lagging:  # the normal case when planning ahead: one note, after the others
            age, a, cell, plan = max(lagging)
            notes.append(f"{len(lagging)} AGV(s) planned where their commands put them, "
                         f"from states up to {age:.2f} s old ({a}: at cell {cell} by its "
                         f"plan {plan})")
        return SnapshotResult(FleetSnapshot(tuple(agvs), time_s=now_s, cycle=cycle),
                              tuple(stale), tuple(missing), tuple(notes), inputs, regions)

    def note_commands(self, commands: Iterable[CommandSpec]) -> None:
        """Remember what each AGV was told (to predict where a lagging AGV is)."""
        with self._cv:
            for c in commands:
                tr = self.tracks.get(c.agv_id)
                if tr is not None:
                    tr.command = c
                    kept = tr.commands + (c,)
                    while len(kept) > COMMAND_HISTORY:  # fold the oldest into the chain
                        fold(tr, kept[0], kept[1:])
                        kept = kept[1:]
                    tr.commands = kept

    def task_done(self, agv_id: str) -> bool:
        """The AGV's task path has ended (a non-loop task) and it is at its last cell."""
        with self._cv:
            tr = self.tracks[agv_id]
            return (tr.path is not None and tr.loop_start is None
                    and tr.index >= len(tr.path) - 1)


