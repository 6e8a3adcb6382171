#!/usr/bin/env bash
# a stride-4 detector (head 32) from scratch, 20,000 steps (the config's default), for the small classes
# (issue 11's F1); resumable: run it again after a kill. The tenth session's warm start from the 20k
# stride-8 trunk (--init-from runs/detector-20k/detector.pt --steps 10000) was lost with that file.
cd /work/det
export OMP_NUM_THREADS=1
nice -n 19 .venv/bin/ctxnav detector train --run-dir /work/main/runs/detector-s4 --output-stride 4 --head-width 32 \
  --steps 20000 --workers 1 || exit $?
nice -n 19 .venv/bin/ctxnav detector eval --weights /work/main/runs/detector-s4/detector.pt --split test --frames-per-scene 64 --json /work/main/runs/detector-s4/metrics-test.json
nice -n 19 .venv/bin/ctxnav detector eval --weights /work/main/runs/detector-s4/detector.pt --split train --frames-per-scene 64 --json /work/main/runs/detector-s4/metrics-train.json
