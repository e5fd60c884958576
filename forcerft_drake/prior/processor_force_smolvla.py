"""Batches for the prior: raw observation/demonstration batches -> SmolVLA inputs (R1, R5, R7).

``prepare_batch`` does what lerobot's SmolVLA pre-processor does after normalization, without its
pipeline machinery: the task gets a trailing newline (``NewLineTaskProcessorStep``) and is
tokenized with the backbone's tokenizer, right-padded as ``pad_language_to`` says to
``tokenizer_max_length`` (``TokenizerProcessorStep``). Normalization is not done here: state,
wrench and actions arrive normalized with the frozen demonstration statistics (R2, R3), which is
why the prior's configs map every feature type to IDENTITY.

``make_force_smolvla_pre_post_processors`` is the hook by which lerobot's
``make_pre_post_processors`` finds pipelines for policy type ``force_smolvla``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch
from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors
from lerobot.utils.constants import (
    ACTION,
    OBS_LANGUAGE_ATTENTION_MASK,
    OBS_LANGUAGE_TOKENS,
    OBS_STATE,
)

from forcerft_drake.prior.backbone import resolve_backbone
from forcerft_drake.prior.configuration_force_smolvla import WRENCH_KEY, ForceSmolVLAConfig

TASK_KEY = "task"
ACTION_IS_PAD_KEY = "action_is_pad"


def _tensor(batch: dict, key: str, shape: tuple, dtype: torch.dtype,
            device: torch.device) -> torch.Tensor:
    """``batch[key]`` as a tensor of ``shape`` (None = any size) on ``device``."""
    if key not in batch:
        raise ValueError(f"batch has no {key!r}")
    value = torch.as_tensor(batch[key])
    if value.ndim != len(shape) or any(s is not None and s != n
                                       for s, n in zip(shape, value.shape, strict=True)):
        expected = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{key} must have shape {expected}, got {tuple(value.shape)}")
    return value.to(device=device, dtype=dtype)


def tokenize_tasks(policy, tasks: Sequence[str]) -> dict[str, torch.Tensor]:
    """Language tokens and attention mask of ``tasks`` as SmolVLA's pre-processor makes them.

    The tokenizer is the one SmolVLA loaded with its backbone (one per policy, never reloaded).
    An instruction longer than ``tokenizer_max_length`` raises rather than being truncated
    silently, as it would lose its end.
    """
    config = policy.config
    tokenizer = policy.model.vlm_with_expert.processor.tokenizer
    texts = [task if task.endswith("\n") else f"{task}\n" for task in tasks]
    lengths = [len(ids) for ids in tokenizer(texts)["input_ids"]]
    for text, length in zip(texts, lengths, strict=True):
        if length > config.tokenizer_max_length:
            raise ValueError(f"instruction {text.strip()!r} has {length} tokens, more than "
                             f"tokenizer_max_length={config.tokenizer_max_length}")
    encoded = tokenizer(texts, max_length=config.tokenizer_max_length, truncation=True,
                        padding=config.pad_language_to, padding_side="right",
                        return_tensors="pt")
    return {OBS_LANGUAGE_TOKENS: encoded["input_ids"],
            OBS_LANGUAGE_ATTENTION_MASK: encoded["attention_mask"].to(torch.bool)}


def prepare_batch(policy, batch: dict) -> dict:
    """Turn a raw batch into the input of ``policy.forward`` / ``policy.predict_action_chunk``.

    Raw batch: each camera key of the config as float32 (B, 3, H, W) in [0, 1];
    ``observation.state`` (B, 7) and, for the force prior, ``observation.wrench`` (B, 6), both
    normalized (R2; a plain SmolVLA ignores the wrench, R8); ``task``: B instructions (or one
    string for all). For training also ``action`` (B, H, 7), normalized relative actions (R3,
    R5), and ``action_is_pad`` (B, H) bool, the slots the masked loss leaves out (R7).
    """
    config = policy.config
    device = next(policy.parameters()).device
    if config.robot_state_feature is None or config.action_feature is None:
        raise ValueError(f"the policy config needs the features {OBS_STATE!r} and {ACTION!r}")
    state = _tensor(batch, OBS_STATE, (None, config.robot_state_feature.shape[0]),
                    torch.float32, device)
    size = state.shape[0]
    prepared = {OBS_STATE: state}
    for key in config.image_features:
        prepared[key] = _tensor(batch, key, (size, 3, None, None), torch.float32, device)
    if isinstance(config, ForceSmolVLAConfig):
        prepared[WRENCH_KEY] = _tensor(batch, WRENCH_KEY, (size, config.wrench_dim),
                                       torch.float32, device)
    tasks = batch.get(TASK_KEY)
    if isinstance(tasks, str):
        tasks = [tasks] * size
    if (not isinstance(tasks, Sequence) or len(tasks) != size
            or not all(isinstance(t, str) for t in tasks)):
        raise ValueError(f"batch[{TASK_KEY!r}] must be {size} instruction strings")
    prepared.update({k: v.to(device) for k, v in tokenize_tasks(policy, tasks).items()})
    if ACTION in batch:
        prepared[ACTION] = _tensor(batch, ACTION, (size, config.chunk_size,
                                                   config.action_feature.shape[0]),
                                   torch.float32, device)
        if ACTION_IS_PAD_KEY in batch:
            prepared[ACTION_IS_PAD_KEY] = _tensor(batch, ACTION_IS_PAD_KEY,
                                                  (size, config.chunk_size), torch.bool, device)
    return prepared


def make_force_smolvla_pre_post_processors(config: ForceSmolVLAConfig, dataset_stats=None):
    """lerobot's pipelines for ``force_smolvla``: SmolVLA's, with the tokenizer loaded from the
    resolved backbone path (the config keeps the repository-relative name)."""
    resolved = dataclasses.replace(config, vlm_model_name=resolve_backbone(config.vlm_model_name))
    return make_smolvla_pre_post_processors(resolved, dataset_stats=dataset_stats)
