#!/usr/bin/env bash
# The main job: set up, then run the local cluster (all on this machine, Zenoh peers on loopback).
# Extra arguments go to `ctxnav cluster` (see `.venv/bin/ctxnav cluster --help`).
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/setup.sh
exec .venv/bin/ctxnav cluster "$@"
