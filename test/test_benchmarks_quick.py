"""The paper-reproduction benchmarks (issue 6) run in --quick mode and write well-formed
outputs: JSON with the expected columns, P0 in [0, 1], PNG/GIF files with valid magic bytes,
a results page. Checks the shape of the outputs, never that anything is fast."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

pytest.importorskip("matplotlib")
pytest.importorskip("highspy")

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    from benchmarks import figures, report, tts, working_rates

    d = tmp_path_factory.mktemp("bench")
    res, figs = d / "results", d / "figures"
    working_rates.main(["--quick", "--duration", "30", "--processes", "1", "--controllers",
                        "conventional,sa,highs+", "--out", str(res)])
    tts.main(["--quick", "--sizes", "9", "21", "--backends", "sa,da,highs,highs+split,cpsat",
              "--out", str(res)])
    figures.main(["--quick", "--gif-duration", "12", "--results", str(res), "--out",
                  str(figs)])
    md = report.main(["--results", str(res), "--figures", str(figs), "--out",
                      str(d / "results.md")])
    return res, figs, md


def test_working_rates_json(outputs):
    res, _, _ = outputs
    wr = json.loads((res / "working_rates.json").read_text())
    assert set(wr["summary"]) == {"conventional", "sa", "highs+"}
    for s in wr["summary"].values():
        assert s["runs"] == 2
        assert 0.0 <= s["min"] <= s["mean"] <= s["max"] <= 100.0
        assert s["std"] >= 0.0
        assert isinstance(s["deterministic"], bool)
    assert wr["summary"]["conventional"]["deterministic"]  # a rule-based controller
    for key in ("platform", "cpu_count", "packages"):
        assert key in wr["machine"]
    run = wr["runs_detail"][0]
    assert len(run["waiting_s_per_cell"]) > 0 and run["duration_s"] == 30


def test_tts_json(outputs):
    res, _, _ = outputs
    t = json.loads((res / "tts.json").read_text())
    got = {(r["size"], r["backend"]) for r in t["records"]}
    assert got == {(s, b) for s in (9, 21) for b in ("sa", "da", "highs", "highs+split",
                                                     "cpsat")}
    for r in t["records"]:
        assert {"size", "backend", "instances", "samples", "t_sample_s", "p0", "tts_s"} <= set(r)
        assert 0.0 <= r["p0"] <= 1.0
        assert r["t_sample_s"] > 0
        if r["p0"] == 0:
            assert r["tts_s"] is None  # infinity
        elif r["p0"] == 1:
            assert r["tts_s"] == pytest.approx(r["t_sample_s"])
        else:
            expect = r["t_sample_s"] * max(1.0, math.log(0.01) / math.log(1 - r["p0"]))
            assert r["tts_s"] == pytest.approx(expect)
        if r["backend"] in ("highs", "highs+split", "cpsat"):
            assert r["p0"] == 1.0  # exact solvers reach the optimum HiGHS proved


def test_figures_and_page(outputs):
    _, figs, md = outputs
    pngs = sorted(figs.glob("*.png"))
    assert {p.name for p in pngs} >= {"tts.png", "waiting_conventional.png", "waiting_sa.png"}
    for p in pngs:
        assert p.read_bytes()[:8] == PNG
    gifs = sorted(figs.glob("anim_*.gif"))
    assert {p.name for p in gifs} == {"anim_conventional.gif", "anim_sa.gif"}
    for p in gifs:
        assert p.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    text = Path(md).read_text()
    assert "| controller |" in text and "| binaries |" in text
    assert "figures/tts.png" in text


def test_crossing_instance_size_and_conflicts():
    from benchmarks.common import crossing_instance

    for n in (9, 21, 60):
        p, info = crossing_instance(n, seed=3)
        assert p.num_variables == n
        assert info["active"] * 6 + info["inactive"] == n
    p, info = crossing_instance(60, seed=3)
    # every crossing pair shares a conflict component: fewer components than AGVs
    assert len(p.component_agvs()) <= p.num_agvs - info["pairs"]


def test_soak_smallest_run_shape_and_no_collision_under_command(tmp_path):
    """One short soak run (benchmarks/soak.py): the planner node's cycle over emulated AGVs
    with faults, checked by the emulator's independent safety check. Collisions a faulty
    vehicle drives into are counted apart (fault_driven); those under command must be 0."""
    from benchmarks import soak

    out = tmp_path / "soak.json"
    assert soak.main(["--quick", "--agv-steps", "1", "--seed", "0", "--out", str(out)]) == 0
    s = json.loads(out.read_text())
    assert s["command"] == f"benchmarks/soak.py --quick --agv-steps 1 --seed 0 --out {out}"
    assert {"platform", "cpu_count", "packages"} <= set(s["machine"])
    assert {"agv_steps", "collision", "under_command", "unresolved_deadlock"} <= set(
        s["definitions"])
    tot, runs = s["totals"], s["runs"]
    assert tot["runs"] == len(runs) == 1
    r = runs[0]
    assert r["agvs"] >= 2 and r["duration_s"] >= 260
    assert tot["agv_steps"] == r["agv_steps"] == round(r["agvs"] * r["duration_s"])  # dt 1 s
    assert abs(r["cycles"] - r["duration_s"] / 3.0) <= 1  # the default period
    # 10 Hz, also while the run goes on to see whether the stalls of its end resolve
    assert abs(r["safety"]["checks"] - 10 * (r["duration_s"] + r["extended_s"])) <= 2
    assert r["commands"] > r["cycles"] and r["reports"] > r["agvs"] * r["duration_s"] * 0.1
    assert r["faults_injected"] == len([f for f in r["faults"] if f["kind"] != "recovery"
                                        and "skipped" not in str(f.get("done"))])
    behind = r["emulator"]["behind"]  # every command behind the AGV, classed
    for k in ("backward", "behind_reported"):
        assert sum(v["count"] for v in behind[k].values()) == r["emulator"][k]
        for v in behind[k].values():
            assert v["holds"] <= v["count"] and (v["count"] > 0) == (v["max_m"] > 0)
    assert tot["commands_behind"]["backward"] == {
        cls: {key: v[key] for key in ("count", "holds", "max_m")}
        for cls, v in behind["backward"].items()}
    for cls in ("under_command", "fault_driven"):
        assert set(r["safety"][cls]) >= {"collision_episodes", "breach_episodes",
                                         "collision_samples", "breach_samples"}
    assert {"unresolved_deadlocks", "stalls_resolved", "not_published", "fallbacks",
            "separation_breaches_under_command", "crashes"} <= set(tot)
    assert tot["crashes"] == 0, r["crash"]
    assert tot["collisions_under_command"] == 0, r["safety"]["events"]
    assert tot["collisions"] == sum(r["safety"][c]["collision_episodes"]
                                    for c in ("under_command", "fault_driven"))
