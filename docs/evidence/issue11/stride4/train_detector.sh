#!/usr/bin/env bash
# a stride-4 detector (head 32) warm-started from the 20k stride-8 trunk, for the small classes (issue 11's F1); resumable
cd /work/det
export OMP_NUM_THREADS=1
nice -n 19 .venv/bin/ctxnav detector train --run-dir /work/main/runs/detector-s4 --output-stride 4 --head-width 32 \
  --init-from /work/main/runs/detector-20k/detector.pt --steps 10000 --workers 1 || exit $?
nice -n 19 .venv/bin/ctxnav detector eval --weights /work/main/runs/detector-s4/detector.pt --split test --json /work/main/runs/detector-s4/metrics-test.json
nice -n 19 .venv/bin/ctxnav detector eval --weights /work/main/runs/detector-s4/detector.pt --split train --json /work/main/runs/detector-s4/metrics-train.json
