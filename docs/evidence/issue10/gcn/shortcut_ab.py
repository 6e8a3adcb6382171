"""A/B of the GCN's quiet-node shortcut (GraphBranch) against SAVN's dense product, one thread.

The learner update of 5 x 16 samples and acting inference of a batch of 16 (`ctxnav bench learning`'s
method), the real class graph and frames with about 9 classes in view (`example_inputs`), the two
implementations interleaved six times. Run from the repository root:
    .venv/bin/python docs/evidence/issue10/gcn/shortcut_ab.py docs/evidence/issue10/gcn/shortcut_ab.json
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ctxnav.context.grid import GridConfig
from ctxnav.context.relations import class_graph
from ctxnav.learning.learner import Learner, LearnerConfig
from ctxnav.learning.rollout import Rollout
from ctxnav.models.gcn import GraphBranch, GraphInputs, example_graph
from ctxnav.models.policies import ModelConfig, build_model, example_inputs

SHORTCUT = GraphBranch.forward


def dense(self: GraphBranch, scores: torch.Tensor) -> torch.Tensor:
    """The forward pass before the shortcut: every node's hidden product for every frame."""
    words = self.first(self.word(self.words), self.adjacency)
    x = torch.relu(words + (scores @ self.adjacency.T).unsqueeze(-1) * self.score)
    x = torch.relu(self.hidden(x, self.adjacency))
    return self.readout(self.out(x, self.adjacency).squeeze(-1))


def timed_ms(run, repeats: int) -> float:
    run()  # warm-up
    start = time.perf_counter()
    for _ in range(repeats):
        run()
    return (time.perf_counter() - start) / repeats * 1e3


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    graph = GraphInputs(class_graph().adjacency, example_graph(300).words)
    model = build_model(ModelConfig(name="gcn"), GridConfig(), graph)
    batch, steps = 16, 5
    obs = {k: v.numpy() for k, v in example_inputs(model.spec, steps + 1, batch).items()}
    shape = (steps, batch)
    rollout = Rollout(
        obs, np.zeros(shape, np.int64), np.zeros(shape, np.float32), np.zeros(shape, bool),
        np.full(shape, -2.2, np.float32), np.zeros((steps + 1, batch), bool), 0, None,
    )  # fmt: skip
    acting = example_inputs(model.spec, 1, batch)
    update = {"dense": [], "shortcut": []}
    inference = {"dense": [], "shortcut": []}
    for _ in range(6):
        for name, forward in (("dense", dense), ("shortcut", SHORTCUT)):
            GraphBranch.forward = forward
            learner = Learner(model, LearnerConfig())  # fresh: a learner refuses rollouts grown too stale
            update[name].append(timed_ms(lambda learner=learner: learner.update(rollout), 10))
            with torch.inference_mode():
                inference[name].append(timed_ms(lambda: model(acting), 50))
    result = {
        name: {
            "update_ms_median": float(np.median(update[name])),
            "update_runs_ms": [round(v, 1) for v in update[name]],
            "inference_ms_batch16_median": float(np.median(inference[name])),
        }
        for name in update
    }
    result["update_speedup"] = result["dense"]["update_ms_median"] / result["shortcut"]["update_ms_median"]
    text = json.dumps(result, indent=1)
    print(text)
    if len(sys.argv) > 1:
        Path(sys.argv[1]).write_text(text + "\n")


if __name__ == "__main__":
    main()
