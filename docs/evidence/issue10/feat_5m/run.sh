#!/usr/bin/env bash
# Whether a longer budget lifts Ours (GT)'s SPL to the issue's 25 (15.4 at 1 M frames, still rising on
# validation when the budget ended) and where context stands against none for the feature models:
# Ours (GT), then Ours (GT & w/o context), 5 M frames each (5x the four-room plan's budget, a fifth of the
# paper's), all four room types, seed 0, 50 fixed episodes per scene and target. Measured (2-core AMD
# EPYC, features cached): seed 0 (sixteenth session) 3,321 and 3,256 s of training (1,505 and 1,535
# frames/s) and 166 and 143 s of evaluation; seed 1 (seventeenth, SEEDS=2) 3,420 and 3,500 s (1,462 and
# 1,428 frames/s), 194 and 176 s; on a new machine the 80 scenes' features take 65 minutes first.
# Resumable: run it again after an interruption (each cell from its last checkpoint); ROWS="ours_gt" runs
# one cell, SEEDS=2 adds seed 1. Run from the repository root; the report:
#   .venv/bin/ctxnav reproduce --report --run-dir docs/evidence/issue10/feat_5m \
#       --report-out docs/results-feat-5m.md --notes docs/results-feat-5m-notes.md
set -euo pipefail
cd "$(dirname "$0")/../../../.."
.venv/bin/ctxnav reproduce --only ${ROWS:-ours_gt ours_gt_no_context} --seeds 1 --main-seeds "${SEEDS:-1}" \
  --rooms kitchen living_room bedroom bathroom --budget-frames 5000000 --episodes 50 --evaluations 5 \
  --run-dir runs/reproduce-feat-5m --zenoh-port 7621 --metrics-port 9500
