"""Judgements on one AGV's state reports, beyond their own contents (issue 15 items 1, 3, 4):
a stamp in the future or far in the past, a duplicate id (reports that cannot all come from
one vehicle), and non-compliance (an AGV that does not follow its commands). Each returns the
:class:`~.messages.InputProblem` that makes the report unusable, or None. Used by
:class:`~.tracking.FleetTracker` under its lock; they read and update the
:class:`~.vehicle.Vehicle` they are given and nothing else.
"""

from __future__ import annotations

import math

from ..core.types import PlanningConfig
from .messages import InputProblem, StateReport, command_xy_at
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
#: ... in COMPLIANCE_STRIKES commands in a row (or once COMPLIANCE_FAR tolerances off) is
#: non-compliant, and stays so until it has followed its commands this long (s, stamps)
COMPLIANCE_HOLD_S = 10.0
COMPLIANCE_STRIKES = 2  # commands in a row
COMPLIANCE_FAR = 2.0  # tolerances
STILL_M = 0.05  # reports within this (m) of each other stand still
TOO_FAST = 1.25  # a reported speed above this many times the plant's speed


def compliance_tolerance_m(config: PlanningConfig) -> float:
    """How far (m) a report may be from where its command puts the AGV at its stamp."""
    return max(0.6, COMPLIANCE_TOLERANCE_CELLS * config.cell_length_m)


def check_stamp(r: StateReport, agv: str, now_s: float, tolerance_s: float
                ) -> InputProblem | None:
    """A stamp more than ``tolerance_s`` ahead of the host's clock ``now_s``, or more than
    PAST_LIMIT_S behind it."""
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


def judge_duplicate(tr: Vehicle, r: StateReport, c: int, config: PlanningConfig
                    ) -> InputProblem | None:
    """Reports that cannot all come from one vehicle: a pose farther from the last one than
    the AGV can drive in the time between, again and again (two publishers of one id, two
    vehicles with the same id). Then every report is refused until none has jumped for
    DUPLICATE_WINDOW_S; the cells they came from are obstacles (:attr:`Vehicle.ghost_cells`).
    ``c``: the report's cell."""
    last, tr.pose_xy = tr.pose_xy, (r.x, r.y, r.stamp_s)  # the previous report's
    if tr.cell is None or last is None:
        return None
    dt = max(r.stamp_s - last[2], 0.0)
    reach = 1.5 * config.speed_mps * dt + config.cell_length_m + 0.5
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


def judge_compliance(tr: Vehicle, r: StateReport, config: PlanningConfig
                     ) -> InputProblem | None:
    """An AGV that does not follow its commands (moving when told to hold, too fast, off its
    route, not moving) is non-compliant: an uncontrolled obstacle where it reports itself,
    with a region kept clear round it that grows with the time it has been non-compliant
    (:mod:`.regions`), until it has complied for COMPLIANCE_HOLD_S. A command ends with a
    strike when some report during it was farther than the tolerance
    (:func:`compliance_tolerance_m`) from where it put the AGV at that report's stamp;
    COMPLIANCE_STRIKES commands in a row, or one report COMPLIANCE_FAR tolerances off, make it
    non-compliant. Plans start where the command before put the AGV (not where it reports
    itself) when it follows that command, so an AGV that drives its own way drifts off
    from command to command."""
    cmd = tr.command_at(r.stamp_s)  # the command in force when it reported
    tol = compliance_tolerance_m(config)
    if cmd is None:
        return _still_noncompliant(tr, r, None)
    if tr.off_plan != cmd.plan_id:  # the previous command is over: judge it
        if tr.off_plan is not None:
            tr.strikes = tr.strikes + 1 if tr.max_off > tol else 0
        tr.off_plan, tr.max_off = cmd.plan_id, 0.0
    ex, ey = command_xy_at(cmd, r.stamp_s)
    off = math.hypot(r.x - ex, r.y - ey)
    tr.max_off = max(tr.max_off, off)
    strikes = tr.strikes + (1 if tr.max_off > tol else 0)
    away = _off_route_m(cmd, r.x, r.y)  # from every point of the commanded route
    told = _told_while_standing(tr, r, cmd)
    fast = r.speed_mps > TOO_FAST * config.speed_mps + 0.05
    tr.speed_seen = max(0.9 * tr.speed_seen, r.speed_mps)
    if (strikes < COMPLIANCE_STRIKES and off <= COMPLIANCE_FAR * tol and away <= tol
            and told <= tol and not fast):
        return _still_noncompliant(tr, r, None)
    if tr.noncompliant is None:
        tr.noncompliant_since = r.stamp_s
    tr.noncompliant_until = r.stamp_s + COMPLIANCE_HOLD_S
    tr.still_at, tr.told_m = (r.x, r.y, r.stamp_s), 0.0  # judged: count afresh from here
    how = (f"too fast: {r.speed_mps:.2f} m/s, the plant's speed is {config.speed_mps} m/s"
           if fast else
           f"off its commanded route ({away:.2f} m from it)" if away > tol else
           f"standing while its commands moved it {told:.2f} m" if told > tol else
           "moving while told to hold" if cmd.hold else
           "not where its commands put it (standing, too slow or too fast)")
    return _still_noncompliant(tr, r, InputProblem(
        "non_compliant", tr.agv_id,
        f"non-compliant: at ({r.x:.2f}, {r.y:.2f}) m, {off:.2f} m from where plan "
        f"{cmd.plan_id} puts it at {r.stamp_s:.2f} s ({ex:.2f}, {ey:.2f}), off by more "
        f"than {tol:.2f} m in {strikes} command(s) in a row: {how}; planned as an "
        "uncontrolled obstacle where it reports itself, kept clear of by a region that "
        "grows with the time it is non-compliant, until it has followed its commands for "
        f"{COMPLIANCE_HOLD_S} s; check its drive, its localisation and that it runs this "
        "planner's commands"))


def _told_while_standing(tr: Vehicle, r: StateReport, cmd) -> float:
    """How far (m) the commands have moved ``tr`` since its reports last moved (each plan
    starts a standing AGV where it stands, so no one command shows much)."""
    last = tr.still_at
    if last is None or math.hypot(r.x - last[0], r.y - last[1]) > STILL_M:
        tr.still_at, tr.told_m = (r.x, r.y, r.stamp_s), 0.0
        return 0.0
    if r.stamp_s > last[2]:
        a = command_xy_at(cmd, max(last[2], cmd.waypoints[0].stamp_s))
        b = command_xy_at(cmd, r.stamp_s)
        tr.told_m += math.hypot(b[0] - a[0], b[1] - a[1])
        tr.still_at = (last[0], last[1], r.stamp_s)
    return tr.told_m


def _off_route_m(cmd, x: float, y: float) -> float:
    """Distance (m) of (x, y) from the polyline of ``cmd``'s waypoints."""
    wps = cmd.waypoints
    best = math.hypot(x - wps[0].x, y - wps[0].y)
    for a, b in zip(wps, wps[1:]):
        dx, dy = b.x - a.x, b.y - a.y
        dd = dx * dx + dy * dy
        f = 0.0 if dd <= 0 else min(max(((x - a.x) * dx + (y - a.y) * dy) / dd, 0.0), 1.0)
        best = min(best, math.hypot(x - a.x - f * dx, y - a.y - f * dy))
    return best


def _still_noncompliant(tr: Vehicle, r: StateReport, p: InputProblem | None
                        ) -> InputProblem | None:
    if p is not None:
        tr.noncompliant = p
        return p
    if tr.noncompliant is not None and r.stamp_s < tr.noncompliant_until:
        return tr.noncompliant  # not yet long enough compliant again
    tr.noncompliant = None
    return None
