#!/usr/bin/env bash
# Set up, lint, and run the test suite. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."

# tests/test_prometheus.py runs a real Prometheus, tests/test_play.py and test_replay.py a real
# Chromium (driven by Playwright, which downloads no browser of its own), and tests/test_slurm.py a
# real one-node Slurm (it starts munged, slurmctld and slurmd itself). As root with apt-get (CI: a
# fresh Debian machine), install Debian's package when it is missing, quietly, with `apt-get update`
# only if the install needs it. A temporary policy-rc.d (exit 101) keeps dpkg from starting a service.
install_debian_package() {
    local log policy=/usr/sbin/policy-rc.d ours="" rc=0
    local install=(apt-get install -y -qq --no-install-recommends "$1")
    log=$(mktemp)
    if [ ! -e "$policy" ]; then
        trap "rm -f $policy" EXIT
        printf '#!/bin/sh\nexit 101\n' >"$policy" && chmod 755 "$policy" && ours=1
    fi
    DEBIAN_FRONTEND=noninteractive "${install[@]}" >"$log" 2>&1 ||
        { apt-get update -qq >>"$log" 2>&1 && DEBIAN_FRONTEND=noninteractive "${install[@]}" >>"$log" 2>&1; } ||
        rc=$?
    if [ -n "$ours" ]; then
        rm -f "$policy"
        trap - EXIT
    fi
    [ "$rc" = 0 ] || tail -n 5 "$log" >&2
    rm -f "$log"
    return "$rc"
}
if ! command -v prometheus >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing prometheus (Debian package) for tests/test_prometheus.py" >&2
    install_debian_package prometheus ||
        echo "could not install prometheus: tests/test_prometheus.py will skip (and fail under CI)" >&2
fi
if ! command -v chromium >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "installing chromium (Debian package) for tests/test_play.py and tests/test_replay.py" >&2
    install_debian_package chromium ||
        echo "could not install chromium: the browser tests will skip (and fail under CI)" >&2
fi

if ! { command -v sbatch && command -v slurmd && command -v munged; } >/dev/null && [ "$(id -u)" = 0 ] &&
    command -v apt-get >/dev/null; then
    echo "installing slurm-wlm and munge (Debian packages) for tests/test_slurm.py" >&2
    { install_debian_package slurm-wlm && install_debian_package munge; } ||
        echo "could not install slurm-wlm and munge: tests/test_slurm.py will skip (and fail under CI)" >&2
fi

./deploy/setup.sh
.venv/bin/ruff check .
exec .venv/bin/python -m pytest "$@"
