#!/usr/bin/env bash
# Ours (GT) at 2 M frames (twice the four-room plan's budget): the budget that fits one session of the
# project's 2-core AMD EPYC (AVX2) when the 80 scenes' CNN features must be computed first on a new
# machine (109,752 states: 65 minutes on two processes, 28.2 states/s, fifteenth session). A cell then
# trains in about 23 minutes (1,424 frames/s) and evaluates in about 4; feat_5m/run.sh is the 5 M-frame
# plan for a session that starts with the features cached. All four room types, 50 fixed episodes per
# scene and target, 5 validation evaluations; seed 0, or seeds 0 and 1 with SEEDS=2; ROWS picks the rows
# (default ours_gt; ROWS=ours_gt_no_context is its pair). Resumable: run it again after an interruption.
# Run from the repository root; the report:
#   .venv/bin/ctxnav reproduce --report --run-dir docs/evidence/issue10/feat_2m \
#       --report-out docs/results-feat-2m.md --notes docs/results-feat-2m-notes.md
set -euo pipefail
cd "$(dirname "$0")/../../../.."
.venv/bin/ctxnav reproduce --only ${ROWS:-ours_gt} --seeds 1 --main-seeds "${SEEDS:-1}" \
  --rooms kitchen living_room bedroom bathroom --budget-frames 2000000 --episodes 50 --evaluations 5 \
  --run-dir runs/reproduce-feat-2m --zenoh-port 7621 --metrics-port 9500
