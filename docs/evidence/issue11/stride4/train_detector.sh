#!/usr/bin/env bash
# A stride-4 detector (head 32) from scratch, 10,000 steps (as the stride-8 file of 10,000 steps it is
# compared with; the config's default is 20,000), for the small classes (issue 11's F1); resumable: run it
# again after a kill (the rendered frames stay in the scene cache, the checkpoint in runs/detector-s4).
# One thread by default, so a reproduction can share the machine; beside one, start it in a session of its
# own and nice that session (a plain `nice` does not rank it, docs/benchmarks.md):
#   setsid nohup docs/evidence/issue11/stride4/train_detector.sh > runs/detector-s4.log 2>&1 < /dev/null &
#   echo 19 > /proc/$!/autogroup
# With the machine to itself, THREADS=2 (0.56x the time a step; the run went so from step 221, 2026-12-22).
# The metrics land beside the weights, in runs/detector-s4.
set -euo pipefail
cd "$(dirname "$0")/../../../.."
THREADS="${THREADS:-1}"
export OMP_NUM_THREADS="$THREADS"
RUN=runs/detector-s4
.venv/bin/ctxnav detector train --run-dir "$RUN" --output-stride 4 --head-width 32 --steps 10000 --workers 1 \
    --threads "$THREADS"
for split in test train; do
    .venv/bin/ctxnav detector eval --weights "$RUN/detector.pt" --split "$split" --frames-per-scene 64 \
        --json "$RUN/metrics-$split.json"
done
