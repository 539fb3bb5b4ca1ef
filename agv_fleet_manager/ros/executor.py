"""The planner node's executor: rclpy's single-threaded executor, batched and gated.

rclpy's executor rebuilds its wait set in Python before every wait: a pass over every
subscription, timer, service and guard of the node. With a thousand AGVs the planner has a
thousand state subscriptions, so one wait costs about 2 ms, and when states arrive spread
over time each wait finds one or two of them: the executor then takes only a few hundred
states a second, the rest wait in their readers' queues and drop out of them, and the
states a cycle plans with are seconds old (measured by ``benchmarks/node_load.py``: 4.5 s
at 1000 AGVs reporting at 1 Hz).

:class:`BatchingExecutor` pauses ``batch_s`` before each wait, so that one wait finds
every sample that came meanwhile (the pass is paid once per batch, not per message), and
holds while its *gate* is closed: the planner closes it from the moment its cycle has taken
its snapshot of the fleet until the cycle's commands are out, so that the cycle does not
share the interpreter with a thousand state callbacks a second (the states that come
meanwhile wait in their readers: the cycle would not use them anyway). A closed gate is
waited on at most ``max_hold_s`` (a cycle that hangs never stops the node taking states,
tasks and parameter changes).
"""

from __future__ import annotations

import threading
import time

from rclpy.executors import SingleThreadedExecutor

#: Auto batch (``executor_batch_s`` < 0): this much per state subscription, at most
#: AUTO_BATCH_MAX_S; about the cost of the wait set's pass per subscription, so that the
#: pass takes at most half the executor's time.
AUTO_BATCH_PER_SUB_S = 2e-5
AUTO_BATCH_MAX_S = 0.05


def auto_batch_s(n_subscriptions: int, configured_s: float) -> float:
    """The pause before each wait: ``configured_s`` when 0 or more, else by the number of
    subscriptions (0.2 ms for 10 AGVs, 20 ms for 1000)."""
    if configured_s >= 0:
        return float(configured_s)
    return min(AUTO_BATCH_MAX_S, AUTO_BATCH_PER_SUB_S * max(0, n_subscriptions))


class Gate:
    """Open (the default) or closed; :meth:`wait_open` blocks while closed, bounded."""

    def __init__(self):
        self._open = threading.Event()
        self._open.set()

    def close(self) -> None:
        self._open.clear()

    def open(self) -> None:
        self._open.set()

    @property
    def is_open(self) -> bool:
        return self._open.is_set()

    def wait_open(self, timeout_s: float) -> bool:
        return self._open.wait(timeout_s)


class BatchingExecutor(SingleThreadedExecutor):
    """Args:
        batch_s: pause (s) before each wait (0: none, as rclpy's own executor).
        gate: a :class:`Gate`; while closed, no new wait starts (at most ``max_hold_s``).
        context: the rclpy context (default: the global one).
    """

    def __init__(self, batch_s: float = 0.0, gate: Gate | None = None,
                 max_hold_s: float = 1.0, *, context=None):
        if batch_s < 0 or max_hold_s < 0:
            raise ValueError(f"batch_s ({batch_s}) and max_hold_s ({max_hold_s}) must be >= 0")
        super().__init__(context=context)
        self.batch_s = float(batch_s)
        self.gate = gate
        self.max_hold_s = float(max_hold_s)

    def __del__(self):
        if hasattr(self, "_sigint_gc"):  # refused before rclpy's executor was built
            super().__del__()

    def _wait_for_ready_callbacks(self, *args, **kwargs):
        # A generator: this runs when the previous wait's ready callbacks are all done.
        if self.gate is not None and not self.gate.is_open:
            self.gate.wait_open(self.max_hold_s)
        if self.batch_s > 0:
            time.sleep(self.batch_s)
        yield from super()._wait_for_ready_callbacks(*args, **kwargs)

