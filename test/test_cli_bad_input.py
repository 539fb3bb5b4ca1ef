"""The agv-fleet command line refuses bad input with one line on stderr and a nonzero exit
(issue 15 item 7); ``--json`` puts only JSON on stdout."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from agv_fleet_manager.cli import main

from .conftest import PAPER, ROOT


def _one_line(err: str) -> str:
    """The single line of ``err`` (fails on a traceback or on several lines)."""
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def _refused(argv, capsys, code: int = 2) -> str:
    """Run ``main(argv)``, which must refuse with ``code`` and one line on stderr (an
    argparse refusal exits through SystemExit, the others return)."""
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    assert rc == code, (rc, out, err)
    assert out == "", out
    return _one_line(err)


SIM = ["simulate", "--plant", str(PAPER), "--duration", "6"]


@pytest.mark.parametrize("argv, option, value", [
    (["simulate", "--duration", "-5"], "--duration", "-5"),
    (["simulate", "--duration", "0"], "--duration", "0"),
    (["simulate", "--duration", "nan"], "--duration", "nan"),
    (["simulate", "--seed", "-1"], "--seed", "-1"),
    (["simulate", "--seed", "2.5"], "--seed", "2.5"),
    (["simulate", "--period", "0"], "--period", "0"),
    (["simulate", "--horizon", "inf"], "--horizon", "inf"),
    (["simulate", "--dt", "-1"], "--dt", "-1"),
    (["simulate", "--time-limit", "0"], "--time-limit", "0"),
    (["simulate", "--deadlock-timeout", "-60"], "--deadlock-timeout", "-60"),
    (["plants", "check", "--dt", "0", str(PAPER)], "--dt", "0"),
    (["replay", "--domain-id", "999", "bag"], "--domain-id", "999"),
    (["record", "--duration", "-1", "bag"], "--duration", "-1"),
    (["record", "--seed", "-3", "bag"], "--seed", "-3"),
    (["record", "--kill-agv-at", "nan", "bag"], "--kill-agv-at", "nan"),
])
def test_a_bad_number_is_refused_naming_the_option_and_the_value(argv, option, value, capsys):
    line = _refused(argv, capsys)
    assert f"argument {option}:" in line and repr(value) in line, line
    assert "must be" in line, line  # the fix: what it must be


@pytest.mark.parametrize("option, value", [
    ("--split-workers", "-1"), ("--wait-gain", "nan"), ("--maneuver-radius", "0"),
])
def test_a_bad_planner_option_is_refused_naming_it(option, value, capsys):
    line = _refused([*SIM, option, value], capsys)
    assert option in line and value in line and "planner options" in line, line


def test_simulate_duration_must_be_positive_through_the_console_script():
    p = subprocess.run([sys.executable, "-m", "agv_fleet_manager.cli", "simulate",
                        "--duration", "-5"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    line = _one_line(p.stderr)
    assert "--duration" in line and "'-5'" in line and "> 0" in line


def test_a_folder_as_plant_names_the_plant_files_in_it(capsys):
    line = _refused(["simulate", "--plant", str(ROOT / "config"), "--duration", "6"], capsys)
    assert "is a folder" in line and str(ROOT / "config") in line, line
    for f in sorted((ROOT / "config/plants").glob("*.yaml")):
        assert f.name in line, line


def test_a_folder_as_plant_through_the_console_script():
    p = subprocess.run([sys.executable, "-m", "agv_fleet_manager.cli", "simulate", "--plant",
                        "config", "--duration", "6"], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    line = _one_line(p.stderr)
    assert "'config' is a folder" in line and "config/plants/paper_plant.yaml" in line


@pytest.mark.parametrize("name, content, expected", [
    ("missing.yaml", None, "does not exist"),
    ("malformed.yaml", "name: x\nnodes: [a, b\n  lanes: :\n", "YAML: cannot parse line 3"),
    ("invalid.yaml", "name: x\nnodes: []\nlanes: []\n", "nodes: the plant has no nodes"),
    ("unknown_node.yaml", "nodes: [{id: a, x: 0, y: 0}]\nlanes: [{from: a, to: b}]\n",
     "unknown node 'b'"),
    ("binary.yaml", b"\x00\xff\xfe\xd0\x80", "is not a text file"),
    ("bad.map", "type octile\nheight 2\n", "is this a MovingAI .map file"),
])
def test_a_bad_plant_file_is_one_line(tmp_path, capsys, name, content, expected):
    f = tmp_path / name
    if isinstance(content, bytes):
        f.write_bytes(content)
    elif content is not None:
        f.write_text(content)
    line = _refused(["simulate", "--plant", str(f), "--duration", "6"], capsys)
    assert "--plant" in line and str(f) in line and expected in line, line


def test_plants_check_of_a_folder_and_a_malformed_file_one_line_each(tmp_path, capsys):
    bad = tmp_path / "malformed.yaml"
    bad.write_text("nodes: [a, b\n  lanes: :\n")
    assert main(["plants", "check", str(ROOT / "config"), str(bad)]) == 1
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 2, err
    assert "is a folder" in lines[0] and "paper_plant.yaml" in lines[0]
    assert str(bad) in lines[1] and "cannot parse line 2" in lines[1]


def test_qpu_without_a_token_is_refused_up_front_with_the_mock_as_fix(monkeypatch, capsys):
    import agv_fleet_manager.solvers.qpu as qpu

    monkeypatch.setattr(qpu, "configured_token", lambda: None)
    if not qpu.QpuBackend(mock=True).availability():
        pytest.skip("qpu's packages are not installed")
    for controller in ("qpu", "sa,qpu", "qpu+split"):  # refused before anything runs
        line = _refused([*SIM, "--controller", controller], capsys)
        assert "no API token" in line and "--backend-options qpu.mock=true" in line, line
    line = _refused([*SIM, "--backup", "qpu"], capsys)
    assert line.startswith("agv-fleet: error: --backup 'qpu' cannot run here"), line


def test_qpu_on_its_mock_plans_without_falling_back(capsys):
    from agv_fleet_manager.solvers.qpu import QpuBackend

    if not QpuBackend(mock=True).availability():
        pytest.skip("qpu's packages are not installed")
    assert main([*SIM, "--controller", "qpu", "--backend-options", "qpu.mock=true",
                 "--json"]) == 0
    (r,) = json.loads(capsys.readouterr().out)
    assert r["controller"] == "qpu" and r["fallbacks"] == 0, r


@pytest.mark.parametrize("argv, expected", [
    (["--controller", ","], "names no controller"),
    (["--controller", "sa,warp"], "unknown controller 'warp'"),
    (["--backup", "warp"], "--backup: 'warp' is not a solver backend"),
    (["--backup", "conventional"], "--backup: 'conventional' is not a solver backend"),
    (["--controller", "sa,qpu", "--backend-options", "mock=true"],
     "backend 'sa' does not take them"),
    (["--period", "7", "--horizon", "5"], "must not exceed horizon_s"),
])
def test_bad_controller_settings_are_refused_before_any_run(argv, expected, capsys):
    assert expected in _refused([*SIM, *argv], capsys)


def test_figures_must_be_a_folder(tmp_path, capsys):
    f = tmp_path / "not_a_folder.png"
    f.write_text("")
    line = _refused([*SIM, "--figures", str(f)], capsys)
    assert str(f) in line and "give a folder" in line


def test_json_stdout_is_only_json_even_with_a_banner_printing_backend():
    """highspy prints "Running HiGHS ..." to fd 1 from C++; with --json it goes to stderr."""
    from agv_fleet_manager.solvers.registry import availability

    if not availability("highs"):
        pytest.skip("highspy is not installed")
    p = subprocess.run([sys.executable, "-m", "agv_fleet_manager.cli", "simulate",
                        "--controller", "conventional,highs", "--plant", str(PAPER),
                        "--duration", "6", "--json"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    rows = json.loads(p.stdout)
    assert [r["controller"] for r in rows] == ["conventional", "highs"]
    assert "HiGHS" not in p.stdout
