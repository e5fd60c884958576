"""Backbone pretraining (issue 10): the objective reads P_i through SmolVLA's own prefix path,
an interrupted run resumes bit for bit, the exported SmolVLM checkpoint is what a fresh prior
starts from, and bad input is refused with one line."""

import json

import numpy as np
import pytest
import torch

from forcerft_drake import cli
from forcerft_drake.prior import pretrain
from forcerft_drake.prior.corpus import TARGET_SIZE, render_corpus
from forcerft_drake.prior.factory import make_policy, make_prior_config
from forcerft_drake.prior.pretrain import (
    BackboneProbe,
    CorpusArrays,
    PretrainConfig,
    masked_loss,
    pretrain_backbone,
)

torch.set_num_threads(1)
# The tiny backbone's geometry (64 px input: the 128 px renders are resized, as SmolVLA does).
TINY = dict(image_size=64, patch_size=8, scale_factor=2, vision_width=32, vision_layers=1,
            text_width=32, text_layers=2, text_heads=2, text_kv_heads=1, text_ffn=64)
CONFIG = PretrainConfig(updates=4, batch_size=3, checkpoint_every=2, eval_every=2,
                        eval_samples=4, warmup=2)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return render_corpus(tmp_path_factory.mktemp("corpus"), 4, shard_size=2, progress=False)


def _weights(directory):
    from safetensors.torch import load_file

    return load_file(str(directory / "model.safetensors"))


def test_masked_loss_ignores_entries_that_do_not_apply():
    prediction, target = torch.zeros(2, 3), torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    mask = torch.tensor([[True, False, False], [False, False, True]])
    beta = pretrain.HUBER_BETA  # smooth L1: |error| - beta / 2 beyond beta
    assert masked_loss(prediction, target, mask) == pytest.approx((1 + 6 - beta) / 2)


def test_the_readout_sees_the_images_through_smolvla_s_prefix(corpus, tmp_path):
    """P_i is what SmolVLA's embed_prefix + VLM layers give; the readout changes with the
    image, so the objective can shape the vision encoder."""
    from forcerft_drake.prior.backbone import build_tiny_backbone

    build_tiny_backbone(tmp_path / "b", **TINY)
    probe = BackboneProbe(str(tmp_path / "b"), TARGET_SIZE).eval()
    data = CorpusArrays(corpus, "train")
    images, tasks, _, _ = data.batch([0, 1])
    features, pad = probe.prefix(images, tasks)
    assert features.shape[:2] == pad.shape and features.shape[2] == 32
    # 2 images x (64 px / 8 px patches / shuffle 2)² = 16 tokens, 16 language, 1 state
    assert features.shape[1] == 2 * 16 + 16 + 1
    out, logits, offsets, yaw = probe(images, tasks)
    assert yaw is None  # the dense yaw head only with PretrainConfig.yaw_weight > 0
    assert logits.shape == (2, 4, 16) and offsets.shape == (2, 4, 16, 2)
    flipped = {k: v.flip(-1) for k, v in images.items()}
    assert not torch.allclose(out, probe(flipped, tasks)[0])
    trainable = {n for n, p in probe.named_parameters() if p.requires_grad}
    assert any("vision_model" in n for n in trainable)
    assert any("text_model.norm" in n for n in trainable)  # lerobot would freeze it
    assert not any("lm_expert" in n for n in trainable)


def test_keypoint_token_and_offset_round_trip(tmp_path):
    """A keypoint's token and in-token offset decode back to its pixel, so the dense loss's
    target and the evaluation's read-out agree."""
    from forcerft_drake.prior.backbone import build_tiny_backbone

    build_tiny_backbone(tmp_path / "b", **TINY)
    probe = BackboneProbe(str(tmp_path / "b"), TARGET_SIZE)
    uv = torch.tensor([[[0.0, 0.0], [127.0, 127.0], [63.2, 17.9], [100.5, 3.0]]])
    token, offset = probe.token_of(uv)
    assert token.tolist() == [[0, 15, 1, 3]]  # 32 px tokens on a 4 x 4 grid
    logits = torch.nn.functional.one_hot(token, 16).float()
    offsets = torch.zeros(1, 4, 16, 2)
    offsets[0, torch.arange(4), token[0]] = offset[0]
    torch.testing.assert_close(probe.keypoint_pixels(logits, offsets), uv)
    loss = pretrain.keypoint_loss(probe, logits * 50, offsets, uv, torch.ones(1, 4))
    assert loss < 1e-3
    assert pretrain.keypoint_loss(probe, logits * 50, offsets, uv + 20, torch.ones(1, 4)) > 1


def _killed_after_first_checkpoint(corpus, out, monkeypatch):
    """Run until the first checkpoint is written, then die there (a kill -9 stand-in)."""
    saved = pretrain._save_checkpoint

    def save_then_die(*args, **kwargs):
        saved(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(pretrain, "_save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        pretrain_backbone(corpus, out, CONFIG, geometry=TINY, progress=False)
    monkeypatch.setattr(pretrain, "_save_checkpoint", saved)


def test_interrupted_pretraining_resumes_to_the_same_backbone(corpus, tmp_path, monkeypatch):
    whole = pretrain_backbone(corpus, tmp_path / "whole", CONFIG, geometry=TINY,
                              progress=False, log=lambda m: None)
    _killed_after_first_checkpoint(corpus, tmp_path / "cut", monkeypatch)
    assert not (tmp_path / "cut" / "model.safetensors").exists()
    resumed = pretrain_backbone(corpus, tmp_path / "cut", CONFIG, geometry=TINY,
                                resume=True, progress=False, log=lambda m: None)
    a, b = _weights(tmp_path / "whole"), _weights(tmp_path / "cut")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert resumed["held_out"] == whole["held_out"]
    assert not (tmp_path / "cut" / "training").exists()
    report = json.loads((tmp_path / "whole" / "pretrain.json").read_text())
    assert report["held_out"]["median_abs_error"]["fixture_in_tcp"]
    assert set(report["held_out"]["fixture_lateral_mm_far"]) <= {"plug_insertion",
                                                                 "ring_on_peg", "wiping"}
    # The exported directory is a backbone: a fresh prior starts from exactly its weights,
    # in float32.
    policy = make_policy(make_prior_config(use_force=True, backbone=str(tmp_path / "whole")))
    vlm = policy.model.vlm_with_expert.vlm.state_dict()
    assert all(torch.equal(vlm[k], a[k]) for k in a)
    assert all(v.dtype == torch.float32 for v in a.values())


def test_resume_refuses_another_configuration(corpus, tmp_path, monkeypatch):
    _killed_after_first_checkpoint(corpus, tmp_path / "run", monkeypatch)
    other = PretrainConfig(**{**CONFIG.__dict__, "peak_lr": 1e-3})
    with pytest.raises(Exception, match="different configuration"):
        pretrain_backbone(corpus, tmp_path / "run", other, geometry=TINY, resume=True,
                          progress=False)



def test_a_checkpoint_from_before_a_config_field_still_resumes(corpus, tmp_path, monkeypatch):
    """A run written before yaw_weight existed trained without the dense yaw loss; its
    checkpoint lacks the field, and resuming it with the default config goes on."""
    _killed_after_first_checkpoint(corpus, tmp_path / "run", monkeypatch)
    (state_file,) = (tmp_path / "run").rglob(pretrain.STATE_FILE)
    state = torch.load(state_file, weights_only=False)
    del state["settings"]["config"]["yaw_weight"]
    torch.save(state, state_file)
    yaw = PretrainConfig(**{**CONFIG.__dict__, "yaw_weight": 1.0})
    with pytest.raises(Exception, match="different configuration"):  # it had no yaw loss
        pretrain_backbone(corpus, tmp_path / "run", yaw, geometry=TINY, resume=True,
                          progress=False)
    report = pretrain_backbone(corpus, tmp_path / "run", CONFIG, geometry=TINY, resume=True,
                               progress=False, log=lambda m: None)
    assert report["held_out"]

def test_bad_input_is_one_line_and_writes_nothing(corpus, tmp_path, capsys):
    cases = [
        ["--corpus", str(tmp_path / "missing"), "--out", str(tmp_path / "o1")],
        ["--corpus", str(corpus), "--out", str(tmp_path / "o2"), "--resume"],
        ["--corpus", str(corpus), "--out", str(tmp_path / "o3"), "--updates", "0"],
    ]
    for args in cases:
        assert cli.main(["pretrain-backbone", *args]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("forcerft: error:") and "\n" not in err
    assert not any((tmp_path / name).exists() for name in ("o1", "o2", "o3"))
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("mine")
    assert cli.main(["pretrain-backbone", "--corpus", str(corpus), "--out", str(busy)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert sorted(p.name for p in busy.iterdir()) == ["keep.txt"]


def test_standardizer_uses_only_entries_that_apply(corpus):
    data = CorpusArrays(corpus, "train")
    mean, std = data.standardizer()
    lo, hi = data.layout["ink"]
    wiping = data.mask[:, lo]
    np.testing.assert_allclose(mean[lo:hi], data.targets[wiping, lo:hi].mean(0), atol=1e-6)
    assert np.all(std > 0)


def test_cli_defaults_are_the_config_s():
    from forcerft_drake.cli import PRETRAIN_DEFAULTS

    config = PretrainConfig()
    assert PRETRAIN_DEFAULTS == {k: getattr(config, k) for k in PRETRAIN_DEFAULTS}


def test_near_fraction_fills_the_batch_with_scenes_near_a_fixture(corpus):
    """near_fraction draws that share of a batch from the near-fixture scenes; 0 is the
    uniform sampler the shipped backbone was trained with (the same draws)."""
    data = CorpusArrays(corpus, "train")
    lo, hi = data.layout["fixture_in_tcp"]
    near = pretrain.is_near(data.targets[:, lo:hi]) & data.mask[:, lo:hi].all(1)
    assert set(data.near) == set(np.flatnonzero(near)) and 0 < len(data.near) < data.size
    picked = data.sample(np.random.default_rng(3), 1000, 0.5)
    assert near[picked].mean() >= 0.5
    uniform = data.sample(np.random.default_rng(3), 40, 0.0)
    assert np.array_equal(uniform, np.random.default_rng(3).integers(0, data.size, 40))


def test_init_from_continues_a_backbone_s_weights(corpus, tmp_path):
    """--init-from starts from a finished backbone's weights (not fresh ones) and keeps its
    geometry; a directory that is not a backbone is refused before anything is written."""
    first = tmp_path / "first"
    pretrain_backbone(corpus, first, CONFIG, geometry=TINY, progress=False, log=lambda m: None)
    one = PretrainConfig(**{**CONFIG.__dict__, "updates": 1, "peak_lr": 1e-12, "warmup": 0})
    second = pretrain_backbone(corpus, tmp_path / "second", one, init_from=first,
                               progress=False, log=lambda m: None)
    assert second["geometry"] == TINY and second["init_from"] == str(first)
    a, b = _weights(first), _weights(tmp_path / "second")
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)  # a 1e-12 step from there
    fresh = pretrain_backbone(corpus, tmp_path / "fresh", one, geometry=TINY, progress=False,
                              log=lambda m: None)
    assert fresh["init_from"] is None
    assert not all(torch.allclose(a[k], v, atol=1e-6)
                   for k, v in _weights(tmp_path / "fresh").items())
    with pytest.raises(Exception, match="not a pretrained backbone"):
        pretrain_backbone(corpus, tmp_path / "bad", one, init_from=tmp_path / "missing",
                          progress=False)
    assert not (tmp_path / "bad").exists()


def _sin_cos(angles):
    return np.stack([np.sin(angles), np.cos(angles)], 1)


def test_yaw_error_is_taken_modulo_the_fixture_s_symmetry():
    """The square socket at +44 deg and -44 deg of relative yaw is 2 deg apart, not 88; a
    fixture without yaw symmetry (k = 1 stands for it here) keeps the full turn."""
    k = np.array([4, 4, 2, 1])
    truth = np.deg2rad([-44.0, 10.0, 89.0, 179.0])
    predicted = np.deg2rad([44.0, 13.0, -89.0, -179.0])
    error = pretrain.yaw_error_deg(_sin_cos(k * predicted), _sin_cos(k * truth), k)
    np.testing.assert_allclose(error, [2.0, 3.0, 2.0, 2.0], atol=1e-9)


def test_the_dense_yaw_loss_reads_the_fixture_s_wrist_token_only(tmp_path):
    """yaw_loss scores the (sin, cos) at the token the fixture falls in in the wrist image,
    and only for samples where it is in view and the fixture has a yaw."""
    from forcerft_drake.prior.backbone import build_tiny_backbone
    from forcerft_drake.prior.corpus import KEYPOINTS, TARGETS

    assert KEYPOINTS[pretrain.FIXTURE_AT_WRIST] == ("fixture", "wrist")
    build_tiny_backbone(tmp_path / "b", **TINY)
    probe = BackboneProbe(str(tmp_path / "b"), TARGET_SIZE, dense_yaw=True)
    n = probe.grid ** 2
    uv = torch.zeros(3, 4, 2)
    uv[:, pretrain.FIXTURE_AT_WRIST] = torch.tensor([[40.0, 70.0], [5.0, 5.0], [100.0, 20.0]])
    token, _ = probe.token_of(uv[:, pretrain.FIXTURE_AT_WRIST])
    cols = TARGETS["fixture_yaw"]
    target = torch.zeros(3, TARGET_SIZE)
    target[:, cols] = torch.tensor([[0.6, 0.8], [-1.0, 0.0], [0.0, 1.0]])
    yaw = torch.full((3, n, 2), 5.0)  # wrong everywhere else
    yaw[torch.arange(3), token] = target[:, cols]
    visible = torch.ones(3, 4, dtype=torch.bool)
    mask = torch.ones(3, TARGET_SIZE, dtype=torch.bool)
    assert pretrain.yaw_loss(probe, yaw, uv, visible, target, mask, cols) == 0.0
    yaw[0, token[0]] = torch.tensor([0.6, 0.5])  # 0.3 off in cos on the first sample
    assert pretrain.yaw_loss(probe, yaw, uv, visible, target, mask, cols) == \
        pytest.approx(0.3 / 3)
    visible[0, pretrain.FIXTURE_AT_WRIST] = False  # out of view: not scored
    assert pretrain.yaw_loss(probe, yaw, uv, visible, target, mask, cols) == 0.0
    visible[0, pretrain.FIXTURE_AT_WRIST] = True
    mask[0, cols] = False  # a ring: no yaw
    assert pretrain.yaw_loss(probe, yaw, uv, visible, target, mask, cols) == 0.0


def test_pretraining_with_the_dense_yaw_loss_reports_the_yaw_in_degrees(corpus, tmp_path):
    config = PretrainConfig(**{**CONFIG.__dict__, "yaw_weight": 1.0})
    summary = pretrain_backbone(corpus, tmp_path / "yaw", config, geometry=TINY,
                                progress=False, log=lambda m: None)
    held_out = summary["held_out"]
    for source in ("global", "dense"):
        assert set(held_out[f"fixture_yaw_deg_{source}_all"]) <= {"plug_insertion", "wiping"}
        assert held_out[f"fixture_yaw_deg_{source}_all"]
    assert summary["config"]["yaw_weight"] == 1.0
    # The readout (with its yaw head) is discarded: the backbone is the same kind of file.
    assert _weights(tmp_path / "yaw").keys() == _weights(
        _plain(corpus, tmp_path)).keys()


def _plain(corpus, tmp_path):
    pretrain_backbone(corpus, tmp_path / "plain", CONFIG, geometry=TINY, progress=False,
                      log=lambda m: None)
    return tmp_path / "plain"
