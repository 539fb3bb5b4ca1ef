"""A node process's JSON event lines in tests (the fleet_monitor's, the AGV emulator's):
taken as they come, with bounded waits on conditions. Not a test module."""

from __future__ import annotations

import queue
import time

import pytest

from agv_fleet_manager.ros import processes


class EventLines:
    """Subclasses say what to keep of each event (:meth:`_take`)."""

    who = "the monitor"  # named when it exits

    def __init__(self, proc, fleet):
        self.proc, self.fleet = proc, fleet
        self.lines = processes.JsonLines(proc.popen.stdout)

    def _take(self, ev: dict) -> None:
        raise NotImplementedError

    def logs(self) -> str:
        return "\n".join(f"--- {p.name} (rc {p.popen.poll()}):\n{processes.log_tail(p.log, 8)}"
                         for p in self.fleet.procs)

    def wait(self, pred, timeout_s: float, what: str) -> None:
        """Take events until ``pred()`` holds (checked after each batch), at most
        ``timeout_s``; the test fails with the nodes' logs when it times out or the process
        exits."""
        deadline = time.monotonic() + timeout_s
        while not pred():
            left = deadline - time.monotonic()
            if left <= 0:
                pytest.fail(f"timed out after {timeout_s} s waiting for {what}\n{self.logs()}")
            try:
                ev = self.lines.get(min(left, 0.5))
                while True:
                    if ev is None:
                        pytest.fail(f"{self.who} exited while waiting for {what}\n"
                                    f"{self.logs()}")
                    self._take(ev)
                    ev = self.lines.q.get_nowait()
            except queue.Empty:
                continue
