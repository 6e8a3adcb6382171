#!/usr/bin/env bash
# Starts N actors on this host, all connecting to one learner (usually on another host), after
# setting up ./.venv with deploy/setup.sh. Ctrl-C (or SIGTERM) stops them all; each finishes its
# rollout, closes its Zenoh session and exits 0.
#
#     deploy/remote-actors.sh ENDPOINT [N] [extra actor flags...]
#     deploy/remote-actors.sh tcp/hostA:7447 8 --run myrun --num-envs 16
#
# ENDPOINT  the learner's Zenoh endpoint, e.g. tcp/hostA:7447 (every actor needs a direct route
#           to it: peers do not forward for each other), or a router's, with the extra flag
#           --zenoh-config deploy/zenoh/client.json5 (docs/deploy.md, "a Zenoh router").
# N         how many actors (default: the number of CPUs, at most 8).
# extra     passed to every `ctxnav actor` (see `.venv/bin/ctxnav actor --help`); not --connect,
#           --metrics-address or --metrics-port (set here) nor --actor-id (ids must differ; the
#           default <host>-<pid> does).
#
# Environment:
#   METRICS_ADDRESS    where each actor serves /metrics (default 127.0.0.1: this host only).
#                      Set it to 0.0.0.0, or this host's private address, for a remote Prometheus.
#   METRICS_PORT_BASE  actor i serves /metrics on METRICS_PORT_BASE+i (default 9110, so 9110-9117
#                      as deploy/prometheus.yml expects).
#   SKIP_SETUP=1       do not run deploy/setup.sh (the .venv is already set up).
#   CTXNAV             the ctxnav executable (default .venv/bin/ctxnav).
set -uo pipefail
cd "$(dirname "$0")/.."

usage() {
    sed -n '2,/^set -uo/{/^set -uo/d;s/^# \{0,1\}//;p}' "$0" >&2
    exit 2
}
[ $# -ge 1 ] || usage
case "$1" in -h | --help) usage ;; esac
ENDPOINT=$1
shift
if ! [[ $ENDPOINT =~ ^[a-z0-9-]+/.+ ]]; then
    echo "remote-actors.sh: the first argument must be the learner's endpoint, e.g. tcp/hostA:7447 (got '$ENDPOINT')" >&2
    exit 2
fi
N=$(nproc 2>/dev/null || echo 1)
[ "$N" -le 8 ] || N=8
if [ $# -ge 1 ] && [[ $1 =~ ^[0-9]+$ ]]; then
    N=$1
    shift
fi
if [ "$N" -lt 1 ]; then
    echo "remote-actors.sh: N must be at least 1" >&2
    exit 2
fi
METRICS_ADDRESS=${METRICS_ADDRESS:-127.0.0.1}
METRICS_PORT_BASE=${METRICS_PORT_BASE:-9110}
CTXNAV=${CTXNAV:-.venv/bin/ctxnav}
if [ "$N" -gt 8 ] && [ "$METRICS_PORT_BASE" = 9110 ]; then
    echo "remote-actors.sh: note: deploy/prometheus.yml lists ports 9110-9117 only; add the others for actors 8 and up" >&2
fi

if [ "${SKIP_SETUP:-0}" != 1 ]; then
    ./deploy/setup.sh || exit
fi

pids=()
stop() {
    trap - INT TERM
    echo "remote-actors.sh: stopping ${#pids[@]} actors" >&2
    for pid in "${pids[@]}"; do
        kill -TERM "$pid" 2>/dev/null || true
    done
}
trap stop INT TERM

echo "remote-actors.sh: starting $N actors -> $ENDPOINT, metrics on $METRICS_ADDRESS:$METRICS_PORT_BASE-$((METRICS_PORT_BASE + N - 1))" >&2
for ((i = 0; i < N; i++)); do
    # Each actor's output gets an "[actor i]" prefix; $! is the actor itself, not the prefixer.
    "$CTXNAV" actor --connect "$ENDPOINT" --metrics-address "$METRICS_ADDRESS" \
        --metrics-port $((METRICS_PORT_BASE + i)) "$@" > >(sed -u "s/^/[actor $i] /") 2>&1 &
    pids+=($!)
done

status=0
for pid in "${pids[@]}"; do
    while :; do
        rc=0
        wait "$pid" || rc=$?
        # A trapped signal interrupts `wait` (rc > 128) while the actor is still running: wait again.
        kill -0 "$pid" 2>/dev/null || break
    done
    [ "$rc" -eq 0 ] || status=$rc
done
exit "$status"
