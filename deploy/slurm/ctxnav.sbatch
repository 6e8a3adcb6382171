#!/usr/bin/env bash
#SBATCH --job-name=ctxnav
#SBATCH --nodes=1
#SBATCH --exclusive
#SBATCH --output=slurm-%x-%j.out
#
# A ctxnav run on a Slurm allocation: the learner on the first node, one actor per allocated CPU
# on every node (on the first node, one fewer: the learner's CPU), and the evaluator (niced, on the
# first node, sharing its CPUs). Submit it from the repository root, which, with its .venv and the
# run folder, must be on storage every node sees at the same path:
#
#     sbatch [sbatch options] deploy/slurm/ctxnav.sbatch [learner flags...]
#     sbatch -N 4 -J exp1 deploy/slurm/ctxnav.sbatch --rooms kitchen --frames 20000000
#
# The #SBATCH lines above ask for one whole node (--exclusive); sbatch options override them
# (-N 4: four whole nodes; -J: the job name, which names the run folder). Learner flags: see
# `.venv/bin/ctxnav learner --help`; not --listen, --metrics-address, --metrics-port nor
# --checkpoint-dir (set here). scancel (or the time limit) sends SIGTERM: the learner checkpoints,
# every service exits 0. Submitting again with the same run folder resumes from the learner's
# newest checkpoint.
#
# Environment (sbatch passes the submitting shell's environment on):
#   RUN_DIR            the run folder (default runs/slurm-<job name>, under the submit directory):
#                      checkpoints/, eval/ (the evaluator's reports), logs/ (learner.log,
#                      evaluator.log, actor-<host>-<rank>.log; appended to on resume) and
#                      prometheus-{learner,evaluator,actors}.json (Prometheus file_sd targets).
#   ZENOH_PORT         the learner listens on tcp/0.0.0.0:ZENOH_PORT on the first node; actors and
#                      the evaluator connect to that node's Slurm address (default 7447).
#   METRICS_ADDRESS    where every service serves /metrics (default 127.0.0.1: on its node only).
#                      Set it to 0.0.0.0, or a private network's address, for a Prometheus
#                      elsewhere.
#   LEARNER_METRICS_PORT     the learner's /metrics port (default 9100).
#   EVALUATOR_METRICS_PORT   the evaluator's (default 9102).
#   ACTOR_METRICS_PORT_BASE  actor i of a node serves /metrics on this +i (default 9110).
#   ACTOR_FLAGS        extra `ctxnav actor` flags (split on spaces), e.g. "--num-envs 16".
#   EVALUATOR_FLAGS    extra `ctxnav evaluator` flags, e.g. "--every-frames 1000000 --validation".
#   CTXNAV             the ctxnav executable (default .venv/bin/ctxnav, from the submit directory).
set -uo pipefail

usage() { # the comment above, and exit with $1
    sed -n '/^# A ctxnav run/,/^set -uo/{/^set -uo/d;s/^# \{0,1\}//;p}' "$0"
    exit "$1"
}
case "${1:-}" in -h | --help) usage 0 ;; esac
if [ -z "${SLURM_JOB_ID:-}" ]; then
    echo "ctxnav.sbatch: not in a Slurm job; submit it: sbatch deploy/slurm/ctxnav.sbatch [learner flags...]" >&2
    usage 2 >&2
fi
RUN_DIR=$(realpath -m "${RUN_DIR:-runs/slurm-$SLURM_JOB_NAME}")
ZENOH_PORT=${ZENOH_PORT:-7447}
METRICS_ADDRESS=${METRICS_ADDRESS:-127.0.0.1}
LEARNER_METRICS_PORT=${LEARNER_METRICS_PORT:-9100}
EVALUATOR_METRICS_PORT=${EVALUATOR_METRICS_PORT:-9102}
ACTOR_METRICS_PORT_BASE=${ACTOR_METRICS_PORT_BASE:-9110}
read -ra actor_flags <<<"${ACTOR_FLAGS:-}"
read -ra evaluator_flags <<<"${EVALUATOR_FLAGS:-}"
CTXNAV=${CTXNAV:-.venv/bin/ctxnav}
if ! command -v "$CTXNAV" >/dev/null; then
    echo "ctxnav.sbatch: no ctxnav executable at $CTXNAV (in $PWD): submit from the repository root after deploy/setup.sh, or set CTXNAV" >&2
    exit 2
fi
export PYTHONUNBUFFERED=1

# The nodes in order, each one's address (as Slurm reaches it) and CPUs: SLURM_JOB_CPUS_PER_NODE
# reads e.g. "32(x3),16" for three nodes of 32 CPUs and one of 16.
mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
declare -A address
while read -r name addr; do address[$name]=$addr; done < <(
    scontrol -o show node "$SLURM_JOB_NODELIST" | sed -E 's/^NodeName=(\S+) .*NodeAddr=(\S+).*/\1 \2/'
)
cpus=()
IFS=, read -ra groups <<<"$SLURM_JOB_CPUS_PER_NODE"
for group in "${groups[@]}"; do
    repeat=1
    [[ $group =~ \(x([0-9]+)\) ]] && repeat=${BASH_REMATCH[1]}
    for ((i = 0; i < repeat; i++)); do cpus+=("${group%%(*}"); done
done
first=${nodes[0]}
endpoint=tcp/${address[$first]:-$first}:$ZENOH_PORT
actors=("$((cpus[0] - 1))" "${cpus[@]:1}") # per node
total_actors=0
for n in "${actors[@]}"; do total_actors=$((total_actors + n)); done

# Prometheus file_sd targets files: each service's address:port, labelled with its node.
mkdir -p "$RUN_DIR/logs" "$RUN_DIR/checkpoints" "$RUN_DIR/eval"
group() { # group NODE PORT...
    local node=$1 list=()
    shift
    for port; do list+=("\"${address[$node]:-$node}:$port\""); done
    printf '{"targets": [%s], "labels": {"host": "%s"}}' "$(IFS=,; echo "${list[*]}")" "$node"
}
echo "[$(group "$first" "$LEARNER_METRICS_PORT")]" >"$RUN_DIR/prometheus-learner.json"
echo "[$(group "$first" "$EVALUATOR_METRICS_PORT")]" >"$RUN_DIR/prometheus-evaluator.json"
actor_groups=()
for i in "${!nodes[@]}"; do
    n=${actors[i]}
    [ "$n" -gt 0 ] && actor_groups+=("$(group "${nodes[i]}" $(seq "$ACTOR_METRICS_PORT_BASE" $((ACTOR_METRICS_PORT_BASE + n - 1))))")
done
echo "[$(IFS=,; echo "${actor_groups[*]}")]" >"$RUN_DIR/prometheus-actors.json"

echo "ctxnav.sbatch: job $SLURM_JOB_ID on ${nodes[*]} (CPUs ${cpus[*]}): learner on $first ($endpoint)," \
    "$total_actors actor(s), evaluator; run folder $RUN_DIR" >&2
echo "ctxnav.sbatch: learner metrics on $first at http://$METRICS_ADDRESS:$LEARNER_METRICS_PORT/metrics;" \
    "logs in $RUN_DIR/logs/; scancel $SLURM_JOB_ID stops the run" >&2

# Each step overlaps the others (--overlap): the layout by node is made here, so that no step
# waits for CPUs or memory another step holds. Logs are appended to, over resumes.
step=(srun --overlap --open-mode=append)
# An actor's metrics port: the base plus its rank on its node.
actor='exec "$0" actor --connect "$1" --metrics-address "$2" --metrics-port $(($3 + SLURM_LOCALID)) "${@:4}"'
actor_args=("$CTXNAV" "$endpoint" "$METRICS_ADDRESS" "$ACTOR_METRICS_PORT_BASE" "${actor_flags[@]}")

"${step[@]}" --nodes=1 --ntasks=1 -w "$first" --output="$RUN_DIR/logs/learner.log" \
    "$CTXNAV" learner --listen "tcp/0.0.0.0:$ZENOH_PORT" --metrics-address "$METRICS_ADDRESS" \
    --metrics-port "$LEARNER_METRICS_PORT" --checkpoint-dir "$RUN_DIR/checkpoints" "$@" &
learner=$!
followers=()
if [ "${actors[0]}" -gt 0 ]; then
    "${step[@]}" --nodes=1 --ntasks="${actors[0]}" -w "$first" --output="$RUN_DIR/logs/actor-%N-%t.log" \
        bash -c "$actor" "${actor_args[@]}" &
    followers+=($!)
fi
if [ "${#nodes[@]}" -gt 1 ]; then
    "${step[@]}" --nodes=$((${#nodes[@]} - 1)) --ntasks=$((total_actors - actors[0])) --exclude="$first" \
        --output="$RUN_DIR/logs/actor-%N-%t.log" bash -c "$actor" "${actor_args[@]}" &
    followers+=($!)
fi
"${step[@]}" --nodes=1 --ntasks=1 -w "$first" --output="$RUN_DIR/logs/evaluator.log" \
    nice -n 10 "$CTXNAV" evaluator --connect "$endpoint" --metrics-address "$METRICS_ADDRESS" \
    --metrics-port "$EVALUATOR_METRICS_PORT" --out-dir "$RUN_DIR/eval" "${evaluator_flags[@]}" &
followers+=($!)

# scancel (and the time limit) sends SIGTERM to every step's processes itself. A signal to this
# script alone (scancel --batch, sbatch --signal=B:TERM@60), or the learner's end at its frame
# budget, is passed to the steps the same way: by Slurm, since srun turns a SIGTERM into SIGKILL.
stop() {
    scancel --signal=TERM "$SLURM_JOB_ID" 2>/dev/null
}
trap stop TERM INT
wait_for() { # the exit status of step $1; a trapped signal interrupts `wait`, so wait again
    local rc
    while :; do
        rc=0
        wait "$1" || rc=$?
        kill -0 "$1" 2>/dev/null || return "$rc"
    done
}
wait_for "$learner"
status=$?
stop
for pid in "${followers[@]}"; do wait_for "$pid"; done
echo "ctxnav.sbatch: the learner's step exited with $status" >&2
exit "$status"
