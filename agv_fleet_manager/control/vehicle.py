"""One AGV as the fleet manager knows it: its task, where it is along its route, what it was
last told, and the state of the coordination rules that concern it.

A route is ``path`` (cells); from ``loop_start`` on it repeats (``None``: it ends at its
last cell, the task's goal), so the AGV's cell is ``cell_at(index)`` with ``index`` only ever
growing along one path. The coordination rules (:mod:`.coordination`) replace the path (a
detour, a way to a refuge, a maneuver's part) and start again at index 0; the tracker
(:mod:`.tracking`) moves ``index`` on from state reports, the simulator from its motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..core.cells import CellId
from .messages import CommandSpec, InputProblem, TaskSpec


@dataclass
class Vehicle:
    """Per-AGV state of :class:`~.fleet.FleetManager` (mutable; owned by it alone)."""

    agv_id: str
    # -- task and route progress
    task: TaskSpec | None = None
    path: tuple[CellId, ...] | None = None
    loop_start: int | None = None
    index: int = 0
    cell: CellId | None = None  # last known cell (``cell_at(index)`` while on its path)
    done: bool = False  # its task has ended and it parks where it is
    priority_route: bool = False  # on a route with the circumference priority (conventional)
    # -- tracking (state reports)
    stamp_s: float = -math.inf  # stamp of the last good state
    bad: InputProblem | None = None  # the latest report was unusable
    heard_s: float = -math.inf  # stamp of the newest report of any kind (replay input)
    task_problem: str = ""
    command: CommandSpec | None = None  # the last command sent to it
    commands: tuple[CommandSpec, ...] = ()  # the last few, oldest first (command_at)
    followed: CommandSpec | None = None  # the command in force at its newest state, if that
    # state is where the command put it (else None)
    idle_seen: bool = False  # no command was in force at its newest state (it stood)
    # the chain of commands since its newest state, folded as commands leave ``commands``:
    # the last command of the chain among those that left (None: none left yet), and
    # whether one of them did not go on from where the one before put it
    chain: CommandSpec | None = None
    chain_broken: bool = False
    chain_cells: dict = field(default_factory=dict)  # cell -> latest stamp the chain's
    # folded commands put it there (its trail beyond the history: regions.trail)
    working: bool = False  # its newest report says STATUS_WORKING (a pick or drop going on)
    pose_xy: tuple[float, float, float] | None = None  # the last in-order report: x, y, stamp
    pose_speed_mps: float = math.nan  # and the speed it reported
    pose_yaw: float = math.nan  # and its heading (rad; from the report's orientation)
    # -- duplicate id (reports that jump impossibly; see report_checks.judge_duplicate)
    jumps: list = field(default_factory=list)  # stamps of impossible jumps in the window
    jump_cells: set = field(default_factory=set)  # cells the jumping reports came from
    duplicate_until: float = -math.inf  # stamp until which its reports are refused
    ghost_cells: frozenset = frozenset()  # obstacle cells besides its own, while duplicate
    # -- compliance (report_checks.judge_compliance)
    off_plan: int | None = None  # the command being judged, and how far off it was at worst
    max_off: float = 0.0
    strikes: int = 0  # commands in a row it was off
    noncompliant: InputProblem | None = None  # why it is non-compliant, while it is
    noncompliant_until: float = -math.inf
    noncompliant_since: float = math.inf  # stamp of the report that made it non-compliant
    still_at: tuple[float, float, float] | None = None  # where its reports stand still: x, y,
    told_m: float = 0.0  # stamp of the last one; and how far its commands moved it since
    speed_seen: float = 0.0  # the highest speed it reported lately (decays per report)
    # -- report rate (FleetTracker: staleness scales with it)
    interval_s: float = 0.0  # running mean of the time between its in-order reports
    # -- coordination (detours, standoffs, maneuvers; see .coordination)
    still_steps: int = 0  # steps in a row it had a task and did not move
    aside: bool = False  # moved off its goal to let another pass; on its way back
    yield_to: int | None = None  # giving way (standoff rule): index of the AGV it yields to
    yield_goal: int = -1  # the goal cell it resumes afterwards
    yield_steps: int = 0
    pen: tuple | None = None  # remembered penalised tree (goal, dist, next) and steps left
    pen_left: int = 0
    pen_key: tuple | None = None  # what it was computed from: (goal, cell, still cells)
    pen_step: int = -1  # the coordinator's step it was computed at
    age_steps: int = 0  # steps since it last came to rest at a goal (standoff rule "age")
    best_togo: float = math.inf  # least distance to its goal so far, and steps since then
    no_progress_steps: int = 0
    progress_goal: int = -1
    pushed_by: set = field(default_factory=set)  # AGVs it left its goal for (standoff rule)
    home_best: float = math.inf  # least distance to its own goal since it last had a new one
    home_goal: int = -1
    stale_steps: int = 0  # steps since then that it came no nearer (maneuver trigger)
    parked_steps: int = 0  # steps at its goal since it last came back there
    maneuver: object | None = None  # the coordinated maneuver it takes part in
    maneuver_slot: int = -1  # its index among the maneuver's members
    maneuver_home: int = -1  # the cell it heads for once the maneuver is over
    maneuver_parked: bool = False  # was parked at its goal when the maneuver began
    maneuver_arrived: float | None = None  # when it came to rest at its goal in the maneuver

    def command_at(self, t_s: float) -> CommandSpec | None:
        """The command in force at ``t_s``: the newest sent whose route starts by then."""
        for c in reversed(self.commands):
            if c.waypoints and c.waypoints[0].stamp_s <= t_s + 1e-6:
                return c
        return None

    @property
    def loop(self) -> bool:
        """Its route repeats (a fixed loop, or a looping station tour)."""
        return self.loop_start is not None

    @property
    def has_task(self) -> bool:
        return not self.done

    def cell_at(self, i: int) -> CellId | None:
        L = len(self.path)
        if i < L:
            return self.path[i]
        if self.loop_start is None:
            return None
        return self.path[self.loop_start + (i - self.loop_start) % (L - self.loop_start)]

    def path_ahead(self, n: int, index: int | None = None) -> tuple[CellId, ...]:
        """The next ``n`` cells of its route from where it is, or from route index
        ``index`` (fewer where the route ends)."""
        if self.path is None:
            return () if self.cell is None else (self.cell,)
        i = self.index if index is None else index
        if self.loop_start is None:  # the cells of cell_at up to the route's end
            return tuple(self.path[i : i + max(n, 0)])
        out = []
        for k in range(n):
            c = self.cell_at(i + k)
            if c is None:
                break
            out.append(c)
        return tuple(out)

    @property
    def at_end(self) -> bool:
        """On a route that ends, at its last cell."""
        return (self.path is not None and self.loop_start is None
                and self.index >= len(self.path) - 1)

    def follow(self, path: tuple[CellId, ...], loop_start: int | None = None,
               index: int = 0) -> None:
        """Take ``path`` as its route, standing at ``path[index]``."""
        self.path, self.loop_start, self.index = tuple(path), loop_start, index
        self.cell = self.cell_at(index)

    def advance(self, k: int = 1) -> None:
        """``k`` cells further along its route."""
        self.index += k
        self.cell = self.cell_at(self.index)

    def park(self) -> None:
        """Its task has ended: it stands where it is."""
        self.done = True
        self.follow((self.cell,))

    def segments_ahead(self) -> int:
        """Path segments from ``index`` on worth searching for the AGV (one full lap)."""
        if self.loop_start is None:
            return max(0, len(self.path) - 1 - self.index)
        return len(self.path) - self.loop_start + max(0, self.loop_start - self.index)
