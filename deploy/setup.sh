#!/usr/bin/env bash
# Sets up ctxnav in ./.venv: a virtual environment with the project (editable) and its tools.
# torch is pinned first (TORCH_SPEC, default torch==2.13.0, a CPU build) so that no dependency
# pulls a multi-GB CUDA build by asking for a bare "torch".
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
if [ ! -x .venv/bin/python ]; then
    echo "creating .venv with $($PYTHON --version)" >&2
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet "$TORCH_SPEC"
.venv/bin/python -m pip install --quiet -e ".[dev]"
echo "ctxnav is set up in $(pwd)/.venv" >&2
