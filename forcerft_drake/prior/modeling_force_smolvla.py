"""Force-conditioned SmolVLA: lerobot's SmolVLA plus the force-conditioned decoding of R6.

``ForceSmolVLAPolicy`` subclasses lerobot's ``SmolVLAPolicy`` and ``ForceFlowMatching``
subclasses its ``VLAFlowMatching``; no lerobot code is copied here (the denoising step's
computation is restated in ``cached_denoising.py``, below). R6 needs two values that upstream
computes inside methods and does not return, so the subclass picks them up where they pass
through submodules instead of re-implementing those methods:

- P_i, the vision-language prefix hidden states, leave ``vlm_with_expert.forward`` as its first
  output, which ``VLAFlowMatching.forward`` and ``sample_actions`` discard. A forward hook on the
  VLM text model's final norm (the module that produces them) records them.
- h, the action expert's features, go straight into ``action_out_proj``. A forward pre-hook on
  ``action_out_proj`` replaces them by ``h~ = h + tanh(alpha) W_o Attn(q, Z_F)`` (R6: "the update
  enters before the projection to the velocity field"), in ``forward`` (training) and in every
  ``denoise_step`` (inference) alike.

The wrench, the noisy action x_tau and the flow time tau reach the hooks through a per-call
record that the policy opens (``ForceFlowMatching.force_call``): ``forward`` and ``denoise_step``
store x_tau and tau there, ``embed_prefix`` the prefix padding mask. Because P_i and w_i are
fixed over a chunk's denoising steps, Z_F and its attention keys/values are computed once per
chunk, at the first denoising step, and reused by the other Euler steps.

The steps themselves run through ``CachedDenoising`` (``prior/cached_denoising.py``; the plain
SmolVLA baseline's too, through ``enable_cached_denoising``), which computes what is fixed over
a chunk once, for the chunk latency; its chunks are upstream's bit for bit. Training never
runs it.

With alpha = 0 (``force_gate_init``) tanh(alpha) = 0 and the policy computes bit-for-bit what
plain SmolVLA computes with the same weights and noise (tests/test_force_smolvla.py).

The flow-matching loss needs no override for R7: lerobot's ``SmolVLAPolicy.forward`` already
averages the squared error over the first ``action_dim`` coordinates (not the padded
``max_action_dim``) and over the slots where ``action_is_pad`` is False.
"""

from __future__ import annotations

import contextvars
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import chain
from pathlib import Path

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.common.vla_utils import create_sinusoidal_pos_embedding
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy, VLAFlowMatching
from lerobot.utils.import_utils import require_package
from torch import Tensor, nn

from forcerft_drake.prior.cached_denoising import CachedDenoising
from forcerft_drake.prior.configuration_force_smolvla import (
    PRIOR_STATS_ATTRIBUTE,
    WRENCH_KEY,
    ForceSmolVLAConfig,
)

# True while a policy is built only to receive a checkpoint's weights: ``init_from`` is not
# applied then (those weights replace the source's, and the source may be out of reach).
_LOADING_CHECKPOINT = contextvars.ContextVar("forcerft_loading_checkpoint", default=False)


@contextmanager
def loading_checkpoint() -> Iterator[None]:
    """Build policies whose weights a checkpoint supplies next (``factory.load_policy``)."""
    token = _LOADING_CHECKPOINT.set(True)
    try:
        yield
    finally:
        _LOADING_CHECKPOINT.reset(token)


def _attend(query: Tensor, key: Tensor, value: Tensor, key_mask: Tensor, heads: int) -> Tensor:
    """Multi-head attention of (B, Lq, D) queries over (B, Lk, D) keys/values; ``key_mask``
    (B, Lk) is True where a key may be attended (prefix padding is False)."""
    b, lq, d = query.shape
    lk = key.shape[1]
    q = query.reshape(b, lq, heads, d // heads).transpose(1, 2)
    k = key.reshape(b, lk, heads, d // heads).transpose(1, 2)
    v = value.reshape(b, lk, heads, d // heads).transpose(1, 2)
    out = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask[:, None, None, :])
    return out.transpose(1, 2).reshape(b, lq, d)


class WrenchEncoder(nn.Module):
    """phi_w of R6: the (normalized, R2) wrench w_i -> one fusion token."""

    def __init__(self, wrench_dim: int, dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(wrench_dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, wrench: Tensor) -> Tensor:
        return self.net(wrench)


@dataclass
class RouteStats:
    """Expert-routing regularizers of one fusion pass (R7's L_route, before weighting)."""

    balance: Tensor  # Switch load-balancing loss E * sum_e f_e P_e (1 when perfectly balanced)
    z: Tensor  # router z-loss mean(logsumexp(logits)^2)
    expert_fraction: Tensor  # (E,) share of the routed tokens per expert, for logging


class SparseMoE(nn.Module):
    """Sparse mixture of FFN experts with top-k routing (the MoE refinement of R6).

    Each token runs through its top-k experts only. With k = 1 the expert output is scaled by the
    router probability (Switch Transformer), which is what gives the router a gradient; with
    k > 1 the top-k probabilities are renormalized to sum to one.
    """

    def __init__(self, dim: int, hidden: int, num_experts: int, top_k: int):
        super().__init__()
        self.router = nn.Linear(dim, num_experts, bias=False)
        self.experts = nn.ModuleList(
            nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))
            for _ in range(num_experts))
        self.top_k = top_k

    def forward(self, x: Tensor) -> tuple[Tensor, RouteStats]:
        """``x``: (N, dim), the valid tokens only, so padding neither uses experts nor counts in
        the routing statistics."""
        logits = self.router(x).float()
        probs = logits.softmax(dim=-1)
        weights, chosen = probs.topk(self.top_k, dim=-1)
        if self.top_k > 1:
            weights = weights / weights.sum(dim=-1, keepdim=True)
        out = torch.zeros_like(x)
        for e, expert in enumerate(self.experts):
            token, rank = (chosen == e).nonzero(as_tuple=True)
            if token.numel():
                gate = weights[token, rank].unsqueeze(-1).to(x.dtype)
                out = out.index_add(0, token, gate * expert(x[token]))
        num_experts = len(self.experts)
        fraction = F.one_hot(chosen, num_experts).sum(dim=1).float().mean(dim=0) / self.top_k
        balance = num_experts * (fraction * probs.mean(dim=0)).sum()
        z = torch.logsumexp(logits, dim=-1).square().mean()
        return out, RouteStats(balance=balance, z=z, expert_fraction=fraction.detach())


class ForceFusion(nn.Module):
    """F_MoE of R6: Z_F = F_MoE(P_i, phi_w(w_i)).

    The prefix features are projected to the fusion width, the wrench token is appended, and one
    pre-norm block of self-attention (respecting the prefix padding) and a sparse MoE FFN refines
    them; a final LayerNorm keeps Z_F at a fixed scale for the cross-attention.
    """

    def __init__(self, prefix_dim: int, dim: int, heads: int, num_experts: int, top_k: int,
                 hidden_multiplier: int):
        super().__init__()
        self.heads = heads
        self.prefix_proj = nn.Linear(prefix_dim, dim)
        self.attn_norm = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.attn_out = nn.Linear(dim, dim)
        self.moe_norm = nn.LayerNorm(dim)
        self.moe = SparseMoE(dim, hidden_multiplier * dim, num_experts, top_k)
        self.out_norm = nn.LayerNorm(dim)

    def forward(self, prefix: Tensor, prefix_mask: Tensor,
                wrench_token: Tensor) -> tuple[Tensor, Tensor, RouteStats]:
        """``prefix`` (B, L, Dp), ``prefix_mask`` (B, L) bool, ``wrench_token`` (B, D) ->
        Z_F (B, L+1, D), its mask (B, L+1) and the routing statistics."""
        tokens = torch.cat([self.prefix_proj(prefix), wrench_token[:, None]], dim=1)
        mask = torch.cat([prefix_mask, prefix_mask.new_ones(prefix_mask.shape[0], 1)], dim=1)
        q, k, v = self.qkv(self.attn_norm(tokens)).chunk(3, dim=-1)
        tokens = tokens + self.attn_out(_attend(q, k, v, mask, self.heads))
        flat = tokens.reshape(-1, tokens.shape[-1])
        valid = mask.reshape(-1).nonzero(as_tuple=True)[0]
        refined, route = self.moe(self.moe_norm(flat[valid]))
        tokens = flat.index_add(0, valid, refined).reshape(tokens.shape)
        return self.out_norm(tokens), mask, route


class GatedCrossAttention(nn.Module):
    """The gated, action-conditioned cross-attention of R6:
    ``h~ = h + tanh(alpha) * W_o * Attn(q, Z_F)``.

    The query of slot j at flow time tau is a projection of [h, x_tau, enc(tau), e_j]: the action
    expert feature, the noisy action (its ``action_dim`` real coordinates), the sine-cosine
    flow-time encoding SmolVLA uses for its own suffix, and a learned slot embedding.
    """

    def __init__(self, feature_dim: int, context_dim: int, action_dim: int, chunk_size: int,
                 heads: int, gate_init: float, min_period: float, max_period: float):
        super().__init__()
        self.feature_dim = feature_dim
        self.action_dim = action_dim
        self.heads = heads
        self.min_period, self.max_period = min_period, max_period
        self.slot_embedding = nn.Embedding(chunk_size, feature_dim)
        self.query = nn.Linear(3 * feature_dim + action_dim, context_dim)
        self.key = nn.Linear(context_dim, context_dim)
        self.value = nn.Linear(context_dim, context_dim)
        self.out = nn.Linear(context_dim, feature_dim)  # W_o
        self.alpha = nn.Parameter(torch.tensor(float(gate_init)))

    def context(self, z: Tensor, mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Keys, values and key mask of Z_F: fixed over a chunk's denoising steps."""
        return self.key(z), self.value(z), mask

    def forward(self, h: Tensor, noisy_actions: Tensor, time: Tensor,
                context: tuple[Tensor, Tensor, Tensor], time_enc: Tensor | None = None) -> Tensor:
        """``time_enc``: enc(tau), if the caller has it: the denoising steps keep SmolVLA's
        suffix embedding of tau (``CachedDenoising.time_embedding``), the same encoding at the
        same width, instead of computing it twice a step."""
        b, horizon, _ = h.shape
        key, value, mask = context
        if time_enc is None:
            time_enc = create_sinusoidal_pos_embedding(time, self.feature_dim, self.min_period,
                                                       self.max_period, device=h.device)
        time_enc = time_enc.to(h.dtype)
        query = self.query(torch.cat([
            h,
            noisy_actions[..., :self.action_dim].to(h.dtype),
            time_enc[:, None].expand(b, horizon, -1),
            self.slot_embedding.weight[:horizon].expand(b, -1, -1),
        ], dim=-1))
        attended = _attend(query, key.to(h.dtype), value.to(h.dtype), mask, self.heads)
        return h + torch.tanh(self.alpha) * self.out(attended)



@dataclass
class ForceCall:
    """What one policy call hands to the hooks: the wrench, and what the hooks collect."""

    wrench: Tensor
    prefix_pad_masks: Tensor | None = None
    prefix_out: Tensor | None = None
    noisy_actions: Tensor | None = None
    time: Tensor | None = None
    time_encoding: Tensor | None = None  # enc(tau) of a denoising step; in training, None
    context: tuple[Tensor, Tensor, Tensor] | None = None
    route: RouteStats | None = None


class ForceFlowMatching(VLAFlowMatching):
    """SmolVLA's flow-matching model with R6's fusion and gated cross-attention.

    The added modules are named ``force_*`` (state-dict keys ``model.force_*``), so every other
    weight has the same name as in plain SmolVLA. Calls are not re-entrant: one forward or one
    chunk at a time per model (the prior is frozen online and queried by one MotionPrior).
    """

    def __init__(self, config: ForceSmolVLAConfig, rtc_processor=None):
        super().__init__(config, rtc_processor=rtc_processor)
        if config.action_feature is None:
            raise ValueError("force_smolvla needs the output feature 'action'")
        prefix_dim = self.vlm_with_expert.config.text_config.hidden_size
        expert_dim = self.vlm_with_expert.expert_hidden_size
        dim = config.force_fusion_dim
        self.force_wrench_encoder = WrenchEncoder(config.wrench_dim, dim)
        self.force_fusion = ForceFusion(prefix_dim, dim, config.force_fusion_heads,
                                        config.force_num_experts, config.force_top_k,
                                        config.force_expert_hidden_multiplier)
        self.force_cross_attention = GatedCrossAttention(
            expert_dim, dim, config.action_feature.shape[0], config.chunk_size,
            config.force_cross_heads, config.force_gate_init, config.min_period,
            config.max_period)
        self._call: ForceCall | None = None
        self._denoising = CachedDenoising(self)
        self._text_model().norm.register_forward_hook(self._capture_prefix)
        self.action_out_proj.register_forward_pre_hook(self._condition_action_features)

    def _text_model(self) -> nn.Module:
        return self.vlm_with_expert.get_vlm_model().text_model

    def set_requires_grad(self):
        """Upstream freezes the VLM's last layer and final norm when the VLM trains, because
        plain SmolVLA never uses their outputs; P_i is exactly their output here, so they train."""
        super().set_requires_grad()
        if not self.config.train_expert_only:
            text = self._text_model()
            for param in chain(text.layers[-1].parameters(), text.norm.parameters()):
                param.requires_grad = True

    @contextmanager
    def force_call(self, wrench: Tensor) -> Iterator[ForceCall]:
        """Open the record of one forward pass or one chunk, for the wrench ``wrench`` (B, 6)."""
        if self._call is not None:
            raise RuntimeError("ForceFlowMatching calls cannot be nested")
        self._call = ForceCall(wrench=wrench)
        try:
            yield self._call
        finally:
            self._call = None

    def _active_call(self) -> ForceCall:
        if self._call is None:
            raise RuntimeError("ForceFlowMatching needs the wrench: call it through "
                               "ForceSmolVLAPolicy (forward, predict_action_chunk, select_action)")
        return self._call

    def embed_prefix(self, images, img_masks, lang_tokens, lang_masks, state=None):
        embs, pad_masks, att_masks = super().embed_prefix(images, img_masks, lang_tokens,
                                                          lang_masks, state=state)
        if self._call is not None:
            self._call.prefix_pad_masks = pad_masks.bool()
        return embs, pad_masks, att_masks

    def forward(self, images, img_masks, lang_tokens, lang_masks, state, actions, noise=None,
                time=None) -> Tensor:
        """Upstream's training forward, with x_tau and tau recorded for the query. Noise and time
        are drawn here in upstream's order, so a seeded run consumes the RNG exactly like plain
        SmolVLA."""
        call = self._active_call()
        if noise is None:
            noise = self.sample_noise(actions.shape, actions.device)
        if time is None:
            time = self.sample_time(actions.shape[0], actions.device)
        tau = time[:, None, None]
        call.noisy_actions = tau * noise + (1 - tau) * actions  # x_tau of R7
        call.time = time
        return super().forward(images, img_masks, lang_tokens, lang_masks, state, actions,
                               noise=noise, time=time)

    def denoise_step(self, prefix_pad_masks, past_key_values, x_t, timestep):
        call = self._active_call()
        call.noisy_actions, call.time = x_t, timestep
        call.time_encoding = self._denoising.time_embedding(timestep)
        return self._denoising(prefix_pad_masks, past_key_values, x_t, timestep)

    def _capture_prefix(self, module, args, output):
        # The first call of the text model's final norm in a record is the prefix's (the
        # denoising steps run the expert only and never call it).
        if self._call is not None and self._call.prefix_out is None:
            self._call.prefix_out = output

    def _fuse(self, call: ForceCall) -> None:
        if call.prefix_out is None or call.prefix_pad_masks is None:
            raise RuntimeError("the VLM prefix features P_i were not captured before the action "
                               "projection; lerobot's SmolVLA internals may have changed")
        prefix = call.prefix_out.to(torch.float32)
        token = self.force_wrench_encoder(call.wrench.to(device=prefix.device, dtype=prefix.dtype))
        z, mask, call.route = self.force_fusion(prefix, call.prefix_pad_masks, token)
        call.context = self.force_cross_attention.context(z, mask)

    def _condition_action_features(self, module, args):
        call = self._active_call()
        if call.context is None:
            self._fuse(call)
        (features,) = args
        return (self.force_cross_attention(features, call.noisy_actions, call.time, call.context,
                                           call.time_encoding),)


def enable_cached_denoising(model: VLAFlowMatching) -> None:
    """Decode a plain SmolVLA model's chunks through ``CachedDenoising`` as the force prior does
    (``ForceFlowMatching`` always does; lerobot's ``SmolVLAPolicy`` is not subclassed here, so
    its model gets the method on the instance, as lerobot's own ``compile_model`` does)."""
    if not isinstance(model, ForceFlowMatching):
        model.denoise_step = CachedDenoising(model)


class ForceSmolVLAPolicy(SmolVLAPolicy):
    """The force-conditioned prior pi_theta of R5/R6 (policy type ``force_smolvla``).

    Batches are those of SmolVLA plus ``observation.wrench`` (B, 6), normalized (R2).
    ``forward`` returns (flow-matching loss + L_route, info) with info["flow_loss"],
    info["route_loss"] (weighted, R7) and the unweighted regularizers; ``predict_action_chunk``
    and ``select_action`` work as in SmolVLA.
    """

    config_class = ForceSmolVLAConfig
    name = "force_smolvla"

    def __init__(self, config: ForceSmolVLAConfig, **kwargs):
        # SmolVLAPolicy.__init__ hard-codes VLAFlowMatching; calling it and then replacing the
        # model would build (and, for a pretrained backbone, load) the VLM twice. This is the
        # same initialization with ForceFlowMatching in its place.
        require_package("transformers", extra="smolvla")
        source = None
        if getattr(config, "init_from", None) and not _LOADING_CHECKPOINT.get():
            from forcerft_drake.prior.smolvla_source import adopt_source_settings

            source = adopt_source_settings(config)  # before the network is built from it
        PreTrainedPolicy.__init__(self, config)
        config.validate_features()
        self.config = config
        self.init_rtc_processor()
        self.model = ForceFlowMatching(config, rtc_processor=self.rtc_processor)
        self.reset()
        if source is not None:
            from forcerft_drake.prior.smolvla_source import load_source_weights

            load_source_weights(self, source, config.init_from)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *args, **kwargs):
        """lerobot's loading, without ``init_from``; a forcerft checkpoint's frozen statistics
        (forcerft_prior.json) go with the config, so that saving it again (``lerobot-train
        --resume``) keeps them beside the weights."""
        with loading_checkpoint():
            policy = super().from_pretrained(pretrained_name_or_path, *args, **kwargs)
        from forcerft_drake.prior.demo_data import STATS_FILE, PriorStats

        directory = Path(str(pretrained_name_or_path))
        if (directory / STATS_FILE).is_file() and not hasattr(policy.config,
                                                               PRIOR_STATS_ATTRIBUTE):
            setattr(policy.config, PRIOR_STATS_ATTRIBUTE, PriorStats.load(directory))
        return policy

    def _save_pretrained(self, save_directory: Path, state_dict=None) -> None:
        """lerobot's files, plus forcerft_prior.json where the config carries frozen statistics
        and the directory has none yet (``forcerft train-prior`` writes its own first, with its
        training summary), so a ``lerobot-train`` checkpoint is one ``forcerft run --prior``
        accepts (R2, R3)."""
        super()._save_pretrained(save_directory, state_dict=state_dict)
        from forcerft_drake.prior.demo_data import STATS_FILE

        stats = getattr(self.config, PRIOR_STATS_ATTRIBUTE, None)
        if stats is not None and not (Path(save_directory) / STATS_FILE).exists():
            stats.save(Path(save_directory), {"use_force": True,
                                              "training": {"trainer": "lerobot-train"}})

    def prepare_wrench(self, batch: dict[str, Tensor]) -> Tensor:
        """The batch's wrench as (B, wrench_dim) float32 (the last observation step if stacked)."""
        if WRENCH_KEY not in batch:
            raise ValueError(f"batch has no {WRENCH_KEY!r}: the force prior needs the wrench (R6)")
        wrench = batch[WRENCH_KEY]
        if wrench.ndim == 3:
            wrench = wrench[:, -1]
        if wrench.ndim != 2 or wrench.shape[-1] != self.config.wrench_dim:
            raise ValueError(f"{WRENCH_KEY} must have shape (B, {self.config.wrench_dim}), "
                             f"got {tuple(batch[WRENCH_KEY].shape)}")
        return wrench.to(torch.float32)

    def forward(self, batch: dict[str, Tensor], noise=None, time=None,
                reduction: str = "mean") -> tuple[Tensor, dict]:
        """R7: masked flow-matching loss (upstream's) + weighted routing regularizers."""
        with self.model.force_call(self.prepare_wrench(batch)) as call:
            flow, info = super().forward(batch, noise=noise, time=time, reduction=reduction)
        cfg = self.config
        route = cfg.route_balance_weight * call.route.balance + cfg.route_z_weight * call.route.z
        loss = flow + route
        info.update(
            flow_loss=info["loss"],
            route_loss=route.item(),
            route_balance_loss=call.route.balance.item(),
            route_z_loss=call.route.z.item(),
            force_gate=torch.tanh(self.model.force_cross_attention.alpha).item(),
            loss=loss.mean().item(),
        )
        # One float per expert (not a list), so loggers can treat every info value alike.
        for e, share in enumerate(call.route.expert_fraction.tolist()):
            info[f"expert_fraction_{e}"] = share
        return loss, info

    def _get_action_chunk(self, batch: dict[str, Tensor], noise: Tensor | None = None,
                          **kwargs) -> Tensor:
        # Both predict_action_chunk and select_action decode through here.
        with self.model.force_call(self.prepare_wrench(batch)):
            return super()._get_action_chunk(batch, noise, **kwargs)
