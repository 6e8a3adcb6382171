#!/usr/bin/env bash
# Ours (GT) at 2 M frames (twice the four-room plan's budget): the budget that fitted the fourteenth
# session's 2-core AMD EPYC (AVX2) after the 80 scenes' CNN features (109,752 states, about 95 minutes on
# two processes there) had to be computed again on a new machine; feat_5m/run.sh is the 5 M-frame plan
# for a session that starts with them cached. All four room types, seed 0, 50 fixed episodes per scene
# and target, 5 validation evaluations. Resumable: run it again after an interruption. Run from the
# repository root; the report:
#   .venv/bin/ctxnav reproduce --report --run-dir docs/evidence/issue10/feat_2m \
#       --report-out docs/results-feat-2m.md --notes docs/results-feat-2m-notes.md
set -euo pipefail
cd "$(dirname "$0")/../../../.."
.venv/bin/ctxnav reproduce --only ours_gt --seeds 1 --main-seeds 1 \
  --rooms kitchen living_room bedroom bathroom --budget-frames 2000000 --episodes 50 --evaluations 5 \
  --run-dir runs/reproduce-feat-2m --zenoh-port 7621 --metrics-port 9500
