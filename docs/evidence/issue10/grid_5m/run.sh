#!/usr/bin/env bash
# Context against none where it is cheap to train far: the grid-only pair at 5 M frames (5x the four-room
# plan's budget, a fifth of the paper's), all four room types, seed 0, 50 fixed episodes per scene and
# target. Resumable: run it again after an interruption. Run from the repository root; the report:
#   .venv/bin/ctxnav reproduce --report --run-dir docs/evidence/issue10/grid_5m \
#       --report-out docs/results-grid-5m.md --notes docs/results-grid-5m-notes.md
set -euo pipefail
cd "$(dirname "$0")/../../../.."
.venv/bin/ctxnav reproduce --only ours_grid ours_grid_no_context --seeds 1 --main-seeds 1 \
  --rooms kitchen living_room bedroom bathroom --budget-frames 5000000 --episodes 50 --evaluations 4 \
  --run-dir runs/reproduce-grid-5m --zenoh-port 7611 --metrics-port 9400
