"""When the lockstep simulation clock may advance (the ``sim_clock`` node's logic).

The clock publishes plant time in steps of ``step_s``. After publishing instant t it waits
until every live AGV has reported its state for t, and, at multiples of the planner's period,
until the planner has published its status for t (so the commands of that cycle are out
before the AGVs move on). Then it advances at once: plant time runs as fast as the nodes
keep up, never ahead of them. A node that does not answer within ``wait_timeout_s`` (wall;
``plan_wait_timeout_s`` for the planner) is waited for no longer that step; an AGV silent
for ``live_window_s`` of plant time is not waited for at all, nor is a planner with no
status publisher left.

With ``sync_commands``, a cycle also waits, from each live AGV the planner's status says it
commanded, for a second state for that instant (the mock AGVs publish one right after each
command): so no AGV moves on before it has its command, and a lockstep run is the same run
every time. Which AGVs were commanded is read from the status (:func:`commanded_agvs`), not
from the commands themselves: that would be one more subscription per AGV.

The clock hearing an AGV does not mean that the planner does: DDS matches each pair of nodes
on its own, and a pair can take seconds (wall) to match, long after both have matched the
clock. A planner status that carries its inputs says which AGVs the planner has heard from
(:func:`planner_unheard`): before the first step the clock waits until such a status names
every AGV it hears (the planner's start-up status carries no inputs: nothing to wait for);
while it runs, as long as the newest status says the planner has not heard from AGVs that
the clock hears (start-up, a planner restart), plant time runs no faster than wall time
(:meth:`LockstepClock.pace`): the planner holds every AGV until it has heard them all
(``require_all_agvs``), and at full speed plant time would run on through cycle after cycle
of holds in the fraction of a second that the matching still takes.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator, Mapping, Sequence

from .config import ClockConfig

EPS = 1e-6


class LockstepClock:
    def __init__(self, cfg: ClockConfig):
        self.cfg = cfg
        self.live_window_s = max(4 * cfg.step_s, 2.0)

    def times(self) -> Iterator[float]:
        """Instants after the start: start + k·step (no accumulated rounding), to the end."""
        k = 1
        while True:
            t = self.cfg.start_time_s + k * self.cfg.step_s
            if self.cfg.end_time_s and t > self.cfg.end_time_s + EPS:
                return
            yield round(t, 9)
            k += 1

    def plan_due(self, t: float) -> bool:
        p = self.cfg.sync_period_s
        if p <= 0 or t <= self.cfg.start_time_s + EPS:
            return False
        n = t / p
        return abs(n - round(n)) < EPS

    def startup_missing(self, agv_stamps: Mapping[str, float], status_seen: bool,
                        clock_subscribers: int, unheard: Sequence[str] = ()) -> list[str]:
        """What the clock still waits for before the first step. ``unheard``: AGVs the
        planner's status says it has not heard from (:func:`planner_unheard`; none when its
        status does not say)."""
        miss = [f"state of {a}" for a in self.cfg.agv_ids if a not in agv_stamps]
        if self.cfg.sync_period_s > 0 and not status_seen:
            miss.append("the planner's status")
        miss += [f"the planner's first state of {a}" for a in unheard]
        if clock_subscribers < self.cfg.expected_clock_subscribers:
            miss.append(f"/clock subscribers ({clock_subscribers} of "
                        f"{self.cfg.expected_clock_subscribers})")
        return miss

    @staticmethod
    def pace(t: float, since: tuple[float, float], wall_now: float) -> float:
        """Wall seconds to wait after instant ``t`` so that plant time runs no faster than
        wall time from ``since`` = (wall time, plant time) on: while the planner has not heard
        every AGV (:func:`planner_unheard`)."""
        return max(0.0, (t - since[1]) - (wall_now - since[0]))

    def live(self, t: float, agv_stamps: Mapping[str, float]) -> list[str]:
        """AGVs heard from within ``live_window_s`` before ``t`` (the others are not waited
        for)."""
        return [a for a in self.cfg.agv_ids
                if agv_stamps.get(a, -1e18) >= t - self.live_window_s - EPS]

    def missing(self, t: float, agv_stamps: Mapping[str, float], status_stamp: float | None,
                planner_present: bool, *, commanded: Collection[str] | None = None,
                states_at_t: Mapping[str, int] | None = None) -> list[str]:
        """What instant ``t`` still waits for (empty: advance).

        ``commanded`` (``sync_commands``): the AGVs the planner's status for ``t`` says it
        sent a command (:func:`commanded_agvs`; None: unknown, do not wait for them);
        ``states_at_t``: how many states the clock has seen from each AGV stamped ``t``."""
        live = self.live(t, agv_stamps)
        miss = [a for a in live if agv_stamps[a] < t - EPS]
        if not (self.plan_due(t) and planner_present):
            return miss
        if status_stamp is None or status_stamp < t - EPS:
            miss.append("planner status")
            return miss
        if self.cfg.sync_commands and commanded:
            counts = states_at_t or {}
            miss += [f"state of {a} after its command" for a in live
                     if a in commanded and abs(agv_stamps[a] - t) < EPS
                     and counts.get(a, 0) < 2]
        return miss


def commanded_agvs(agv_count: int, backend: str, input_agvs: Sequence[str],
                   input_state_stamps_s: Sequence[float]) -> set[str] | None:
    """The AGVs a planner status says were sent a command: the plan covers every AGV it has
    heard from (``input_state_stamps_s`` >= 0), ``agv_count`` of them; none when the plan was
    not published (``backend`` 'previous': ready too late). None when the two disagree (an
    AGV heard only with bad data is not in the plan): then do not wait for commands."""
    if backend == "previous" or agv_count == 0:
        return set()
    heard = {a for a, t in zip(input_agvs, input_state_stamps_s) if t >= 0.0}
    return heard if len(heard) == agv_count else None


def planner_unheard(input_agvs: Sequence[str], input_state_stamps_s: Sequence[float],
                    heard: Collection[str]) -> list[str] | None:
    """The AGVs of ``heard`` (those the clock hears now) that a planner status says the
    planner has never heard from (stamp < 0: DDS has not matched its reader with their
    writers yet). None when the status does not say (no inputs: the planner's start-up
    status)."""
    if not input_agvs:
        return None
    never = {a for a, t in zip(input_agvs, input_state_stamps_s) if t < 0.0}
    return [a for a in heard if a in never]


class PendingAgvs:
    """Which AGVs the current instant still waits for, kept up to date message by message, so
    that the clock runs the full check (:meth:`LockstepClock.missing`, a pass over the whole
    fleet) only when the instant may be complete, not on every message (a large fleet sends
    several per AGV and instant). Only a wake-up filter: the full check decides.

    An AGV is done for instant ``t`` when its newest state is stamped ``t`` (or later) and,
    if it was commanded at ``t`` (:meth:`commanded`), it has reported twice at ``t`` (the mock
    AGVs report once more right after each command).
    """

    def __init__(self):
        self.t: float | None = None
        self.pending: set[str] = set()
        self.commanded_at: set[str] = set()

    def _done(self, a: str, stamp: float, count: int) -> bool:
        if stamp < self.t - EPS:
            return False
        return a not in self.commanded_at or stamp > self.t + EPS or count >= 2

    def start(self, t: float, live, stamps: Mapping[str, float],
              counts: Mapping[str, int]) -> None:
        """Instant ``t`` begins; ``live``: the AGVs it waits for."""
        self.t = t
        self.commanded_at = set()
        self.pending = {a for a in live
                        if not self._done(a, stamps.get(a, -1e18), counts.get(a, 0))}

    def commanded(self, agvs, stamps: Mapping[str, float], counts: Mapping[str, int]) -> bool:
        """The planner's status for ``t`` says ``agvs`` got a command: each owes a state after
        it. True when nothing is pending (time to run the full check)."""
        if self.t is None:
            return False
        self.commanded_at = set(agvs)
        for a in self.commanded_at:
            if not self._done(a, stamps.get(a, -1e18), counts.get(a, 0)):
                self.pending.add(a)
        return not self.pending

    def update(self, a: str, stamp: float, count: int) -> bool:
        """AGV ``a`` reported; True when nothing is pending any more because of this (time to
        run the full check)."""
        if self.t is None or a not in self.pending or not self._done(a, stamp, count):
            return False
        self.pending.discard(a)
        return not self.pending
