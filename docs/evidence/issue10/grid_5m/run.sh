#!/usr/bin/env bash
# Context against none where it is cheap to train far: the grid-only pair at 5 M frames (5x the four-room
# plan's budget, a fifth of the paper's), all four room types, 50 fixed episodes per scene and target.
# Seed 0 ran with SEEDS=1 (the default); seeds 1 and 2 were added with SEEDS=2, then SEEDS=3, after copying
# the committed cells into runs/reproduce-grid-5m/cells, so only the new seed trained. The row
# ours_grid_semantic (seeds 0 and 1) ran with the same flags and `--only ours_grid_semantic --seeds 2`.
# Resumable: run it again after an interruption. Run from the repository root; the report:
#   .venv/bin/ctxnav reproduce --report --run-dir docs/evidence/issue10/grid_5m \
#       --report-out docs/results-grid-5m.md --notes docs/results-grid-5m-notes.md
set -euo pipefail
cd "$(dirname "$0")/../../../.."
.venv/bin/ctxnav reproduce --only ours_grid ours_grid_no_context --seeds "${SEEDS:-1}" --main-seeds 1 \
  --rooms kitchen living_room bedroom bathroom --budget-frames 5000000 --episodes 50 --evaluations 4 \
  --run-dir runs/reproduce-grid-5m --zenoh-port 7611 --metrics-port 9400
