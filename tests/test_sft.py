"""SFT of the prior (R7): the learning-rate schedule, frozen statistics in the checkpoint,
and resumable, atomically written checkpoints."""

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

import forcerft_drake.prior.sft as sft
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.demo_data import (
    STATS_FILE,
    DemoChunks,
    PriorStats,
    first_correction_episode,
)
from forcerft_drake.prior.sft import SFTConfig, learning_rate, train_prior


def test_r7_learning_rate_schedule():
    """500 linear warm-up updates to 1e-4, cosine decay to 2.5e-6 at update 10,000."""
    c = SFTConfig()
    assert learning_rate(0, c) == pytest.approx(1e-4 / 500)
    assert learning_rate(499, c) == pytest.approx(1e-4)
    assert learning_rate(500, c) == pytest.approx(1e-4)
    assert learning_rate(10_000, c) == pytest.approx(2.5e-6)
    mid = learning_rate(5250, c)
    assert mid == pytest.approx(2.5e-6 + 0.5 * (1e-4 - 2.5e-6), rel=1e-6)
    rates = [learning_rate(s, c) for s in range(500, 10_000, 250)]
    assert all(a >= b for a, b in zip(rates, rates[1:], strict=False))


def _weights(path):
    return load_file(str(path / "model.safetensors"))


def test_the_finish_and_the_approach_are_chunk_starts_around_the_contacts():
    """train-prior --final-weight (a deviation from R7's uniform draw, docs/prior.md
    "Session 35"): the starts within T s before each episode's last frame pressing with
    f_z > 2 N, not the lift after it (chunks padded with the hover target), nor a press
    earlier in the episode; an episode that never touches finishes at its last frame."""
    chunks = DemoChunks.__new__(DemoChunks)
    fz = [0, 5, 5, 0, 0, 5, 5, 5, 0, 0, 0, 0,  # episode 0: two presses, then the lift
          0, 0, 0, 0]  # episode 1: no contact
    chunks.size = len(fz)
    chunks.wrenches = np.zeros((chunks.size, 6))
    chunks.wrenches[:, 2] = fz
    chunks.episode = np.array([0] * 12 + [1] * 4)
    chunks.timestamps = np.r_[np.arange(12), np.arange(4)] / 10.0
    chunks.episode_end = np.where(chunks.episode == 0, 11, 15)
    chunks.imitable = np.ones(chunks.size, dtype=bool)
    chunks.imitable[6] = False
    chunks.starts = np.flatnonzero(chunks.imitable)
    finishing = set(chunks.starts[chunks.finishing(0.25)].tolist())
    assert finishing == {5, 7, 13, 14, 15}  # 6 is no start; 8-11 come after the press
    p = sft.start_weights(chunks, SFTConfig(final_weight=5.0, final_seconds=0.25))
    assert p[chunks.finishing(0.25)] == pytest.approx(5 * p[~chunks.finishing(0.25)].max())
    # train-prior --approach-weight (docs/prior.md "Session 37"): the starts up to the
    # first press, that frame included; none in the episode that never touches.
    assert set(chunks.starts[chunks.approaching()].tolist()) == {0, 1}
    p = sft.start_weights(chunks, SFTConfig(approach_weight=3.0))
    assert p[chunks.approaching()] == pytest.approx(3 * p[~chunks.approaching()].max())
    assert sft.start_weights(chunks, SFTConfig()) is None  # R7's uniform draw


def test_the_corrections_are_the_starts_of_the_takeover_episodes(tmp_path):
    """train-prior --correction-weight (a deviation from R7's uniform draw, docs/prior.md
    "Session 44"): the starts of a collect-corrections dataset's episodes from its first
    takeover on, read from forcerft_corrections.json; a dataset without takeovers is refused."""
    chunks = DemoChunks.__new__(DemoChunks)
    chunks.episode = np.array([0] * 4 + [1] * 3 + [2] * 3)
    chunks.imitable = np.ones(len(chunks.episode), dtype=bool)
    chunks.imitable[8] = False
    chunks.starts = np.flatnonzero(chunks.imitable)
    (tmp_path / "forcerft_corrections.json").write_text('{"demo_episodes": 2}')
    first = first_correction_episode(tmp_path)
    assert first == 2 and first_correction_episode(tmp_path / "nothing") is None
    assert set(chunks.starts[chunks.correcting(first)].tolist()) == {7, 9}
    p = sft.start_weights(chunks, SFTConfig(correction_weight=4.0), first)
    assert p[chunks.correcting(first)] == pytest.approx([4 / 15] * 2)
    assert p.sum() == pytest.approx(1.0)
    with pytest.raises(ForceRFTError, match="no takeover episode"):
        sft.start_weights(chunks, SFTConfig(correction_weight=4.0), None)
    (tmp_path / "forcerft_corrections.json").write_text("{}")
    with pytest.raises(ForceRFTError, match="not a collect-corrections progress file"):
        first_correction_episode(tmp_path)


def test_r7_interrupted_training_resumes_to_the_same_weights(plug_demos, tmp_path,
                                                            monkeypatch):
    torch.set_num_threads(1)
    config = SFTConfig(use_force=True, steps=4, checkpoint_every=2, warmup_steps=2)
    straight = train_prior(plug_demos, tmp_path / "straight", config, progress=False)
    assert straight["updates_this_run"] == 4

    calls = {"n": 0}
    real = sft.DemoChunks.batch

    def crash_on_fourth(self, indices, stats):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt  # killed during update 4, after the checkpoint at 2
        return real(self, indices, stats)

    monkeypatch.setattr(sft.DemoChunks, "batch", crash_on_fourth)
    with pytest.raises(KeyboardInterrupt):
        train_prior(plug_demos, tmp_path / "resumed", config, progress=False)
    assert not (tmp_path / "resumed" / "model.safetensors").exists()
    monkeypatch.setattr(sft.DemoChunks, "batch", real)
    with pytest.raises(ForceRFTError, match="not empty"):
        train_prior(plug_demos, tmp_path / "resumed", config, progress=False)
    resumed = train_prior(plug_demos, tmp_path / "resumed", config, resume=True,
                          progress=False)
    assert resumed["updates_this_run"] == 2
    a, b = _weights(tmp_path / "straight"), _weights(tmp_path / "resumed")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    stats = PriorStats.load(tmp_path / "resumed")
    saved = json.loads((tmp_path / "resumed" / STATS_FILE).read_text())
    assert saved["use_force"] is True and stats.task == "plug_insertion"
    assert stats.instruction == "insert the plug into the socket"
    with pytest.raises(ForceRFTError, match="already holds a trained prior"):
        train_prior(plug_demos, tmp_path / "resumed", config, resume=True, progress=False)


def test_resume_needs_a_checkpoint(plug_demos, tmp_path):
    with pytest.raises(ForceRFTError, match="nothing to resume"):
        train_prior(plug_demos, tmp_path / "none", SFTConfig(steps=2), resume=True)


def test_gate_learning_rate_is_a_group_of_its_own(plug_demos, tmp_path):
    """The optional gate rate (a documented deviation from R7) moves alpha faster than R7's
    rate does, on the same data and seed; without a gate it is refused."""
    torch.set_num_threads(1)
    alphas = {}
    for name, gate_lr in (("r7", None), ("gate", 5e-2)):
        config = SFTConfig(use_force=True, steps=3, warmup_steps=1, gate_lr=gate_lr)
        train_prior(plug_demos, tmp_path / name, config, progress=False)
        alphas[name] = float(_weights(tmp_path / name)[sft.GATE_PARAMETER])
    assert abs(alphas["gate"]) > 10 * abs(alphas["r7"])
    with pytest.raises(ForceRFTError, match="needs the force prior"):
        train_prior(plug_demos, tmp_path / "sft", SFTConfig(use_force=False, steps=1,
                                                            gate_lr=1e-2), progress=False)


def test_train_prior_flags_default_to_the_sft_config():
    """The CLI's defaults are SFTConfig's (R7's recipe, the weights at 1), so a run of
    `forcerft train-prior` without flags and a config built in Python train alike."""
    from forcerft_drake.cli import build_parser

    args = build_parser().parse_args(["train-prior", "--dataset", "D", "--out", "O"])
    c = SFTConfig()
    for flag in ("steps", "seed", "recovery_weight", "recovery_seconds", "final_weight",
                 "final_seconds", "approach_weight", "correction_weight", "gate_lr", "init_from"):
        assert getattr(args, flag) == getattr(c, flag), flag
    assert args.freeze_vision == c.freeze_vision_encoder
