"""`forcerft train-prior --init-from` (issue 10): the prior starts from a plain SmolVLA
checkpoint. Every SmolVLA weight loads, the force modules start fresh with the gate closed, so the
new force prior decodes bit for bit like the source; SFT then runs as R7; bad sources are one
line, exit code 2 and nothing written."""

import json
import shutil
from functools import partial

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from safetensors.torch import load_file
from test_cli import error_line

import forcerft_drake.prior.sft as sft
from forcerft_drake.cli import main
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.demo_data import IMAGE_KEYS, STATE_KEY, WRENCH_KEY, PriorStats
from forcerft_drake.prior.factory import load_policy, make_policy, make_prior_config, save_policy
from forcerft_drake.prior.init_from import FORCE_PREFIX, init_from_smolvla
from forcerft_drake.prior.processor_force_smolvla import prepare_batch

VLM_PREFIX = "model.vlm_with_expert.vlm."
EXPERT_PREFIX = "model.vlm_with_expert.lm_expert."
# smolvla_base-like feature names and sizes: three cameras, 6-D state and action.
BASE_CAMERAS = ("observation.image", "observation.image2", "observation.image3")


def _perturbed(policy, seed):
    """Move every weight off its initialization, so equality with the source is not equality
    with a fresh model (norm weights start at 1, biases at 0)."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for param in policy.parameters():
            param.add_(0.05 * torch.randn(param.shape, generator=generator).to(param.dtype))
    return policy


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """Plain SmolVLA checkpoints on the tiny backbone, in lerobot's layout:
    ``full`` trains everything (this project's setting for a random backbone), ``expert_only``
    has lerobot's settings for a pretrained SmolVLA (frozen VLM), ``base_like`` has smolvla_base's
    feature set (three cameras, 6-D state and action, padded to 32)."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("smolvla")
    configs = {
        "full": make_prior_config(use_force=False),
        "expert_only": make_prior_config(use_force=False, train_expert_only=True,
                                         freeze_vision_encoder=True),
        "base_like": make_prior_config(use_force=False),
    }
    base = configs["base_like"]
    base.input_features = {key: PolicyFeature(FeatureType.VISUAL, (3, 128, 128))
                           for key in BASE_CAMERAS}
    base.input_features[STATE_KEY] = PolicyFeature(FeatureType.STATE, (6,))
    base.output_features = {"action": PolicyFeature(FeatureType.ACTION, (6,))}
    policies = {}
    for seed, (name, config) in enumerate(configs.items()):
        torch.manual_seed(100 + seed)
        policies[name] = _perturbed(make_policy(config), seed).eval()
        save_policy(policies[name], root / name)
    return root, policies


def _observation(size=2, seed=7):
    generator = torch.Generator().manual_seed(seed)
    raw = {key: torch.rand(size, 3, 128, 128, generator=generator) for key in IMAGE_KEYS}
    raw[STATE_KEY] = torch.randn(size, 7, generator=generator)
    raw[WRENCH_KEY] = torch.randn(size, 6, generator=generator)
    raw["task"] = "insert the plug into the socket"
    noise = torch.randn(size, 50, 32, generator=generator)
    return raw, noise


def _chunk(policy, raw, noise):
    return policy.predict_action_chunk(prepare_batch(policy, raw), noise=noise.clone())


def test_force_prior_from_smolvla_loads_every_weight_and_decodes_like_it(sources):
    root, _ = sources
    source = load_policy(root / "full")
    torch.manual_seed(0)
    policy = init_from_smolvla(str(root / "full"), use_force=True, log=lambda _: None)
    assert policy.config.type == "force_smolvla" and policy.training
    own, theirs = policy.state_dict(), source.state_dict()
    assert set(theirs) < set(own)
    assert all(torch.equal(own[key], theirs[key]) for key in theirs)
    fresh = set(own) - set(theirs)
    assert fresh and all(key.startswith(FORCE_PREFIX) for key in fresh)
    # Fresh = exactly what a new force prior of the same seed has: nothing came from the source.
    torch.manual_seed(0)
    new = make_policy(make_prior_config(use_force=True)).state_dict()
    assert all(torch.equal(own[key], new[key]) for key in fresh)
    alpha = policy.model.force_cross_attention.alpha
    assert alpha.item() == 0.0 and alpha.requires_grad  # closed, and it trains
    assert all(param.requires_grad for name, param in policy.named_parameters()
               if name.startswith(FORCE_PREFIX))

    raw, noise = _observation()
    expected = _chunk(source, raw, noise)
    assert torch.equal(_chunk(policy, raw, noise), expected)
    with torch.no_grad():
        alpha.fill_(0.5)  # an open gate changes the chunk: the comparison can fail
    assert not torch.allclose(_chunk(policy, raw, noise), expected)

    sft_prior = init_from_smolvla(str(root / "full"), use_force=False, log=lambda _: None)
    assert sft_prior.config.type == "smolvla"
    assert sft_prior.state_dict().keys() == theirs.keys()
    assert torch.equal(_chunk(sft_prior, raw, noise), expected)


@pytest.mark.parametrize("use_force", [True, False])
def test_other_features_load_through_the_padding(sources, use_force):
    """smolvla_base-like source: 6-D state and action padded to 32, three cameras. Every SmolVLA
    weight still loads, and with the seventh state coordinate at 0 (the source's padding) the
    first six action coordinates are the source's, exactly."""
    root, policies = sources
    source = policies["base_like"]
    policy = init_from_smolvla(str(root / "base_like"), use_force=use_force,
                               log=lambda _: None).eval()
    theirs = source.state_dict()
    own = policy.state_dict()
    assert all(torch.equal(own[key], theirs[key]) for key in theirs)
    assert policy.config.input_features[STATE_KEY].shape == (7,)
    assert policy.config.action_feature.shape == (7,)
    assert set(policy.config.image_features) == set(IMAGE_KEYS)

    raw, noise = _observation()
    raw[STATE_KEY][:, 6] = 0.0
    theirs_raw = {"task": raw["task"], STATE_KEY: raw[STATE_KEY][:, :6],
                  BASE_CAMERAS[0]: raw[IMAGE_KEYS[0]], BASE_CAMERAS[1]: raw[IMAGE_KEYS[1]],
                  BASE_CAMERAS[2]: raw[IMAGE_KEYS[0]]}
    batch = prepare_batch(source, theirs_raw)
    del batch[BASE_CAMERAS[2]]  # two cameras, as ours (a camera has no weights of its own)
    expected = source.predict_action_chunk(batch, noise=noise.clone())
    chunk = _chunk(policy, raw, noise)
    assert expected.shape == (2, 50, 6) and chunk.shape == (2, 50, 7)
    assert torch.equal(chunk[..., :6], expected)


def _train(plug_demos, out, source, *extra):
    return main(["train-prior", "--dataset", str(plug_demos), "--out", str(out), "--init-from",
                 str(source), "--steps", "2", "--quiet", *extra])


def test_cli_trains_from_a_smolvla_and_resume_continues_its_run(sources, plug_demos, tmp_path,
                                                                 monkeypatch, capsys):
    """Two R7 updates from an expert-only SmolVLA: the frozen VLM stays the source's, the action
    expert and the force modules train. An interrupted run resumes from its checkpoint (the
    source is not read again) to the weights of an uninterrupted one; --resume with another
    --init-from is refused."""
    root, _ = sources
    source = tmp_path / "smolvla"
    shutil.copytree(root / "expert_only", source)
    monkeypatch.setattr(sft, "SFTConfig", partial(sft.SFTConfig, checkpoint_every=1))

    straight = tmp_path / "straight"
    assert _train(plug_demos, straight, source) == 0
    assert f"initialized the force prior from {source}" in capsys.readouterr().err
    before = load_file(str(source / "model.safetensors"))
    after = load_file(str(straight / "model.safetensors"))
    vlm = [key for key in before if key.startswith(VLM_PREFIX)]
    expert = [key for key in before if key.startswith(EXPERT_PREFIX)]
    force = [key for key in after if key.startswith(FORCE_PREFIX)]
    assert vlm and expert and force
    assert all(torch.equal(after[key], before[key]) for key in vlm)  # frozen (source's setting)
    assert not all(torch.equal(after[key], before[key]) for key in expert)
    torch.manual_seed(0)  # the seed train_prior builds the prior with
    fresh = init_from_smolvla(str(source), log=lambda _: None).state_dict()
    assert not all(torch.equal(after[key], fresh[key]) for key in force)
    training = json.loads((straight / "forcerft_prior.json").read_text())["training"]
    assert training["config"]["init_from"] == str(source)
    assert PriorStats.load(straight).task == "plug_insertion"
    assert load_policy(straight).config.type == "force_smolvla"

    calls = {"n": 0}
    real = sft.DemoChunks.batch

    def crash_on_second(self, indices, stats):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # killed in update 2, after the checkpoint of update 1
        return real(self, indices, stats)

    resumed = tmp_path / "resumed"
    monkeypatch.setattr(sft.DemoChunks, "batch", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        _train(plug_demos, resumed, source)
    monkeypatch.setattr(sft.DemoChunks, "batch", real)
    capsys.readouterr()
    listing = sorted(str(p.relative_to(resumed)) for p in resumed.rglob("*"))
    assert "training/latest" in listing and "model.safetensors" not in listing

    err = error_line(capsys, ["train-prior", "--dataset", str(plug_demos), "--out",
                              str(resumed), "--steps", "2", "--resume", "--quiet"])
    assert "started from --init-from" in err and "a fresh prior (no --init-from)" in err
    other = tmp_path / "other"
    shutil.copytree(source, other)
    err = error_line(capsys, ["train-prior", "--dataset", str(plug_demos), "--out", str(resumed),
                              "--init-from", str(other), "--steps", "2", "--resume", "--quiet"])
    assert f"started from --init-from {source}" in err
    assert sorted(str(p.relative_to(resumed)) for p in resumed.rglob("*")) == listing

    shutil.rmtree(source)  # resume wins: the checkpoint holds the weights
    assert _train(plug_demos, resumed, source, "--resume") == 0
    final = load_file(str(resumed / "model.safetensors"))
    assert final.keys() == after.keys()
    assert all(torch.equal(final[key], after[key]) for key in after)


def _edit_config(directory, **changes):
    config = json.loads((directory / "config.json").read_text())
    config.update(changes)
    (directory / "config.json").write_text(json.dumps(config))


@pytest.fixture(scope="module")
def bad_sources(sources, tmp_path_factory):
    root, _ = sources
    bad = tmp_path_factory.mktemp("bad")
    (bad / "empty").mkdir()
    shutil.copytree(root / "full", bad / "no_weights")
    (bad / "no_weights" / "model.safetensors").unlink()
    (bad / "a_file").write_text("not a checkpoint\n")
    save_policy(make_policy(make_prior_config(use_force=True)), bad / "force")
    (bad / "transformers").mkdir()
    (bad / "transformers" / "config.json").write_text(json.dumps({"model_type": "llama"}))
    shutil.copyfile(root / "full" / "model.safetensors",
                    bad / "transformers" / "model.safetensors")
    shutil.copytree(root / "full", bad / "act")
    _edit_config(bad / "act", type="act")
    shutil.copytree(root / "full", bad / "shapes")
    _edit_config(bad / "shapes", max_state_dim=16)
    shutil.copytree(root / "full", bad / "small_pad")
    _edit_config(bad / "small_pad", max_action_dim=6)
    shutil.copytree(root / "full", bad / "broken_json")
    (bad / "broken_json" / "config.json").write_text("{\"type\": \"smolvla\",")
    shutil.copytree(root / "full", bad / "truncated")
    data = (bad / "truncated" / "model.safetensors").read_bytes()
    (bad / "truncated" / "model.safetensors").write_bytes(data[: len(data) // 2])
    shutil.copytree(root / "full", bad / "extra_tensor")
    weights = load_file(str(bad / "extra_tensor" / "model.safetensors"))
    weights["model.extra_head.weight"] = torch.zeros(3)
    from safetensors.torch import save_file

    save_file(weights, str(bad / "extra_tensor" / "model.safetensors"))
    shutil.copytree(root / "full", bad / "hub_backbone")
    _edit_config(bad / "hub_backbone", vlm_model_name="forcerft-tests/no-such-smolvlm",
                 load_vlm_weights=True)
    return bad


@pytest.mark.parametrize("name, message", [
    ("missing", "no such directory"),
    ("a_file", "not a directory"),
    ("empty", "no config.json"),
    ("no_weights", "no model.safetensors"),
    ("force", "a force_smolvla checkpoint"),
    ("transformers", "not a lerobot policy config"),
    ("act", "policy type 'act', not 'smolvla'"),
    ("broken_json", "config.json: unreadable"),
    ("shapes", "do not fit the SmolVLA built from its config, e.g. model.state_proj.weight"),
    ("small_pad", "max_action_dim = 6 is smaller than this project's 7-D vectors"),
    ("truncated", "model.safetensors: unreadable"),
    ("extra_tensor", "1 unexpected tensor(s), e.g. model.extra_head.weight"),
    ("hub", "could not be downloaded from the Hugging Face hub"),
    ("hub_backbone", "cannot load backbone 'forcerft-tests/no-such-smolvlm'"),
])
def test_bad_source_is_one_line_and_writes_nothing(bad_sources, plug_demos, tmp_path,
                                                   monkeypatch, capsys, name, message):
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)  # never download
    spec = "forcerft-tests/no-such-smolvla" if name == "hub" else str(bad_sources / name)
    out = tmp_path / "out"
    err = error_line(capsys, ["train-prior", "--dataset", str(plug_demos), "--out", str(out),
                              "--init-from", spec, "--steps", "2", "--quiet"])
    assert err.startswith("forcerft: error: ") and message in err, err
    assert not out.exists()


def test_resume_with_init_from_needs_a_checkpoint(sources, plug_demos, tmp_path):
    root, _ = sources
    config = sft.SFTConfig(steps=2, init_from=str(root / "full"))
    with pytest.raises(ForceRFTError, match="nothing to resume"):
        sft.train_prior(plug_demos, tmp_path / "none", config, resume=True, progress=False)
    assert not (tmp_path / "none").exists()


def test_old_normalization_tensors_are_ignored(sources, tmp_path):
    """Checkpoints from before lerobot 0.4 hold their dataset statistics as tensors; the prior
    uses the demonstrations' own (R2, R3), so those tensors are skipped, all others load."""
    from safetensors.torch import save_file

    root, policies = sources
    old = tmp_path / "old"
    shutil.copytree(root / "full", old)
    weights = load_file(str(old / "model.safetensors"))
    weights["normalize_inputs.buffer_observation_state.mean"] = torch.ones(7)
    weights["unnormalize_outputs.buffer_action.std"] = torch.ones(7)
    save_file(weights, str(old / "model.safetensors"))
    policy = init_from_smolvla(str(old), use_force=False, log=lambda _: None)
    theirs = policies["full"].state_dict()
    assert policy.state_dict().keys() == theirs.keys()
    assert all(torch.equal(policy.state_dict()[key], theirs[key]) for key in theirs)
