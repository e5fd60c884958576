"""The prior's chunk decoding with what is fixed over a chunk's Euler steps computed once
(``CachedDenoising``), for the chunk latency of issue 10; its chunks are lerobot's, bit for bit.

This is the one place that restates a lerobot computation (``VLAFlowMatching.denoise_step``):
upstream's step has no seam to keep its per-chunk work. tests/test_chunk_speed.py compares it
with lerobot's own step, so a change upstream fails there rather than drifting.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.common.vla_utils import create_sinusoidal_pos_embedding, make_att_2d_masks
from lerobot.policies.smolvla.modeling_smolvla import VLAFlowMatching
from torch import Tensor


def _rope_tables(positions: Tensor, head_dim: int,
                 max_wavelength: float = 10_000) -> tuple[Tensor, Tensor]:
    """lerobot's ``apply_rope`` tables for (B, L) ``positions``, as ``(cos|cos, -sin|sin)``,
    each (B, L, 1, head_dim), from the operations of ``apply_rope`` (so the same values)."""
    freq_exponents = (2.0 / head_dim) * torch.arange(head_dim // 2, dtype=torch.float32,
                                                     device=positions.device)
    timescale = max_wavelength**freq_exponents
    radians = (positions[..., None].to(torch.float32) / timescale[None, None, :])[..., None, :]
    sin, cos = torch.sin(radians), torch.cos(radians)
    return torch.cat([cos, cos], dim=-1), torch.cat([-sin, sin], dim=-1)


def _rope(x: Tensor, tables: tuple[Tensor, Tensor]) -> Tensor:
    """lerobot's ``apply_rope`` of float32 (B, L, heads, D) ``x``, ``[x1 cos - x2 sin | x2 cos +
    x1 sin]``, as ``[x1 | x2] (cos|cos) + [x2 | x1] (-sin|sin)``: half the operations, and the
    same rounding (a negated product rounds to the negated rounded product, a + (-b) is a - b)."""
    cos, sin = tables
    x1, x2 = x.split(x.shape[-1] // 2, dim=-1)
    return x * cos + torch.cat([x2, x1], dim=-1) * sin


@dataclass
class _ChunkInvariants:
    """What the denoising steps of one chunk share (``CachedDenoising``); H is the chunk size,
    P the prefix length."""

    past_key_values: object  # the chunk's prefix cache, which identifies the chunk
    # Added to the attention logits: 0 where a query attends, the float32 minimum where lerobot
    # puts that minimum instead (padding, future). For a finite logit below 2^103 in magnitude
    # (any real one) the sum rounds to that minimum exactly, and x + 0 is x, so the weights are
    # those of lerobot's torch.where, in one addition (a third of the where's time, a fifth
    # of masked_fill's).
    self_bias: Tensor  # (B, 1, H, P + H)
    cross_bias: Tensor  # (B, 1, H, P)
    self_rope: tuple[Tensor, Tensor]  # the suffix positions continue the prefix's
    cross_rope: tuple[Tensor, Tensor]  # the suffix positions from 0
    # Per expert layer, keys/values repeated for the query groups (grouped-query attention):
    # in self-attention layers (B, P + H, heads, D), the prefix filled here and the suffix
    # written by each step; in cross-attention layers (B, P, heads, D), the prefix projected
    # by the expert's k_proj/v_proj.
    keys: list[Tensor | None]
    values: list[Tensor | None]


class CachedDenoising:
    """``VLAFlowMatching.denoise_step`` with what is fixed over a chunk's Euler steps computed
    once per chunk; its chunks are identical to lerobot's, bit for bit.

    lerobot's step rebuilds the attention masks and positions, the RoPE tables and the flow-time
    embedding, concatenates and repeats (grouped-query attention) the whole cached prefix
    keys/values, and in each cross-attention layer projects the cached prefix keys/values
    through the expert's ``k_proj``/``v_proj`` again, though none of it changes between the
    steps of a chunk; on the station backbone, whose steps are small (50 suffix tokens of
    width 96), that bookkeeping was about a third of a step. Here it is done at a chunk's first
    step, and every step runs only what depends on x_tau: the same modules and floating-point
    operations, in the same order, as lerobot's ``embed_suffix`` and
    ``SmolVLMWithExpertModel.forward`` over a filled cache (eager attention), so the values
    are the same (tests/test_chunk_speed.py checks them against lerobot's ``denoise_step``).

    It covers what the priors here run: float32, a KV cache, no RTC guidance, no
    ``torch.compile`` and no gradient (the key/value buffers are written in place); anything
    else runs lerobot's ``denoise_step``. A chunk is recognized by its prefix cache, which
    ``sample_actions`` creates for each chunk; one chunk's tensors are kept until the next's
    replace them.
    """

    # Every chunk's Euler schedule has the same num_steps flow times; the bound is for callers
    # with other schedules.
    _TIME_EMBEDDINGS_KEPT = 64

    def __init__(self, model: VLAFlowMatching):
        self.model = model
        self._chunk: _ChunkInvariants | None = None
        self._time_embeddings: dict[tuple, Tensor] = {}

    def __call__(self, prefix_pad_masks, past_key_values, x_t, timestep) -> Tensor:
        if not self._covers(past_key_values):
            return VLAFlowMatching.denoise_step(self.model, prefix_pad_masks, past_key_values,
                                                x_t, timestep)
        chunk = self._chunk
        if chunk is None or chunk.past_key_values is not past_key_values:
            chunk = self._chunk = None  # release the previous chunk's tensors first
            chunk = self._chunk = self._invariants(prefix_pad_masks, past_key_values)
        return self._step(chunk, x_t, timestep)

    def _covers(self, past_key_values) -> bool:
        model = self.model
        return (past_key_values is not None and model.config.use_cache
                and not model.config.compile_model and not model._rtc_enabled()
                and not torch.is_grad_enabled()
                and all(t.dtype == torch.float32 for t in (
                    model.action_in_proj.weight, model.vlm_with_expert.lm_expert.norm.weight,
                    past_key_values.layers[0].keys)))

    def time_embedding(self, timestep: Tensor) -> Tensor:
        """``embed_suffix``'s sine-cosine embedding of the (B,) flow times, (B, width) float32:
        every chunk has the same few flow times."""
        key = (timestep.device, *timestep.tolist())
        embedding = self._time_embeddings.get(key)
        if embedding is None:
            if len(self._time_embeddings) >= self._TIME_EMBEDDINGS_KEPT:
                self._time_embeddings.clear()
            config = self.model.config
            embedding = create_sinusoidal_pos_embedding(
                timestep, self.model.vlm_with_expert.expert_hidden_size, config.min_period,
                config.max_period, device=timestep.device).to(torch.float32)
            self._time_embeddings[key] = embedding
        return embedding

    def _expert_layers(self) -> list:
        expert = self.model.vlm_with_expert
        return expert.get_model_layers([expert.get_vlm_model().text_model, expert.lm_expert])[1]

    def _is_self_attention(self, layer_idx: int) -> bool:
        # SmolVLMWithExpertModel.forward's choice when the cache is filled.
        expert = self.model.vlm_with_expert
        return ("cross" not in expert.attention_mode
                or (expert.self_attn_every_n_layers > 0
                    and layer_idx % expert.self_attn_every_n_layers == 0))

    def _groups(self) -> int:
        expert = self.model.vlm_with_expert
        return expert.num_attention_heads // expert.num_key_value_heads

    def _repeat_groups(self, x: Tensor, extra: int = 0) -> Tensor:
        """(B, L, kv_heads, D) -> (B, L + extra, heads, D), each key/value head repeated for
        its query group as lerobot's eager attention repeats them; ``extra`` slots follow,
        unset."""
        b, length, kv_heads, d = x.shape
        out = x.new_empty(b, length + extra, kv_heads * self._groups(), d)
        self._write_groups(out[:, :length], x)
        return out

    def _write_groups(self, out: Tensor, x: Tensor) -> None:
        out.unflatten(2, (x.shape[2], self._groups())).copy_(x[:, :, :, None, :])

    def _invariants(self, prefix_pad_masks: Tensor, past_key_values) -> _ChunkInvariants:
        b, prefix_len = prefix_pad_masks.shape
        horizon = self.model.config.chunk_size
        # denoise_step's masks and positions: every suffix token is valid, attending causally.
        suffix = torch.ones(b, horizon, dtype=torch.bool, device=prefix_pad_masks.device)
        attend = torch.cat([prefix_pad_masks[:, None, :].expand(b, horizon, prefix_len),
                            make_att_2d_masks(suffix, suffix.float())], dim=2)[:, None]
        positions = torch.sum(prefix_pad_masks, dim=-1)[:, None] + torch.cumsum(suffix, dim=1) - 1
        head_dim = self.model.vlm_with_expert.vlm.config.text_config.head_dim
        keys, values = [], []
        for layer_idx, layer in enumerate(self._expert_layers()):
            cached = past_key_values.layers[layer_idx]
            k, v = cached.keys.transpose(1, 2), cached.values.transpose(1, 2)  # (B, P, kv, D)
            if layer is None:
                k = v = None
            elif self._is_self_attention(layer_idx):
                k, v = self._repeat_groups(k, horizon), self._repeat_groups(v, horizon)
            else:
                attn = layer.self_attn
                k = attn.k_proj(k.reshape(b, prefix_len, -1)).view(b, prefix_len, -1, attn.head_dim)
                v = attn.v_proj(v.reshape(b, prefix_len, -1)).view(b, prefix_len, -1, attn.head_dim)
                k, v = self._repeat_groups(k), self._repeat_groups(v)
            keys.append(k)
            values.append(v)
        bias = torch.zeros(attend.shape, device=attend.device).masked_fill_(
            ~attend, torch.finfo(torch.float32).min)
        return _ChunkInvariants(
            past_key_values=past_key_values, self_bias=bias, cross_bias=bias[..., :prefix_len],
            self_rope=_rope_tables(positions, head_dim),
            cross_rope=_rope_tables(positions - positions.min(dim=1, keepdim=True).values,
                                    head_dim),
            keys=keys, values=values)

    def _attention(self, query: Tensor, keys: Tensor, values: Tensor, bias: Tensor) -> Tensor:
        # lerobot's eager_attention_forward, on keys/values already repeated for the groups.
        b, _, heads, head_dim = query.shape
        weights = torch.matmul(query.transpose(1, 2), keys.transpose(1, 2).transpose(2, 3))
        weights *= self.model.vlm_with_expert.vlm.config.text_config.head_dim**-0.5
        weights += bias
        out = torch.matmul(F.softmax(weights, dim=-1), values.permute(0, 2, 1, 3))
        return out.permute(0, 2, 1, 3).reshape(b, -1, heads * head_dim)

    def _step(self, chunk: _ChunkInvariants, x_t: Tensor, timestep: Tensor) -> Tensor:
        model = self.model
        action = model.action_in_proj(x_t)
        time = self.time_embedding(timestep)[:, None, :].expand_as(action)
        hidden = model.action_time_mlp_out(F.silu(model.action_time_mlp_in(
            torch.cat([action, time], dim=2))))
        prefix_len = chunk.cross_bias.shape[-1]
        for layer_idx, layer in enumerate(self._expert_layers()):
            if layer is None:
                continue
            attn = layer.self_attn
            normed = layer.input_layernorm(hidden)
            shape = (*normed.shape[:-1], -1, attn.head_dim)
            keys, values = chunk.keys[layer_idx], chunk.values[layer_idx]
            if self._is_self_attention(layer_idx):
                tables, bias = chunk.self_rope, chunk.self_bias
                self._write_groups(keys[:, prefix_len:],
                                   _rope(attn.k_proj(normed).view(shape), tables))
                self._write_groups(values[:, prefix_len:], attn.v_proj(normed).view(shape))
            else:
                tables, bias = chunk.cross_rope, chunk.cross_bias
            query = _rope(attn.q_proj(normed).view(shape), tables)
            hidden = attn.o_proj(self._attention(query, keys, values, bias)) + hidden
            hidden = layer.mlp(layer.post_attention_layernorm(hidden)) + hidden
        out = model.vlm_with_expert.lm_expert.norm(hidden)[:, -model.config.chunk_size:]
        return model.action_out_proj(out)
