"""The CNN feature extractor's time a frame by batch size, one thread (docs/features.md, "Batch size").

Run from the repository root with nothing else busy: `.venv/bin/python docs/evidence/features/batch_size.py
--json docs/evidence/features/batch-size-<machine>.json`. 32 random 400x300 frames, resize and
normalisation done first (not timed), then each batch size twice over the same 32 frames; also the
largest difference from batch 32's features.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from ctxnav.models.features import FeatureConfig, FeatureExtractor

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--json", help="write the figures here")
args = parser.parse_args()
torch.set_num_threads(1)
extractor = FeatureExtractor(FeatureConfig(threads=1))
frames = np.random.default_rng(0).integers(0, 255, (32, 300, 400, 3), dtype=np.uint8)
results: dict[str, list[float]] = {}
largest_difference: dict[str, float] = {}
with torch.inference_mode():
    reference = extractor.network.features(extractor.preprocess(frames))
    for _ in range(2):
        for batch in (1, 2, 4, 8, 16, 32):
            inputs = [extractor.preprocess(frames[a : a + batch]) for a in range(0, len(frames), batch)]
            extractor.network.features(inputs[0])  # warm-up
            start = time.perf_counter()
            outputs = [extractor.network.features(x) for x in inputs]
            ms = 1e3 * (time.perf_counter() - start) / len(frames)
            results.setdefault(str(batch), []).append(round(ms, 1))
            largest_difference[str(batch)] = float((torch.cat(outputs) - reference).abs().max())
print("| batch | ms a frame (two runs) | largest difference from batch 32 |\n| ---: | ---: | ---: |")
for batch, times in results.items():
    print(f"| {batch} | {', '.join(f'{t:.1f}' for t in times)} | {largest_difference[batch]:.1e} |")


def cpu_name() -> str:
    """The CPU's model name where Linux gives it (platform.processor() is often empty there)."""
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


report = {
    "machine": cpu_name(),
    "cpu_capability": torch.backends.cpu.get_cpu_capability(),
    "torch": torch.__version__,
    "ms_per_frame": results,
    "largest_difference_from_batch_32": largest_difference,
}
if args.json:
    with open(args.json, "w") as f:
        json.dump(report, f, indent=1)
print(json.dumps(report))
