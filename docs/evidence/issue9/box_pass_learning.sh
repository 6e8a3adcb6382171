#!/usr/bin/env bash
# The learning effect of the cube box pass: the same short `ctxnav train` run with the cube pass
# (the default) and with the 400x300 reference (--box-pass direct), bathrooms only (the 10 train
# scenes, known targets, ours_grid, seed 0), each evaluated on the unseen test bathrooms with its
# own box pass; the cube-trained policy is also evaluated on the reference observations.
# Budget: FRAMES frames per run (default 1,500,000), one core each. Writes runs/box-pass-*/.
set -euo pipefail
cd "$(dirname "$0")/../../.."
FRAMES=${FRAMES:-1500000}
EPISODES=${EPISODES:-50}
CTX=.venv/bin/ctxnav
SPLITS=(unseen_scenes_known_targets unseen_scenes_unseen_targets)
for pass in cube direct; do
    $CTX train --rooms bathroom --model ours_grid --frames "$FRAMES" --seed 0 --box-pass "$pass" \
        --run-dir "runs/box-pass-$pass" --log-interval 30 > "runs/box-pass-$pass.log" 2>&1 &
done
wait
for pass in cube direct; do
    $CTX eval --checkpoint "runs/box-pass-$pass/checkpoints" --episodes "$EPISODES" --splits "${SPLITS[@]}" \
        --out-dir "runs/box-pass-$pass/eval" > "runs/box-pass-$pass/eval.log" 2>&1 &
done
wait
$CTX eval --checkpoint runs/box-pass-cube/checkpoints --episodes "$EPISODES" --splits "${SPLITS[@]}" \
    --box-pass direct --out-dir runs/box-pass-cube/eval-on-direct > runs/box-pass-cube/eval-on-direct.log 2>&1
