"""The planner node's executor settings (agv_fleet_manager/ros/executor.py): the automatic
batch pause, the gate, bad values. The executor itself runs in every DDS test (the planner
node spins with it; on wall time with its gate)."""

from __future__ import annotations

import threading
import time

import pytest

pytestmark = pytest.mark.unit

ex = pytest.importorskip("agv_fleet_manager.ros.executor")


def test_auto_batch_grows_with_the_subscriptions_and_is_capped():
    assert ex.auto_batch_s(10, -1.0) == pytest.approx(2e-4)
    assert ex.auto_batch_s(1000, -1.0) == pytest.approx(0.02)
    assert ex.auto_batch_s(100_000, -1.0) == ex.AUTO_BATCH_MAX_S
    assert ex.auto_batch_s(1000, 0.0) == 0.0  # configured: as given
    assert ex.auto_batch_s(1000, 0.005) == 0.005


def test_a_closed_gate_holds_until_opened_and_never_longer_than_asked():
    g = ex.Gate()
    assert g.is_open and g.wait_open(0.0)
    g.close()
    t0 = time.monotonic()
    assert not g.wait_open(0.05)
    assert time.monotonic() - t0 >= 0.04
    threading.Timer(0.05, g.open).start()
    assert g.wait_open(5.0) and g.is_open


def test_bad_executor_values_are_refused_with_the_value():
    with pytest.raises(ValueError, match="-0.5"):
        ex.BatchingExecutor(batch_s=-0.5)


def test_state_queue_depth_is_one_for_a_large_fleet_unless_configured():
    qos = pytest.importorskip("agv_fleet_manager.ros.qos")
    assert qos.state_queue_depth(10) == 5
    assert qos.state_queue_depth(qos.LARGE_FLEET) == 5
    assert qos.state_queue_depth(qos.LARGE_FLEET + 1) == 1
    assert qos.state_queue_depth(1000, 3) == 3
    assert qos.state_latest_reader_qos(1).depth == 1

