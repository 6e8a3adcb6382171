#!/usr/bin/env bash
# A reduced reproduction: the rows that fit a 2-core machine in an afternoon, by default on
# bathrooms only, 1 M frames a training cell, one seed, 50 fixed episodes per scene and target.
# Resumable: run it again after an interruption. Budget and rows by environment:
#   ROOMS (bathroom), FRAMES (1000000), EPISODES (50), ROWS (below), RUN (runs/reproduce-reduced)
# docs/results-bathroom.md is the default; docs/results.md came from (see docs/results-notes.md)
#   ROOMS="kitchen living_room bedroom bathroom" ROWS="random baseline ours_gt ours_gt_no_context ours_grid" \
#   RUN=runs/reproduce-four ZENOH_PORT=7611 METRICS_PORT=9400 docs/evidence/issue10/reduced_plan.sh
# Its last line writes the run's report; the committed pages are regenerated with --notes (notes files).
set -euo pipefail
cd "$(dirname "$0")/../../.."
ROWS=${ROWS:-random baseline ours_gt ours_gt_no_context ours_grid ours_grid_depth ours_gt_depth}
RUN=${RUN:-runs/reproduce-reduced}
.venv/bin/ctxnav reproduce --only $ROWS --rooms ${ROOMS:-bathroom} --budget-frames "${FRAMES:-1000000}" \
    --episodes "${EPISODES:-50}" --main-seeds 1 --evaluations 4 --run-dir "$RUN" \
    --zenoh-port "${ZENOH_PORT:-7447}" --metrics-port "${METRICS_PORT:-9100}"
.venv/bin/ctxnav reproduce --report --run-dir "$RUN" --report-out docs/results.md
