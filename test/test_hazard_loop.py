"""AGVs that break down between two cycles in front of another AGV's command, closed loop on
a simulated clock (``benchmarks/breakdowns.py``: the node's cycle, the AGV emulator, each
state to the planner as it is sent): with the planner's out-of-cycle holds, nobody comes
closer than the safety distance to the broken-down AGV; the same trials with the holds off
come closer (so this test can tell the two apart)."""

from __future__ import annotations

import pytest

from benchmarks.breakdowns import pair


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_an_agv_coming_up_behind_one_that_breaks_down_is_held_in_time(seed):
    on, off = pair(20, seed, duration_s=30.0)
    b = on["breakdown"]
    assert b is not None and b["coming"], "no breakdown with an AGV coming: nothing tested"
    assert off["breakdown"]["agv"] == b["agv"]  # the same trial
    assert on["holds_sent"] >= 1 and off["holds_sent"] == 0
    assert on["contact_samples"] == 0 and on["breach_samples"] == 0, on
    assert on["min_centre_m"] >= on["safety_distance_m"] - 1e-6, on
    assert off["min_centre_m"] < on["min_centre_m"], (on, off)  # the holds made the difference
