"""How small the unseen test scenes' ground-truth boxes are: the share with fewer visible pixels (the
instance map's count) and with a smaller box area than each cut, on the frames `detector eval` scores
(64 a scene, the evaluation seed). Training never targets boxes under `min_pixels` (16) visible pixels.

    .venv/bin/python docs/evidence/issue11/visible_pixels.py > docs/evidence/issue11/visible-pixels-test.txt
"""

import numpy as np

from ctxnav.perception.dataset import load_frames, split_scene_ids
from ctxnav.services.detector import EVAL_SEED
from ctxnav.world.boxes import PIXELS, X1, X2, Y1, Y2
from ctxnav.world.scene import WorldConfig

frames = load_frames(split_scene_ids("test"), WorldConfig(), 64, EVAL_SEED)
boxes = np.concatenate([f.boxes for f in frames])
area = (boxes[:, X2] - boxes[:, X1]) * (boxes[:, Y2] - boxes[:, Y1])
print(f"{sum(len(f) for f in frames)} test frames, {len(boxes)} boxes")
for cut in (4, 16, 64, 256):
    print(f"under {cut} pixels: visible {np.mean(boxes[:, PIXELS] < cut):.3f}, box area {np.mean(area < cut):.3f}")
