"""When the lockstep simulation clock may advance (the ``sim_clock`` node's logic).

The clock publishes plant time in steps of ``step_s``. After publishing instant t it waits
until every live AGV has reported its state for t, and, at multiples of the planner's period,
until the planner has published its status for t (so the commands of that cycle are out
before the AGVs move on). Then it advances at once: plant time runs as fast as the nodes
keep up, never ahead of them. A node that does not answer within ``wait_timeout_s`` (wall;
``plan_wait_timeout_s`` for the planner) is waited for no longer that step; an AGV silent
for ``live_window_s`` of plant time is not waited for at all, nor is a planner with no
status publisher left.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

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
                        clock_subscribers: int) -> list[str]:
        """What the clock still waits for before the first step."""
        miss = [f"state of {a}" for a in self.cfg.agv_ids if a not in agv_stamps]
        if self.cfg.sync_period_s > 0 and not status_seen:
            miss.append("the planner's status")
        if clock_subscribers < self.cfg.expected_clock_subscribers:
            miss.append(f"/clock subscribers ({clock_subscribers} of "
                        f"{self.cfg.expected_clock_subscribers})")
        return miss

    def missing(self, t: float, agv_stamps: Mapping[str, float], status_stamp: float | None,
                planner_present: bool) -> list[str]:
        """What instant ``t`` still waits for (empty: advance)."""
        miss = [a for a in self.cfg.agv_ids
                if agv_stamps.get(a, -1e18) >= t - self.live_window_s - EPS
                and agv_stamps[a] < t - EPS]
        if self.plan_due(t) and planner_present and (status_stamp is None
                                                     or status_stamp < t - EPS):
            miss.append("planner status")
        return miss
