"""Python's cyclic garbage collector around the planning cycle (a host's policy: the node,
``benchmarks/cycle_cost.py``). A cycle for a thousand AGVs allocates millions of short-lived
objects; the collections they set off took tens of ms of each cycle and, every few cycles,
a full one of hundreds (``benchmarks/cycle_cost.py --gc default`` prints them)."""

from __future__ import annotations

import gc
import time
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def collector_paused() -> Iterator[None]:
    """The collector off for the block (on again after, if it was on). Reference counting
    frees almost everything meanwhile; what is left in reference cycles is collected after
    the block, outside the latency that counts. Process-wide: the node's executor, held
    while a cycle runs (.ros.executor), allocates little meanwhile."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def freeze_long_lived() -> None:
    """Move every object alive now (the plant, its cells, routes and the fleet's tables,
    built at start) out of the collector's sight for good: later collections scan only
    what came after (``gc.freeze``; the objects are still freed when unreferenced)."""
    gc.collect()
    gc.freeze()


class CollectorTime:
    """Wall time the collector took, per generation, while installed (``gc.callbacks``)."""

    def __init__(self):
        self.s = [0.0, 0.0, 0.0]
        self.n = [0, 0, 0]
        self._t0 = 0.0

    def __enter__(self) -> CollectorTime:
        gc.callbacks.append(self._cb)
        return self

    def __exit__(self, *exc) -> None:
        gc.callbacks.remove(self._cb)

    def _cb(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            g = info["generation"]
            self.s[g] += time.perf_counter() - self._t0
            self.n[g] += 1
