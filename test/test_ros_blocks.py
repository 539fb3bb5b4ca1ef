"""The block rule through real nodes: the planner node, mock AGVs in separate processes, the
lockstep clock and the monitor's own safety check, over loopback DDS on a private domain.

Two loops share a two-way single-lane aisle (``config/plants/two_way_aisle.yaml``). Without
the rule every AGV ends deadlocked head-on in the aisle (working rate about 5 % at 1000 s);
with it the fleet keeps lapping. The in-process simulator gives the same working rate: the
node and the simulator drive one fleet manager.
"""

from __future__ import annotations

import json
import os

import pytest

from agv_fleet_manager.ros import demo
from agv_fleet_manager.ros import env as ros_env

DOMAIN = int(os.environ.get("AGV_TEST_ROS_DOMAIN_ID", 150 + (os.getpid() + 40) % 80))


@pytest.fixture(scope="module")
def ros_ok():
    why = ros_env.ros_import_problem(ros_env.ros_environment(DOMAIN))
    if why:
        pytest.skip(why)


def test_two_way_aisle_keeps_moving_through_the_nodes(ros_ok, tmp_path, capsys):
    from agv_fleet_manager.cli import main

    r = demo.run_demo(plant="two_way_aisle", solver="highs", duration_s=240.0,
                      domain_id=DOMAIN, figure=str(tmp_path / "w.png"),
                      log_dir=str(tmp_path / "logs"), timeout_s=300.0)
    assert r["collisions"] == 0 and r["safety_violations"] == 0, r["violations"][:3]
    assert r["cycles"] >= 75 and r["fallbacks"] == 0
    # the same plant in-process, same plans: the same working rate
    assert main(["simulate", "--plant", "two_way_aisle", "--controller", "highs",
                 "--duration", "240", "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)[0]
    assert r["working_rate"] > 0.8
    assert abs(r["working_rate"] - sim["working_rate"]) < 0.02, (r["working_rate"], sim)
