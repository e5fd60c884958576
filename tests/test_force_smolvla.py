"""The motion prior (R5-R8): force-conditioned SmolVLA against lerobot's plain SmolVLA."""

import json
import shutil

import pytest
import torch
from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.policies.smolvla import SmolVLAConfig, SmolVLAPolicy
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior import (
    ACTION_KEY,
    IMAGE_KEYS,
    STATE_KEY,
    TINY_BACKBONE,
    WRENCH_KEY,
    ForceSmolVLAConfig,
    ForceSmolVLAPolicy,
    load_policy,
    make_policy,
    make_prior_config,
    prepare_batch,
    save_policy,
)

torch.set_num_threads(1)
H, MAX_ACTION_DIM = 50, 32
TASK = "insert the plug into the socket"


def raw_batch(size=2, seed=0, train=True):
    g = torch.Generator().manual_seed(seed)
    batch = {key: torch.rand(size, 3, 128, 128, generator=g) for key in IMAGE_KEYS}
    batch[STATE_KEY] = torch.randn(size, 7, generator=g)
    batch[WRENCH_KEY] = torch.randn(size, 6, generator=g)
    batch["task"] = [TASK, "put the ring on the peg"][:size] + [TASK] * max(0, size - 2)
    if train:
        batch[ACTION_KEY] = torch.randn(size, H, 7, generator=g)
        pad = torch.zeros(size, H, dtype=torch.bool)
        pad[0, 35:] = True  # the episode of sample 0 ends inside the chunk
        batch["action_is_pad"] = pad
    return batch


def noise(size=2, seed=1):
    return torch.randn(size, H, MAX_ACTION_DIM, generator=torch.Generator().manual_seed(seed))


def set_gate(policy, value):
    with torch.no_grad():
        policy.model.force_cross_attention.alpha.fill_(value)


@pytest.fixture(scope="module")
def pair():
    """A plain SmolVLA and a force prior holding the same SmolVLA weights."""
    torch.manual_seed(0)
    plain = make_policy(make_prior_config(False))
    force = make_policy(make_prior_config(True))
    missing, unexpected = force.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("model.force_") for k in missing)
    return plain, force


@pytest.fixture
def gate_closed(pair):
    plain, force = pair
    set_gate(force, 0.0)
    yield plain, force
    set_gate(force, 0.0)


def test_r6_force_smolvla_is_registered_with_lerobot():
    """R6: policy type force_smolvla resolves through lerobot's own lookups."""
    assert get_policy_class("force_smolvla") is ForceSmolVLAPolicy
    assert PreTrainedConfig.get_choice_class("force_smolvla") is ForceSmolVLAConfig
    assert get_policy_class("smolvla") is SmolVLAPolicy


def test_r2_r8_configs_features_and_backbone_path():
    """R2/R3: the normalization map says what the saved pipelines do (state and action
    MEAN_STD, images IDENTITY: lerobot's SmolVLA default, which lerobot-train --resume hands
    back to them); R8: the baseline is plain SmolVLA without the wrench; the backbone is
    stored relative to the repository."""
    force, plain = make_prior_config(True), make_prior_config(False)
    assert type(plain) is SmolVLAConfig and type(force) is ForceSmolVLAConfig
    assert WRENCH_KEY not in plain.input_features
    wrench = force.input_features[WRENCH_KEY]
    assert wrench.type is FeatureType.STATE and tuple(wrench.shape) == (6,)
    for config in (force, plain):
        assert set(config.image_features) == set(IMAGE_KEYS)
        assert tuple(config.action_feature.shape) == (7,)
        assert dict(config.normalization_mapping) == {
            "VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD}
        assert config.vlm_model_name == TINY_BACKBONE
        assert config.num_vlm_layers == 4 and tuple(config.resize_imgs_with_padding) == (64, 64)
        assert not config.train_expert_only and not config.freeze_vision_encoder
        assert (config.chunk_size, config.n_action_steps, config.num_steps) == (50, 50, 10)
    assert force.force_gate_init == 0.0 and force.force_num_experts == 4
    assert force.force_top_k == 1


def test_r6_closed_gate_decodes_exactly_like_smolvla(gate_closed):
    """R6/R8: with tanh(alpha) = 0 the force prior's chunk equals plain SmolVLA's bit for bit,
    with given noise and with noise drawn from the same seed."""
    plain, force = gate_closed
    batch = raw_batch(train=False)
    expected = plain.predict_action_chunk(prepare_batch(plain, batch), noise=noise())
    actual = force.predict_action_chunk(prepare_batch(force, batch), noise=noise())
    assert actual.shape == (2, H, 7)
    assert torch.equal(actual, expected)
    torch.manual_seed(5)
    expected = plain.predict_action_chunk(prepare_batch(plain, batch))
    torch.manual_seed(5)
    assert torch.equal(force.predict_action_chunk(prepare_batch(force, batch)), expected)


def test_r6_r7_closed_gate_flow_loss_equals_smolvla_loss(gate_closed):
    """R6/R7: with the gate closed the flow-matching loss equals plain SmolVLA's, and the
    training loss is that plus L_route."""
    plain, force = gate_closed
    batch = raw_batch()
    time = torch.tensor([0.3, 0.8])
    for policy in gate_closed:
        policy.train()
    plain_loss, plain_info = plain.forward(prepare_batch(plain, batch), noise=noise(), time=time)
    loss, info = force.forward(prepare_batch(force, batch), noise=noise(), time=time)
    assert info["flow_loss"] == plain_info["loss"]
    assert loss.item() == pytest.approx(plain_loss.item() + info["route_loss"], rel=1e-6)
    torch.manual_seed(7)  # noise and time drawn inside, in upstream's order
    _, plain_info = plain.forward(prepare_batch(plain, batch))
    torch.manual_seed(7)
    _, info = force.forward(prepare_batch(force, batch))
    assert info["flow_loss"] == plain_info["loss"]
    for policy in gate_closed:
        policy.eval()


def test_r6_open_gate_chunk_depends_on_the_wrench(gate_closed):
    """R6: once alpha != 0 the decoded chunk and the training loss depend on w_i (and with
    alpha = 0 they do not)."""
    _, force = gate_closed
    batch = raw_batch(train=False)
    other = dict(batch, **{WRENCH_KEY: batch[WRENCH_KEY] + 2.0})
    closed = [force.predict_action_chunk(prepare_batch(force, b), noise=noise())
              for b in (batch, other)]
    assert torch.equal(closed[0], closed[1])
    set_gate(force, 0.5)
    opened = [force.predict_action_chunk(prepare_batch(force, b), noise=noise())
              for b in (batch, other)]
    assert (opened[0] - opened[1]).abs().max() > 1e-3
    assert (opened[0] - closed[0]).abs().max() > 1e-3
    train = raw_batch()
    losses = [force.forward(prepare_batch(force, dict(train, **{WRENCH_KEY: w})), noise=noise(),
                            time=torch.tensor([0.5, 0.5]))[1]["flow_loss"]
              for w in (train[WRENCH_KEY], train[WRENCH_KEY] + 2.0)]
    assert losses[0] != losses[1]
    force.eval()


def test_r6_fusion_runs_once_per_chunk_and_attends_every_euler_step(gate_closed):
    """R6/R7: Z_F is computed once per chunk (P_i, w_i fixed over the denoising) and the gated
    cross-attention enters each of the 10 Euler steps."""
    _, force = gate_closed
    calls = {"fusion": 0, "cross": 0}
    hooks = [force.model.force_fusion.register_forward_hook(
                 lambda *_: calls.__setitem__("fusion", calls["fusion"] + 1)),
             force.model.force_cross_attention.register_forward_hook(
                 lambda *_: calls.__setitem__("cross", calls["cross"] + 1))]
    try:
        force.predict_action_chunk(prepare_batch(force, raw_batch(train=False)))
    finally:
        for hook in hooks:
            hook.remove()
    assert calls == {"fusion": 1, "cross": force.config.num_steps}


def test_r6_padded_language_tokens_do_not_reach_the_chunk(gate_closed):
    """R6: attention to Z_F respects the prefix padding mask: the token ids at padded
    positions do not change the chunk, even with the gate open."""
    _, force = gate_closed
    set_gate(force, 0.5)
    prepared = prepare_batch(force, raw_batch(train=False))
    mask = prepared[OBS_LANGUAGE_ATTENTION_MASK]
    assert not mask.all()
    scrambled = dict(prepared)
    scrambled[OBS_LANGUAGE_TOKENS] = torch.where(mask, prepared[OBS_LANGUAGE_TOKENS], 42)
    a = force.predict_action_chunk(dict(prepared), noise=noise())
    b = force.predict_action_chunk(scrambled, noise=noise())
    torch.testing.assert_close(a, b, rtol=0, atol=1e-6)


@pytest.mark.parametrize("use_force", [False, True])
def test_r7_flow_loss_is_masked_mean_over_action_dims_and_valid_slots(pair, use_force):
    """R7: the flow-matching loss averages (v - (eps - A))² over the 7 action coordinates (not
    the padded max_action_dim) and over the slots that are not action_is_pad."""
    policy = pair[1] if use_force else pair[0]
    batch = raw_batch()
    captured = []
    hook = policy.model.action_out_proj.register_forward_hook(
        lambda module, args, output: captured.append(output))
    try:
        _, info = policy.forward(prepare_batch(policy, batch), noise=noise(),
                                 time=torch.tensor([0.25, 0.6]))
    finally:
        hook.remove()
        policy.eval()
    target = noise()[..., :7] - batch[ACTION_KEY]
    squared = (captured[0][..., :7] - target) ** 2
    valid = ~batch["action_is_pad"]
    manual = squared[valid].sum() / (valid.sum() * 7)
    flow = info["flow_loss"] if use_force else info["loss"]
    assert flow == pytest.approx(manual.item(), rel=1e-5)


def test_r7_route_loss_is_positive_for_force_and_absent_for_plain(pair):
    """R7: L_route (weighted load balancing + router z-loss) is in the force prior's loss and
    trains the router; plain SmolVLA has none."""
    plain, force = pair
    batch = raw_batch()
    force.zero_grad()
    loss, info = force.forward(prepare_batch(force, batch))
    config = force.config
    assert info["route_loss"] > 0
    assert info["route_loss"] == pytest.approx(
        config.route_balance_weight * info["route_balance_loss"]
        + config.route_z_weight * info["route_z_loss"], rel=1e-5)
    assert sum(info[f"expert_fraction_{e}"] for e in range(4)) == pytest.approx(1.0)
    loss.backward()
    router = force.model.force_fusion.moe.router.weight
    assert router.grad is not None and router.grad.abs().sum() > 0
    assert force.model.force_cross_attention.alpha.grad.abs() > 0  # the gate learns to open
    force.zero_grad()
    _, plain_info = plain.forward(prepare_batch(plain, batch))
    assert "route_loss" not in plain_info
    for policy in pair:
        policy.eval()


def test_r5_select_action_serves_the_chunk_one_action_at_a_time(gate_closed):
    """R5: lerobot's select_action also decodes through the force path."""
    _, force = gate_closed
    force.reset()
    prepared = prepare_batch(force, raw_batch(size=1, train=False))
    first = force.select_action(dict(prepared), noise=noise(size=1))
    assert first.shape == (1, 7) and len(force._queues[ACTION_KEY]) == H - 1
    force.reset()


@pytest.mark.parametrize("use_force", [False, True])
def test_r5_save_load_round_trip(pair, tmp_path, use_force):
    """R5: a saved prior loads in eval mode with the same type, the repository-relative
    backbone and the same chunks; the checkpoint stays small."""
    policy = pair[1] if use_force else pair[0]
    if use_force:
        set_gate(policy, 0.3)
    try:
        directory = save_policy(policy, tmp_path / "prior")
        stored = json.loads((directory / "config.json").read_text())
        assert stored["type"] == ("force_smolvla" if use_force else "smolvla")
        assert stored["vlm_model_name"] == TINY_BACKBONE
        assert (directory / "model.safetensors").stat().st_size <= 10 * 2**20
        loaded = load_policy(directory)
        assert type(loaded) is type(policy) and not loaded.training
        assert loaded.config.vlm_model_name == TINY_BACKBONE
        batch = raw_batch(train=False)
        expected = policy.predict_action_chunk(prepare_batch(policy, batch), noise=noise())
        actual = loaded.predict_action_chunk(prepare_batch(loaded, batch), noise=noise())
        assert torch.equal(actual, expected)
    finally:
        set_gate(pair[1], 0.0)


@pytest.fixture(scope="module")
def saved(pair, tmp_path_factory):
    return save_policy(pair[1], tmp_path_factory.mktemp("saved") / "prior")


def edited_copy(saved, tmp_path, **changes):
    directory = tmp_path / "edited"
    shutil.copytree(saved, directory)
    config = json.loads((directory / "config.json").read_text())
    config.update(changes)
    (directory / "config.json").write_text(json.dumps(config))
    return directory


def test_load_policy_errors_name_the_problem(saved, tmp_path):
    """R5: a wrong checkpoint fails with one ForceRFTError line saying what is wrong."""
    cases = {
        "policy directory not found": tmp_path / "absent",
        "policy type 'act'": edited_copy(saved, tmp_path / "a", type="act"),
        "backbone directory not found": edited_copy(saved, tmp_path / "b",
                                                    vlm_model_name="models/no_such_backbone"),
    }
    (tmp_path / "empty").mkdir()
    cases["policy config not found"] = tmp_path / "empty"
    wrong = json.loads((saved / "config.json").read_text())["output_features"]
    wrong["action"]["shape"] = [6]
    cases["action feature has shape (6,)"] = edited_copy(saved, tmp_path / "c",
                                                         output_features=wrong)
    for message, directory in cases.items():
        with pytest.raises(ForceRFTError, match=message.replace("(", r"\(").replace(")", r"\)")
                           ) as error:
            load_policy(directory)
        assert "\n" not in str(error.value)
    with pytest.raises(ForceRFTError, match=r"action feature has shape \(7,\), expected \(6,\)"):
        load_policy(saved, expected_action_dim=6)


def test_r5_prepare_batch_tokenizes_like_lerobots_smolvla_processor(pair):
    """R5: prepare_batch's language tokens equal those of lerobot's own SmolVLA pre-processor
    (found by name for force_smolvla), newline and max-length padding included."""
    _, force = pair
    batch = raw_batch(train=False)
    preprocessor, _ = make_pre_post_processors(force.config)
    expected = preprocessor(dict(batch))
    prepared = prepare_batch(force, batch)
    assert prepared[OBS_LANGUAGE_TOKENS].shape == (2, force.config.tokenizer_max_length)
    for key in (OBS_LANGUAGE_TOKENS, OBS_LANGUAGE_ATTENTION_MASK):
        assert torch.equal(prepared[key], expected[key])


def test_prepare_batch_rejects_what_the_prior_cannot_use(pair):
    """R1/R6: a force batch needs the wrench; over-long instructions are not cut silently."""
    plain, force = pair
    batch = raw_batch(train=False)
    del batch[WRENCH_KEY]
    prepare_batch(plain, batch)  # the baseline has no wrench input (R8)
    with pytest.raises(ValueError, match="observation.wrench"):
        prepare_batch(force, batch)
    with pytest.raises(ValueError, match="tokenizer_max_length"):
        prepare_batch(plain, dict(batch, task=["wipe " * 40] * 2))
    with pytest.raises(ValueError, match=r"observation.state must have shape \(\*, 7\)"):
        prepare_batch(plain, dict(batch, **{STATE_KEY: torch.zeros(2, 6)}))


def test_r5_policy_size(pair):
    """R5: the prior stays small enough for CPU inference within the chunk budget."""
    for policy in pair:
        assert 0.8e6 < sum(p.numel() for p in policy.parameters()) < 2.5e6
