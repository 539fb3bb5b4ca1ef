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
