#!/usr/bin/env bash
# The generalisation figure (docs/scaling.md): `ctxnav cluster` runs of ours_grid on all four room
# types with known targets, one frame budget, N train scenes per room type, the evaluator with
# --validation keeping the weights that do best on the validation scenes (eval/best.pt); then each
# best.pt evaluated on the unseen test scenes with known and with unseen targets.
# Resumable: a run whose final evaluation exists is skipped; an interrupted cluster resumes from its
# learner checkpoint when started again with the same run folder.
# Usage: docs/evidence/issue9/scaling.sh [N ...]   (default: 10 40 160)
# Budgets: FRAMES per run (default 3,000,000), EVAL_EVERY frames between evaluations (1,000,000),
# EPISODES per test scene and target in the final evaluation (100; the paper's is 250), Done signal only.
set -euo pipefail
cd "$(dirname "$0")/../../.."
FRAMES=${FRAMES:-3000000}
EVAL_EVERY=${EVAL_EVERY:-1000000}
EPISODES=${EPISODES:-100}
CTX=.venv/bin/ctxnav
for n in "${@:-10 40 160}"; do
    for N in $n; do
        run=runs/scaling-$N
        if [ -f "$run/final/results.jsonl" ]; then echo "N=$N: done already ($run/final)"; continue; fi
        start=$(date +%s)
        $CTX cluster --run "scaling$N" --run-dir "$run" --train-scenes "$N" --model ours_grid --targets known \
            --frames "$FRAMES" --validation --eval-every-frames "$EVAL_EVERY" --seed 0 > "$run.log" 2>&1 || true
        trained=$(date +%s)
        $CTX eval --checkpoint "$run/eval/best.pt" --episodes "$EPISODES" --done-modes done \
            --splits unseen_scenes_known_targets unseen_scenes_unseen_targets --out-dir "$run/final" > "$run/final.log" 2>&1
        echo "{\"train_scenes\": $N, \"frames\": $FRAMES, \"train_s\": $((trained - start)), \"eval_s\": $(( $(date +%s) - trained ))}" > "$run/final/wall.json"
        echo "N=$N: trained in $((trained - start)) s, evaluated in $(( $(date +%s) - trained )) s"
    done
done
