"""One checkpoint format: what `ctxnav train` and the learner write, what the evaluator keeps as its best
weights, and what the learner's resume and `ctxnav eval` read; anything else is refused by name."""

from __future__ import annotations

import os
import subprocess
from dataclasses import replace

import pytest
import torch

from ctxnav.config import from_dict, to_dict
from ctxnav.evaluation import BestWeights
from ctxnav.experiment import ExperimentConfig, make_model
from ctxnav.learning.checkpoint import (
    FORMAT_VERSION,
    Checkpoint,
    CheckpointDir,
    CheckpointError,
    find_checkpoint,
    read_checkpoint,
    write_checkpoint,
)
from ctxnav.learning.learner import Learner, LearnerConfig
from ctxnav.services.learner.service import LearnerService, LearnerServiceConfig
from ctxnav.training import train_local
from tests.helpers import SMALL_RUN


def same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_one_format_across_train_the_learner_the_evaluator_and_eval(tmp_path):
    config = replace(SMALL_RUN, num_envs=4, learner=LearnerConfig(total_frames=400))
    run = tmp_path / "train"
    trained = train_local(config, run_dir=run, log_interval=1e9)
    saved = read_checkpoint(trained.checkpoint)
    assert saved.resumable and saved.frames == trained.frames >= 400 and saved.version > 0

    # the learner service resumes from what `ctxnav train` wrote (no session is opened to build it)
    service = LearnerService(config, LearnerServiceConfig(checkpoint_dir=str(run / "checkpoints")))
    learner = service.learner
    assert (learner.version, learner.frames, learner.updates) == (saved.version, saved.frames, saved.updates)
    assert same_weights(service.model.state_dict(), saved.model)
    assert service.learner.optimizer.state_dict()["state"].keys() == saved.optimizer["state"].keys()
    service.checkpoint()  # and writes the same format again
    resumed, _ = CheckpointDir(run / "checkpoints").latest(resumable=True)
    assert resumed.version == saved.version and resumed.config == to_dict(config)

    # the evaluator's best weights: the same format, weights only
    BestWeights(tmp_path / "best.pt").offer(0.4, service.model, config, learner.version, learner.frames)
    best = read_checkpoint(tmp_path / "best.pt")
    assert not best.resumable and best.validation_spl == 0.4
    with pytest.raises(CheckpointError, match="cannot be resumed"):
        Learner(make_model(config), config.learner).restore(best)

    # and what `ctxnav eval` reads: any of them, a file or a run's folder, into a model of the run's config
    for where in (trained.checkpoint, run / "checkpoints", tmp_path / "best.pt"):
        checkpoint = find_checkpoint(where)
        model = make_model(from_dict(ExperimentConfig, checkpoint.config))
        model.load_state_dict(checkpoint.model)
        assert same_weights(model.state_dict(), saved.model)


def test_anything_else_is_refused_with_what_it_is(tmp_path):
    bare = tmp_path / "model.pt"
    torch.save({"policy.weight": torch.zeros(2)}, bare)  # a bare state dict (what `train --local` once wrote)
    with pytest.raises(CheckpointError, match="not a ctxnav checkpoint.*bare state dict"):
        read_checkpoint(bare)
    old = tmp_path / "checkpoint-0000000001.pt"  # the learner's dict before there was a format field
    torch.save({"model": {}, "optimizer": {}, "version": 1, "frames": 0, "updates": 0, "config": {}}, old)
    with pytest.raises(CheckpointError, match="not a ctxnav checkpoint"):
        read_checkpoint(old)
    newer = tmp_path / "newer.pt"
    write_checkpoint(newer, Checkpoint({}, {}, 1, 0))
    state = torch.load(newer, weights_only=True)
    torch.save({**state, "format_version": FORMAT_VERSION + 1}, newer)
    with pytest.raises(CheckpointError, match=f"format version {FORMAT_VERSION + 1}; this ctxnav reads"):
        read_checkpoint(newer)
    (tmp_path / "junk.pt").write_bytes(b"\x00" * 100)
    with pytest.raises(CheckpointError, match="does not load"):
        read_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        find_checkpoint(tmp_path / "missing.pt")
    assert CheckpointDir(tmp_path).latest() is None  # the old-format file is skipped, and reported
    with pytest.raises(CheckpointError, match="no readable checkpoint"):
        find_checkpoint(tmp_path)


def test_a_folder_keeps_the_newest_and_writes_atomically(tmp_path):
    folder = CheckpointDir(tmp_path, keep=2)
    for version in (3, 7, 5, 9):
        folder.save(Checkpoint({}, {"w": torch.full((2,), float(version))}, version, 10 * version))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint-0000000007.pt", "checkpoint-0000000009.pt"]
    assert folder.latest()[0].version == 9


@pytest.fixture
def small_disk(tmp_path):
    """A 1.6 MB tmpfs: room for one checkpoint of the small run's model (1.1 MB) but not for a second
    beside it. Needs root (mount); elsewhere skipped, except under CI, which must run it."""
    folder = tmp_path / "disk"
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1600k", "tmpfs", str(folder)], capture_output=True)
    if mounted.returncode != 0:
        reason = f"cannot mount a tmpfs ({mounted.stderr.decode().strip() or 'not root?'})"
        if os.environ.get("CI"):
            pytest.fail(f"{reason}: CI must run this test")
        pytest.skip(reason)
    yield folder
    subprocess.run(["umount", str(folder)], check=True)


def test_a_checkpoint_on_a_full_or_read_only_disk_fails_loudly_and_training_goes_on(small_disk, caplog):
    service = LearnerService(SMALL_RUN, LearnerServiceConfig(checkpoint_dir=str(small_disk)))
    failed = lambda: service.metrics.registry.get_sample_value("ctxnav_checkpoints_total", {"result": "failed"})  # noqa: E731
    service.checkpoint()
    first = sorted(small_disk.glob("checkpoint-*.pt"))
    assert len(first) == 1 and not failed()
    good = first[0].read_bytes()

    service.learner.version += 1  # a newer checkpoint, which does not fit beside the first
    service.checkpoint()
    assert failed() == 1 and "FAILED" in caplog.text and "No space left" in caplog.text
    assert sorted(small_disk.glob("*")) == first and first[0].read_bytes() == good  # intact, no half file left
    assert read_checkpoint(first[0]).version == 0

    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    service.checkpoint()
    service.learner.version = 2_000  # past the lease: writing the next one fails as well, and is counted
    service._encode_weights()
    assert failed() == 3 and "Read-only file system" in caplog.text
    assert first[0].read_bytes() == good and service.checkpoints.latest(resumable=True)[0].version == 0


def test_a_resumed_learner_numbers_its_weights_above_every_version_leased_before(tmp_path):
    """A kill -9 loses the updates since the last checkpoint, but not the versions' order: actors that
    saw versions past the checkpoint get higher ones from the resumed learner, never lower."""
    config = LearnerServiceConfig(checkpoint_dir=str(tmp_path))
    first = LearnerService(SMALL_RUN, config)
    first._encode_weights()  # version 0 goes out under a lease of the next block
    first.checkpoint()
    first.learner.version = 700  # broadcast, never checkpointed: then kill -9
    first._encode_weights()
    resumed = LearnerService(SMALL_RUN, config)
    assert resumed.learner.updates == first.learner.updates == 0
    assert resumed.learner.version > 700 and resumed.metrics.resumed_updates._value.get() == 0
    # its /metrics is up before its first broadcast: a scrape then reads the resumed version, not 0
    shown = resumed.metrics.registry.get_sample_value("ctxnav_weights_version", {"service": "learner"})
    assert shown == resumed.learner.version
