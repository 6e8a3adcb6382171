#!/usr/bin/env bash
# Set up, lint, and run the test suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/setup.sh
.venv/bin/ruff check .
exec .venv/bin/python -m pytest "$@"
