#!/usr/bin/env bash
# The learned detector of docs/detector.md: train (resumable: run again after an interruption), score on
# the train and the unseen test scenes, draw Fig. 4, fit the noise model. Settings by environment:
#   RUN (runs/detector), STEPS (10000, what the first committed figures used; the config's default is 20000),
#   THREADS (1: torch threads of the training, and its frame-rendering workers), MINUTES (unset: to the end),
#   EVIDENCE (docs/evidence/issue11: where the metrics go), PICTURES (docs: Fig. 4's folder), EXTRA (more
#   train flags). The 20,000-step run from scratch (2026-12-25) was
#   RUN=runs/detector-20k STEPS=20000 THREADS=2 EVIDENCE=docs/evidence/issue11/scratch-20k
#   and the deep-wide file (2026-12-25, the best so far) trained from its trunk with
#   RUN=runs/detector-deep STEPS=20000 THREADS=2 EVIDENCE=docs/evidence/issue11/deep-wide \
#   EXTRA="--widths 16 32 64 192 320 --init-from runs/detector-20k/detector.pt" (only train and test eval ran)
set -euo pipefail
cd "$(dirname "$0")/../../.."
RUN=${RUN:-runs/detector}
STEPS=${STEPS:-10000}
THREADS=${THREADS:-1}
EVIDENCE=${EVIDENCE:-docs/evidence/issue11}
PICTURES=${PICTURES:-docs}
export OMP_NUM_THREADS="$THREADS"
mkdir -p "$EVIDENCE"
.venv/bin/ctxnav detector train --run-dir "$RUN" --steps "$STEPS" --threads "$THREADS" --workers "$THREADS" \
    ${MINUTES:+--minutes "$MINUTES"} ${EXTRA:-}
for split in train test; do
    .venv/bin/ctxnav detector eval --weights "$RUN/detector.pt" --split "$split" --frames-per-scene 64 \
        --json "$EVIDENCE/metrics-$split.json"
done
.venv/bin/ctxnav detector show --weights "$RUN/detector.pt" --split test --out-dir "$PICTURES"
.venv/bin/ctxnav detector eval --weights "$RUN/detector.pt" --split test --frames-per-scene 64 --min-area 256 \
    --json "$EVIDENCE/metrics-test-min-area-256.json"
cp "$RUN/train-metrics.json" "$EVIDENCE/threshold-train-frames.json"
.venv/bin/ctxnav detector fit-noise --weights "$RUN/detector.pt" --noise-out "$RUN/noise.json"
cp "$RUN/noise.json" "$EVIDENCE/noise.json"
.venv/bin/python -c "import json, sys, torch; s = torch.load(sys.argv[1], weights_only=True)
keys = ('detector', 'train', 'score_threshold', 'class_thresholds', 'losses')
json.dump({k: s.get(k) for k in keys}, open(sys.argv[2], 'w'), indent=0)" "$RUN/detector.pt" "$EVIDENCE/train-losses.json"
