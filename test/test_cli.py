"""The agv-fleet command line."""

from __future__ import annotations

import json
import subprocess
import sys

from agv_fleet_manager.cli import main

from .conftest import PAPER


def test_plants_check_ok_and_bad(tmp_path, capsys):
    assert main(["plants", "check", str(PAPER)]) == 0
    assert "OK" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("nodes: [{id: a, x: 0, y: 0}]\nlanes: [{from: a, to: b}]\n")
    assert main(["plants", "check", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "lanes[0].to" in err and "unknown node 'b'" in err


def test_simulate_json(capsys):
    assert main(["simulate", "--controller", "conventional,highs", "--duration", "60",
                 "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["controller"] for r in rows] == ["conventional", "highs"]
    for r in rows:
        assert r["collisions"] == 0
        assert 0 <= r["working_rate"] <= 1
        assert set(r["latency_ms"]) == {"p50", "p99", "max"}


def test_unknown_controller_is_a_clear_error(capsys):
    assert main(["simulate", "--controller", "warp", "--duration", "10"]) == 2
    assert "unknown controller 'warp'" in capsys.readouterr().err


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "agv_fleet_manager.cli", "backends"],
                         capture_output=True, text=True, check=True).stdout
    assert "highs" in out and "sa" in out


def test_plants_check_names_blocks_and_refuses_an_unsolvable_fleet(tmp_path, capsys):
    from .conftest import ROOT

    aisle = ROOT / "config/plants/two_way_aisle.yaml"
    assert main(["plants", "check", str(aisle)]) == 0
    out = capsys.readouterr().out
    assert "1 blocks" in out and "WARNING aisle a..b" in out and "opposite directions" in out
    # a closed two-way corridor (dead ends at both ends) with two AGVs: unsolvable
    bad = tmp_path / "closed.yaml"
    bad.write_text(
        "name: closed\nnodes:\n  - {id: x, x: 0, y: 0}\n  - {id: y, x: 3, y: 0}\n"
        "lanes:\n  - {from: x, to: y, two_way: true}\nroutes:\n  - {id: r, nodes: [x, y]}\n"
        "fleet:\n  - {id: agv1, route: r, start: x}\n  - {id: agv2, route: r, start: y}\n")
    assert main(["plants", "check", str(bad)]) == 1
    out = capsys.readouterr().out
    assert out.startswith("ERROR") and "closed spur x..y" in out and "dead ends at both" in out


def test_block_plants_keep_moving_in_the_simulator(capsys):
    """Loop routes sharing a two-way aisle or a dead-end spur: every AGV deadlocks without
    the block rule; with it the fleet keeps lapping (measured: docs/results.md)."""
    for plant in ("two_way_aisle", "station_spur"):
        assert main(["simulate", "--plant", plant, "--controller", "highs", "--duration",
                     "300", "--json"]) == 0
        r = json.loads(capsys.readouterr().out)[0]
        assert r["deadlocks"] == 0 and r["collisions"] == 0, (plant, r)
        assert r["working_rate"] > 0.5, (plant, r)
