#!/usr/bin/env bash
# The main job: set up (idempotent), then simulate the paper's plant for 1000 s under the
# rule-based conventional controller and under the QUBO planner with simulated annealing, and
# print the comparison. Extra arguments go to `agv-fleet simulate`.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
VENV=${VENV:-$PWD/.venv}
exec "$VENV/bin/agv-fleet" simulate --plant paper --controller conventional,sa \
  --duration 1000 --seed 0 --figures out/figures "$@"
