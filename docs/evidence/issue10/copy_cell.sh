#!/usr/bin/env bash
# copy_cell.sh ROW SEED: a finished reproduction cell's small evidence (no weights) from runs/$RUN into
# docs/evidence/issue10/$EVIDENCE (defaults: reproduce-four, four_rooms); episodes.npz recompressed.
# Then: .venv/bin/ctxnav reproduce --report --run-dir docs/evidence/issue10/$EVIDENCE ...
set -euo pipefail
cd "$(dirname "$0")/../../.."
src=runs/${RUN:-reproduce-four}/cells/$1/seed$2
dst=docs/evidence/issue10/${EVIDENCE:-four_rooms}/cells/$1/seed$2
test -f "$src/result.json"
mkdir -p "$dst/eval"
cp "$src/result.json" "$dst/"
cp "$src/final/table.md" "$dst/final_table.md"
cp "$src/eval/results.jsonl" "$dst/eval/"
if [ -f "$src/final-offered.json" ]; then cp "$src/final-offered.json" "$dst/"; fi
.venv/bin/python -c "
import numpy as np, sys
z = np.load(sys.argv[1], allow_pickle=False)
np.savez_compressed(sys.argv[2], **{k: z[k] for k in z.files})" "$src/episodes.npz" "$dst/episodes.npz"
ls -la "$dst"
