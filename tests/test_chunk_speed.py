"""The prior's chunk decoding with the Euler steps' invariants cached (``CachedDenoising``)
against lerobot's own ``denoise_step``, for the force prior and the plain SmolVLA-SFT policy."""

from contextlib import contextmanager

import pytest
import torch
from lerobot.policies.smolvla.modeling_smolvla import VLAFlowMatching

from forcerft_drake.prior import (
    IMAGE_KEYS,
    STATE_KEY,
    WRENCH_KEY,
    make_policy,
    make_prior_config,
    prepare_batch,
)
from forcerft_drake.prior.cached_denoising import CachedDenoising
from forcerft_drake.prior.modeling_force_smolvla import enable_cached_denoising

torch.set_num_threads(1)
H, MAX_ACTION_DIM = 50, 32


def raw_batch(seed, tasks):
    g = torch.Generator().manual_seed(seed)
    batch = {key: torch.rand(len(tasks), 3, 128, 128, generator=g) for key in IMAGE_KEYS}
    batch[STATE_KEY] = torch.randn(len(tasks), 7, generator=g)
    batch[WRENCH_KEY] = torch.randn(len(tasks), 6, generator=g)
    batch["task"] = list(tasks)
    return batch


# Instructions of different lengths, so that the language padding differs between the samples
# and between the chunks.
BATCHES = [raw_batch(0, ["insert the plug into the socket", "put the ring on the peg"]),
           raw_batch(1, ["wipe the whiteboard", "insert the plug into the socket now"])]
NOISE = torch.randn(2, H, MAX_ACTION_DIM, generator=torch.Generator().manual_seed(2))


@pytest.fixture(scope="module", params=["force_smolvla", "smolvla"])
def policy(request):
    torch.manual_seed(0)
    use_force = request.param == "force_smolvla"
    policy = make_policy(make_prior_config(use_force)).eval()
    if use_force:
        with torch.no_grad():  # the force cross-attention then changes the chunk
            policy.model.force_cross_attention.alpha.fill_(0.5)
    enable_cached_denoising(policy.model)
    return policy


@contextmanager
def lerobots_denoising():
    """Every step through lerobot's ``VLAFlowMatching.denoise_step`` and the force
    cross-attention's own flow-time encoding: nothing kept across steps or chunks."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(CachedDenoising, "__call__", lambda self, *args, **kwargs:
                      VLAFlowMatching.denoise_step(self.model, *args, **kwargs))
        patch.setattr(CachedDenoising, "time_embedding", lambda self, timestep: None)
        yield


@contextmanager
def counting_calls(module):
    calls = []
    handle = module.register_forward_hook(lambda *_: calls.append(1))
    try:
        yield calls
    finally:
        handle.remove()


def chunk(policy, batch):
    return policy.predict_action_chunk(prepare_batch(policy, batch), noise=NOISE.clone())


def test_cached_chunks_equal_lerobots_denoising(policy):
    """R7: a chunk decoded with the cached prefix projections, masks, positions and flow-time
    embeddings is lerobot's chunk for the same noise, bit for bit (the bound the runtime needs
    is 1e-5), chunk after chunk: one chunk's invariants never serve the next. The cached path
    really runs: a cross-attention layer's k_proj projects the prefix once per chunk instead of
    once per Euler step."""
    expert = policy.model.vlm_with_expert
    cross = expert.self_attn_every_n_layers - 1  # the first cross-attention layer
    assert cross > 0 and "cross" in expert.attention_mode
    k_proj = expert.lm_expert.layers[cross].self_attn.k_proj
    with lerobots_denoising(), counting_calls(k_proj) as calls:
        expected = [chunk(policy, batch) for batch in BATCHES]
    assert len(calls) == len(BATCHES) * policy.config.num_steps
    with counting_calls(k_proj) as calls:
        actual = [chunk(policy, batch) for batch in BATCHES + BATCHES[:1]]
    assert len(calls) == len(BATCHES) + 1
    assert not torch.equal(expected[0], expected[1])
    for got, want in zip(actual, expected + expected[:1], strict=True):
        assert got.shape == (2, H, 7)
        assert torch.equal(got, want), (got - want).abs().max()


def test_cached_denoising_leaves_gradient_steps_to_lerobot(policy):
    """With gradients on (the cached path writes its key/value buffers in place) the steps are
    lerobot's, and the chunk is the same."""
    expected = chunk(policy, BATCHES[0])
    with torch.enable_grad():  # predict_action_chunk would turn them off
        actual = policy._get_action_chunk(prepare_batch(policy, BATCHES[0]), NOISE.clone())
    assert actual.requires_grad
    assert torch.equal(actual.detach(), expected)
