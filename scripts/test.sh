#!/usr/bin/env bash
# The test command: set up (idempotent), lint, then every test (unit, property, node logic,
# multi-process DDS integration on loopback). Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
VENV=${VENV:-$PWD/.venv}
"$VENV/bin/ruff" check .
exec "$VENV/bin/python" -m pytest -q -p no:cacheprovider "$@" test/
