#!/usr/bin/env bash
# The main job: set up (idempotent), then run the paper's plant for 1000 s of plant time as
# real ROS 2 nodes in separate processes (planner, 10 mock AGVs, task dispatcher, a lockstep
# /clock and an independent safety monitor) on loopback DDS: first with the QUBO planner on
# simulated annealing, then with the rule-based conventional controller. Each prints the
# working rate, collisions, planning latency and the path of its waiting-time picture.
# Extra arguments go to both runs of `agv-fleet demo` (see `agv-fleet demo --help`).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
VENV=${VENV:-$PWD/.venv}
mkdir -p out/figures
for solver in sa conventional; do
  "$VENV/bin/agv-fleet" demo --solver "$solver" --duration 1000 \
    --figure "out/figures/demo_waiting_$solver.png" "$@"
done
