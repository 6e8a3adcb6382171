#!/usr/bin/env bash
# The float32 / bfloat16 learner-products A/B of docs/benchmarks.md (2026-12-24): ours_lstm on kitchens
# 0-1 (the throughput benchmark's scenes and targets, CNN features cached by `ctxnav bench throughput`),
# 600k frames, two seeds per dtype, `ctxnav train` in one process each (two at a time on a 2-core host),
# then 100 fixed episodes per scene and target on those known scenes. Run from the repository root.
set -euo pipefail
for seed in 0 1; do
  for products in float32 bfloat16; do
    run=runs/ab-lstm-$products-s$seed
    .venv/bin/ctxnav train --model ours_lstm --rooms kitchen --indices 0-1 --targets Microwave,CoffeeMachine \
      --frames 600000 --products "$products" --seed "$seed" --eval-episodes 20 --log-interval 30 --run-dir "$run"
    .venv/bin/ctxnav eval --checkpoint "$run/checkpoints" --episodes 100 --splits known_scenes_known_targets \
      --done-modes done --out-dir "$run/eval100"
  done
done
