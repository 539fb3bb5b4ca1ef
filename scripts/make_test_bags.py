"""Regenerate the shipped replay test bags in test/data/ (needs the ROS 2 venv setup).

    .venv/bin/python scripts/make_test_bags.py [--duration 30]

Bags (rosbag2 directories, MCAP): demo_normal (plain run), demo_agv_silent (the last AGV's
process is killed mid-run), demo_planner_restart (the planner is killed at a third of the
duration and restarted; twice the duration). The planner publishes, with each cycle's status,
the instant and the inputs it planned from, so every bag replays exactly.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agv_fleet_manager.ros.live_bags import record_demo  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "test" / "data"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--out", default=str(DATA))
    ap.add_argument("--only", nargs="*")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    d = a.duration
    # The restarted planner needs about 15-20 s of plant time (the lockstep clock runs ~12x
    # real time) before DDS has matched it with every AGV: its bag runs longer, so that it
    # also holds real plans after the restart.
    jobs = {"demo_normal": {},
            "demo_agv_silent": {"kill_agv_at_s": d / 2},
            "demo_planner_restart": {"restart_planner_at_s": d / 3, "duration_s": 2 * d}}
    only = sys.argv[sys.argv.index("--only") + 1:] if "--only" in sys.argv else list(jobs)
    jobs = {k: v for k, v in jobs.items() if k in only}
    for name in jobs:
        shutil.rmtree(out / name, ignore_errors=True)

    def one(item):
        name, kw = item
        kw = {"duration_s": d, **kw}
        return record_demo(out / name, plant="paper", solver="sa", seed=0,
                           domain_id=150 + len(name) % 7 + list(jobs).index(name), **kw)

    with ThreadPoolExecutor(3) as ex:
        for r in ex.map(one, jobs.items()):
            print(r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
