#!/usr/bin/env bash
# The learned detector of docs/detector.md: train (resumable: run again after an interruption), score on
# the train and the unseen test scenes, draw Fig. 4, fit the noise model. Settings by environment:
#   RUN (runs/detector), STEPS (10000, what the committed figures used; the config's default is 20000),
#   MINUTES (unset: to the end), EXTRA (more train flags)
set -euo pipefail
cd "$(dirname "$0")/../../.."
RUN=${RUN:-runs/detector}
STEPS=${STEPS:-10000}
.venv/bin/ctxnav detector train --run-dir "$RUN" --steps "$STEPS" ${MINUTES:+--minutes "$MINUTES"} ${EXTRA:-}
for split in train test; do
    .venv/bin/ctxnav detector eval --weights "$RUN/detector.pt" --split "$split" --frames-per-scene 64 \
        --json "docs/evidence/issue11/metrics-$split.json"
done
.venv/bin/ctxnav detector show --weights "$RUN/detector.pt" --split test --out-dir docs
.venv/bin/ctxnav detector eval --weights "$RUN/detector.pt" --split test --frames-per-scene 64 --min-area 256 \
    --json docs/evidence/issue11/metrics-test-min-area-256.json
cp "$RUN/train-metrics.json" docs/evidence/issue11/threshold-train-frames.json
.venv/bin/ctxnav detector fit-noise --weights "$RUN/detector.pt" && cp "$RUN/noise.json" docs/evidence/issue11/noise.json
.venv/bin/python -c "import json, sys, torch; s = torch.load(sys.argv[1], weights_only=True)
json.dump({k: s[k] for k in ('detector', 'train', 'score_threshold', 'losses')}, open(sys.argv[2], 'w'), indent=0)" \
    "$RUN/detector.pt" docs/evidence/issue11/train-losses.json
