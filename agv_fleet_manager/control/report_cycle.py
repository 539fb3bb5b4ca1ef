"""One planning cycle from state reports, as the ``planner`` node runs it, without ROS
(issue 15 item 1: AGVs that report on their own clock, at 0.2 to 50 Hz, each its own).

At the cycle's instant ``due`` (the timer's):

1. Wait for the live AGVs' states of that instant, at most ``state_sync_timeout_s`` and never
   more than STATE_WAIT_SHARE of the period: a slow reporter never holds the cycle back. Once
   cycles plan ahead (the clock runs on), not at all: the plan is from predictions anyway.
   While the clock stands still (lockstep), up to ``state_sync_timeout_s`` in all: plant time
   waits too, and a lockstep run stays the same run however loaded the machine.
2. Choose the plan's instant. When the clock has stood still while waiting (a lockstep
   simulated clock: nothing moves while the planner plans) it is ``due`` itself. Otherwise
   the AGVs drive on while the planner plans, so the plan is for ``plan_ahead_s`` later (more
   when recent cycles took longer to get their commands out, up to ``command_validity_s`` −
   a step: :meth:`ReportCycle.lead_s`),
   rounded up onto the grid of time steps the commands run on: each AGV is planned from where
   its command puts it then (the tracker's prediction, with the uncertainty its state's age
   gives: :mod:`.regions`), and the solver's deadline is cut so that the plan is out
   ``delivery_margin_s`` before that instant (plus ``late_tolerance_s``): out means handed
   to the middleware, so the deadline also leaves the time recent cycles took from a plan
   ready to its commands built and sent (a thousand of them take a good part of a second).
3. Plan (:meth:`.fleet.FleetManager.plan_cycle`: the controller with its deadline, the
   validator, the fallbacks).
4. A plan that would be out after its instant + ``late_tolerance_s`` (a plan ahead: after
   its instant − ``delivery_margin_s`` + ``late_tolerance_s``) is not handed out: judged when
   it is ready (with the slowest recent build and send), and again when its commands are
   built (with the slowest recent send). The AGVs keep their
   commands, which were planned together. Handed out later, some AGVs would take the new
   plan after its instant while their neighbours already drive it (or the other way round):
   each plan is safe, the mix of the two is not. Otherwise the commands: for a plan ahead
   of now, each command starts with the AGV's previous command from the last time step up
   to the plan's instant (the same motion it is executing), so that a vehicle can take it
   at once; an AGV not on such a command holds where it is planned from.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from .fleet import CycleDecision, FleetManager
from .hazard import NEWER_S
from .messages import (
    EPS_T,
    IN_CELL_SHARE,
    CommandSpec,
    WaypointSpec,
    build_commands,
    command_cell_at,
)
from .params import PlannerNodeConfig
from .regions import STANDING_MPS

#: the most of a period a cycle waits for the states of its instant
STATE_WAIT_SHARE = 0.1
#: node-clock seconds kept free between the solver's deadline and the plan's instant
PUBLISH_MARGIN_S = 0.05
#: the lead covers the slowest of the last LEAD_WINDOW cycles (from the instant to commands
#: sent, or for a plan dropped as late to when they would have been) plus
#: ``delivery_margin_s``, for the commands to reach the AGVs
LEAD_WINDOW = 10
#: while the clock stands still (lockstep), the state wait goes on in slices of this (wall
#: s), each ending with a look at the clock
STILL_CLOCK_SLICE_S = 0.05
#: a hold this far (m) or more behind its AGV's newest report is moved to it
#: (:meth:`ReportCycle._holds_not_behind`)
HOLD_BEHIND_M = 0.01
#: a solve is never given less than this (wall s); a plan that then comes too late is not
#: handed out, and the AGVs keep their commands
MIN_DEADLINE_S = 0.05


@dataclass
class CycleResult:
    """What one cycle decided (the node publishes it)."""

    cycle: int
    due_s: float  # the timer's instant
    instant_s: float  # the plan's instant (due_s, or ahead of it)
    decision: CycleDecision
    commands: list[CommandSpec] = field(default_factory=list)  # empty: nothing handed out
    synced: bool = True  # every live AGV's state for due_s arrived within the wait
    late_s: float = 0.0  # how long after instant_s the plan was ready
    ready_s: float | None = None  # clock when the plan was ready (None: no plan)
    built_s: float | None = None  # clock when its commands were built
    not_published: str = ""  # why the plan was not handed out
    notes: list[str] = field(default_factory=list)
    stops: list[str] = field(default_factory=list)  # AGVs that stopped since, who was held


class ReportCycle:
    """The cycle of the node (and of any host that feeds reports on a clock).

    Args:
        manager: the fleet manager the reports go to.
        desk: the task desk (``step(now, unavailable)``, ``unavailable(now, stale_after)``)
            or None.
    """

    def __init__(self, manager: FleetManager, desk=None):
        self.manager = manager
        self.desk = desk
        self.cycle = 0
        self._origin: float | None = None  # the time-step grid of the commands
        self._last_instant = -math.inf
        # (cycle, due -> its commands out, s): those of the last LEAD_WINDOW cycles count
        self._took: deque[tuple[int, float]] = deque(maxlen=LEAD_WINDOW)
        self._build: deque[float] = deque(maxlen=LEAD_WINDOW)  # plan ready -> commands built
        self._send: deque[float] = deque(maxlen=LEAD_WINDOW)  # commands built -> out

    def hand_out_s(self) -> tuple[float, float]:
        """(build, send): the slowest of the last LEAD_WINDOW plans handed out from ready
        to its commands built, and from built to out (s; 0 before any was handed out)."""
        return max(self._build, default=0.0), max(self._send, default=0.0)

    def _recent_took(self) -> float | None:
        """The slowest of the last LEAD_WINDOW cycles from due to commands out (s; a plan
        dropped as late: to when they would have been), None if none of them counts. By
        cycle, not by entry: a host that does not report its hand-outs (a simulated clock
        that delivers at the solve's end) must not keep one slow cycle's lead for good."""
        xs = [s for c, s in self._took if c > self.cycle - LEAD_WINDOW]
        return max(xs) if xs else None

    def lead_s(self, cfg: PlannerNodeConfig) -> float:
        """How far ahead of the cycle instant to plan: ``plan_ahead_s``, or more when recent
        cycles took longer to hand their commands out (plus ``delivery_margin_s`` for them
        to reach the AGVs), at most :meth:`max_lead_s`."""
        need = (self._recent_took() or 0.0) + cfg.delivery_margin_s
        return min(max(cfg.plan_ahead_s, need), self.max_lead_s(cfg))

    @staticmethod
    def max_lead_s(cfg: PlannerNodeConfig) -> float:
        """The farthest ahead a cycle plans: its commands last ``command_validity_s``, and
        the next plan starts where one of them puts its AGV, a step before it ends (a
        period at least). Capped at a period, a cycle that took longer than a period less
        the delivery margin (a thousand AGVs standing still, every one waiting) made every
        plan late, and the fleet never drove again."""
        return max(cfg.planning.period_s, cfg.command_validity_s - cfg.planning.dt_s)

    def instant(self, due_s: float, now_s: float, cfg: PlannerNodeConfig) -> float:
        """The plan's instant for a cycle due at ``due_s`` when the clock reads ``now_s``."""
        dt = cfg.planning.dt_s
        if cfg.plan_ahead_s <= 0 or now_s - due_s <= EPS_T:  # the clock stands still
            self._origin = due_s
            return due_s
        want = due_s + self.lead_s(cfg)
        if self._origin is None:
            self._origin = want
        elif want - self._origin > 10 * cfg.planning.horizon_s + 1e3:
            # moved up by whole steps (float precision), never off the grid: a grid moved
            # to a lead's fraction of a step put every AGV's new command out of step with
            # the one it drove (commands behind AGVs, up to 0.5 m, every ~1050 s)
            self._origin += math.floor((want - self._origin) / dt) * dt
        k = math.ceil((want - self._origin) / dt - 0.25)  # up to a quarter step less ahead
        took = self._recent_took()
        if took is not None:  # never less than recent cycles took plus the delivery margin
            need = min(took + cfg.delivery_margin_s, self.max_lead_s(cfg))
            k = max(k, math.ceil((due_s + need - self._origin) / dt - EPS_T))
        t = self._origin + k * dt
        while t <= self._last_instant + EPS_T:
            t += dt
        return t

    def run(self, due_s: float, cfg: PlannerNodeConfig, clock: Callable[[], float],
            wait: bool = True, taking: Callable[[], None] | None = None) -> CycleResult:
        """One cycle due at ``due_s`` (node clock); ``clock()`` reads the node clock.
        ``wait``: wait (wall time) for the states of ``due_s``; hosts that deliver them
        before calling say False. ``taking()``: called when the wait is over, just before
        the fleet's snapshot is taken (the node stops taking states until its commands are
        out)."""
        m = self.manager
        planning = cfg.planning
        synced = True
        wait_s = min(cfg.state_sync_timeout_s, STATE_WAIT_SHARE * planning.period_s)
        if self._took:  # the clock runs on while we plan: plan ahead, from predictions
            wait_s = 0.0
        if wait and wait_s > 0:
            synced = m.tracker.wait_fresh(due_s, cfg.stale_after_s, wait_s)
            if not synced and clock() - due_s <= EPS_T:  # lockstep: plant time waits too
                synced = self._wait_while_clock_stands(due_s, cfg, clock, wait_s)
                wait_s = max(wait_s, cfg.state_sync_timeout_s)
        t = self.instant(due_s, clock(), cfg)
        self._last_instant = t
        ahead = t > due_s + EPS_T
        m.tracker.clock_runs = ahead  # states stamped ahead of arrival: as of arrival
        # staleness is judged now, at the cycle's instant: planning ahead ages no state
        stale_s = cfg.stale_after_s + (t - due_s)
        if self.desk is not None:
            self.desk.step(t, self.desk.unavailable(t, stale_s))
        self.cycle += 1
        deadline = cfg.deadline_s
        # a plan ahead must be out a delivery margin before its instant (+ the tolerance)
        latest = cfg.late_tolerance_s - (cfg.delivery_margin_s if ahead else 0.0)
        build_s, send_s = self.hand_out_s() if ahead else (0.0, 0.0)
        if ahead:
            deadline = max(MIN_DEADLINE_S, min(deadline, t + latest - PUBLISH_MARGIN_S
                                               - build_s - send_s - clock()))
        if taking is not None:
            taking()
        hazards = m.hazards
        decision = m.plan_cycle(t, self.cycle, stale_after_s=stale_s,
                                deadline_s=deadline, require_all=cfg.require_all_agvs)
        res = CycleResult(self.cycle, due_s, t, decision, synced=synced)
        res.stops.extend(m.take_hazard_notes())
        if not synced:
            res.notes.append("some AGV states for this instant did not arrive within "
                             f"{wait_s:g} s")
        if ahead:
            res.notes.append(f"planned for {t - due_s:.2f} s after the cycle instant, from "
                             "positions predicted along the AGVs' commands")
        out = decision.outcome
        if out is None:
            return res
        now = clock()
        res.late_s, res.ready_s = now - t, now
        if res.late_s + build_s + send_s > latest:
            return self._drop_late(res, due_s, now, "ready", build_s + send_s,
                                   "to build and send its commands", cfg, ahead)
        # Under the tracker's lock from here until the commands are the tracker's: a stop
        # reported meanwhile (another thread) comes either before (this plan is dropped) or
        # after (its holds are newer than these commands).
        with m.tracker.lock:
            if m.hazards != hazards:  # an AGV stopped while this cycle planned (.hazard)
                m.discard()
                res.not_published = (
                    "an AGV reported STATUS_ERROR while this cycle planned (its plan had it "
                    "drive on); not published: the AGVs keep their commands, those near it "
                    "hold (the notes say who)")
                return res
            cmds = build_commands(out.plan, t, m.cells, planning.dt_s,
                                  cfg.command_validity_s, self.cycle, cfg.frame_id)
            cmds = [c for c in cmds if not m.is_ghost(c.agv_id)]
            if ahead:
                cmds = self._with_prefix(cmds, now, t, planning.dt_s)
            cmds = self._newer_than_sent(self._holds_not_behind(
                self._starts_where_reported(cmds)))
            res.built_s = clock()
            if res.built_s - t + send_s > latest:  # building took longer than it used to
                return self._drop_late(res, due_s, res.built_s, "built", send_s,
                                       "to send them", cfg, ahead)
            m.hand_out(out.plan, cmds)
        res.commands = cmds
        return res

    def _drop_late(self, res: CycleResult, due_s: float, at_s: float, what: str,
                   more_s: float, more: str, cfg: PlannerNodeConfig, ahead: bool
                   ) -> CycleResult:
        """``res``'s plan, ``what`` (ready, built) at ``at_s`` and out ``more_s`` later, is
        late: not handed out (the manager's fallbacks go on from the plan before), with the
        reason. A plan ahead counts in the lead with when it would have been out, so the
        next cycles plan at least that far ahead: learning only from plans handed out, a
        fleet whose cycles became slower than the lead (more AGVs, a slower backend, a
        loaded machine) would never get a plan again."""
        self.manager.discard()
        if ahead:
            self._took.append((self.cycle, at_s - due_s + more_s))
        t = res.instant_s
        margin = (f" - delivery_margin_s = {cfg.delivery_margin_s}: the commands could "
                  "reach some AGVs after the instant" if ahead else "")
        then = (f" + {more_s:.3f} s {more} (the slowest of the last {LEAD_WINDOW} cycles)"
                if more_s > 0 else "")
        res.not_published = (
            f"plan for t = {t:.3f} s {what} {at_s - t:.3f} s after its instant{then} (> "
            f"late_tolerance_s = {cfg.late_tolerance_s}{margin}); not published, the AGVs "
            "keep their previous commands")
        return res

    def _wait_while_clock_stands(self, due_s: float, cfg: PlannerNodeConfig,
                                 clock: Callable[[], float], waited_s: float) -> bool:
        """After the short wait: while the clock still reads ``due_s`` (a lockstep clock,
        which stands still until this cycle's status is out: waiting costs no plant time),
        go on waiting for the states of ``due_s``, up to ``state_sync_timeout_s`` in all.
        Planning without one would start that AGV where its older state and command put it
        (a plan that depends on wall-clock timing: the lockstep run would not be the same
        run every time). True when every live AGV's state for ``due_s`` came."""
        end = time.monotonic() + cfg.state_sync_timeout_s - waited_s
        while clock() - due_s <= EPS_T:
            left = end - time.monotonic()
            if left <= 0:
                return False
            if self.manager.tracker.wait_fresh(due_s, cfg.stale_after_s,
                                               min(left, STILL_CLOCK_SLICE_S)):
                return True
        return False

    def _starts_where_reported(self, cmds: list[CommandSpec]) -> list[CommandSpec]:
        """A command of an AGV whose newest report says it stands in the command's first
        cell starts at that report's position, not the cell's centre: its waypoints in that
        cell (all of them, for a hold) are there. An AGV that stopped off the centre (it
        ignores its commands, broke down mid-move, or was held where it was: .hazard) is
        never told a place behind where it says it is (issue 15 item 2). A moving one keeps
        the centre here: it is past its report by now, unless it was ahead of its schedule
        (:meth:`_holds_not_behind` then moves its hold to the report)."""
        out = []
        cells = self.manager.cells
        with self.manager.tracker.lock:
            tracks = self.manager.tracker.tracks
            for c in cmds:
                tr = tracks.get(c.agv_id)
                pose = tr.pose_xy if tr is not None else None
                if (c.waypoints and pose is not None
                        and abs(tr.pose_speed_mps) < STANDING_MPS
                        and cells.nearest_cell(pose[0], pose[1], c.waypoints[0].cell)[0]
                        == c.waypoints[0].cell):
                    x, y = float(pose[0]), float(pose[1])
                    w0, wps = c.waypoints[0], list(c.waypoints)
                    nxt = next((w for w in wps if w.cell != w0.cell), None)
                    cx, cy = cells.xy[w0.cell]
                    # on a move, only from a place past the centre towards the next cell (from
                    # one short of it the first move would be longer than a step's drive)
                    if nxt is None or (x - cx) * (nxt.x - cx) + (y - cy) * (nxt.y - cy) >= 0:
                        for k, w in enumerate(wps):
                            if w.cell != w0.cell:
                                break
                            wps[k] = replace(w, x=x, y=y)
                        c = replace(c, waypoints=tuple(wps))
                out.append(c)
        return out

    def _holds_not_behind(self, cmds: list[CommandSpec]) -> list[CommandSpec]:
        """A hold whose place lies behind its AGV's newest report, along the heading it
        reported, within a cell of it, is at that report instead (issue 15 item 2: a hold
        is at or ahead of the last reported position). It happens where the plan's cell is
        behind the vehicle: one ahead of its schedule and past the centre of the cell it is
        predicted in, or one whose reports were refused for a while (a duplicate id, a bad
        state) and that drove on meanwhile. Held where it last said it was, it stops there
        (or, if it still moves, a little beyond), never back; a report farther than a cell
        away (another vehicle's under a duplicate id, a jump), or not in a cell (off its
        lane: a waypoint's position is in its cell, TimedWaypoint.msg), is not taken."""
        out = []
        cells = self.manager.cells
        reach = self.manager.config.cell_length_m
        with self.manager.tracker.lock:
            tracks = self.manager.tracker.tracks
            for c in cmds:
                tr = tracks.get(c.agv_id)
                pose = tr.pose_xy if tr is not None else None
                if (c.hold and c.waypoints and pose is not None
                        and math.isfinite(tr.pose_yaw)):
                    x, y = float(pose[0]), float(pose[1])
                    u = (math.cos(tr.pose_yaw), math.sin(tr.pose_yaw))
                    if any(math.hypot(w.x - x, w.y - y) <= reach
                           and (x - w.x) * u[0] + (y - w.y) * u[1] > HOLD_BEHIND_M
                           for w in c.waypoints):
                        cell, off = cells.nearest_cell(x, y, c.waypoints[0].cell)
                        if off > IN_CELL_SHARE * cells.cell_length_m:
                            out.append(c)  # off its lane: no place in a cell to hold at
                            continue
                        c = replace(c, waypoints=tuple(replace(w, x=x, y=y, cell=int(cell))
                                                       for w in c.waypoints))
                out.append(c)
        return out

    def _newer_than_sent(self, cmds: list[CommandSpec]) -> list[CommandSpec]:
        """Each command newer than the last one its AGV was sent: an out-of-cycle hold
        (:mod:`.hazard`) is stamped when it is sent, which can be after this plan's first
        time step, and an AGV takes only a newer command. Such a command's stamp moves just
        past the hold's; its waypoints and expiry stay. (Cycles' own stamps grow by a
        period: for them this changes nothing.)"""
        out = []
        with self.manager.tracker.lock:
            tracks = self.manager.tracker.tracks
            for c in cmds:
                tr = tracks.get(c.agv_id)
                prev = tr.command if tr is not None else None
                if prev is not None and c.stamp_s <= prev.stamp_s + EPS_T:
                    st = prev.stamp_s + NEWER_S
                    c = replace(c, stamp_s=st, valid_for_s=c.expires_s - st)
                out.append(c)
        return out

    def handed_out(self, res: CycleResult, now_s: float) -> None:
        """The host has sent ``res``'s commands at ``now_s`` (node clock): later cycles plan
        far enough ahead for that, and leave their solves the time to build and send them."""
        if res.instant_s > res.due_s:
            self._took.append((res.cycle, now_s - res.due_s))
            if res.ready_s is not None and res.built_s is not None:
                self._build.append(max(0.0, res.built_s - res.ready_s))
                self._send.append(max(0.0, now_s - res.built_s))

    def _with_prefix(self, cmds: list[CommandSpec], now_s: float, t_s: float, dt: float
                     ) -> list[CommandSpec]:
        """Each command from the last time step at or before ``now_s`` on: the AGV's
        previous command up to ``t_s`` where the plan starts it where that command puts it
        at ``t_s`` (up to its expiry, then standing where it ends: a lead that grew by more
        than the validity less a period puts the instant after it), else holding at its
        start."""
        g0 = self._origin + math.floor((now_s - self._origin) / dt + EPS_T) * dt
        steps = []
        g = g0
        while g < t_s - EPS_T:
            steps.append(g)
            g += dt
        if not steps:
            return cmds
        out = []
        with self.manager.tracker.lock:
            tracks = self.manager.tracker.tracks
            for c in cmds:
                w0 = c.waypoints[0]
                prev = tracks[c.agv_id].command if c.agv_id in tracks else None
                follow = (prev is not None and prev.waypoints
                          and command_cell_at(prev, t_s) == w0.cell)
                pre = []
                for g in steps:
                    cell = command_cell_at(prev, g) if follow else None
                    if cell is None:
                        cell = w0.cell
                    x, y = self.manager.cells.xy[cell]
                    pre.append(WaypointSpec(g, float(x), float(y), int(cell)))
                wps = tuple(pre) + c.waypoints
                # a hold: every cell the same (c.hold: those of the plan are w0's)
                hold = c.hold and all(p.cell == w0.cell for p in pre)
                out.append(replace(c, stamp_s=steps[0], waypoints=wps,
                                   valid_for_s=c.valid_for_s + (t_s - steps[0]), hold=hold))
        return out
