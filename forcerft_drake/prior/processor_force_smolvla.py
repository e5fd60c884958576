"""Batches and lerobot processor pipelines of the prior (R1, R2, R3, R5, R7).

``prepare_batch`` is what the project's training and runtime use: it does what lerobot's SmolVLA
pre-processor does after normalization, without its pipeline machinery. The task gets a trailing
newline (``NewLineTaskProcessorStep``) and is tokenized with the backbone's tokenizer,
right-padded as ``pad_language_to`` says to ``tokenizer_max_length``
(``TokenizerProcessorStep``). State, wrench and actions arrive normalized with the frozen
demonstration statistics ``PriorStats`` (R2, R3); the model itself never normalizes.

Each checkpoint also carries those statistics as lerobot's own pipelines
(``policy_preprocessor.json``, ``policy_postprocessor.json`` and their state files, written by
``save_prior_processors``), so lerobot alone turns a raw observation into the runtime's chunk:

- pre: rename (none), batch dim (the wrench's too, ``processor_steps``), a training batch's
  absolute action chunk relative to its state (R3, ``processor_steps.RelativeActionStep``; no
  action, as at inference: nothing), the wrap-safe state
  input (only where ``PriorStats.orientation`` is "tool_down",
  ``processor_steps.ToolDownStateProcessorStep``), newline, tokenizer, mean/std of state, wrench
  and relative action with the floored stds (``NormalizerProcessorStep`` with its own norm map
  and eps 0: exactly R2's ``(x - mean) / std``), device and float32;
- post: ``N_a^-1`` (``UnnormalizerProcessorStep``), so lerobot's action is the physical relative
  action ``a ⊖ s_req`` of R3 (m, wrapped rad, absolute gripper opening in m), then cpu. The
  runtime hands the scheduler the normalized chunk instead (R12 re-anchors in normalized units);
  ``N_a`` of the postprocessor's output is that chunk, and ``actions.absolute(out, s_req)`` the
  absolute targets.

``make_force_smolvla_pre_post_processors`` is the hook by which lerobot's
``make_pre_post_processors`` finds pipelines for policy type ``force_smolvla``; it builds the same
pipelines as the saved ones. Under ``lerobot-train`` it gets the dataset's raw ``meta.stats``
(absolute actions, raw roll) and the dataset itself (``make_policy`` leaves its metadata on the
config): it then freezes the prior's statistics from the dataset exactly as ``forcerft
train-prior`` does (``demo_data.dataset_statistics``), so both trainers normalize alike (R2, R3).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from lerobot.configs import FeatureType, NormalizationMode, PreTrainedConfig
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NewLineTaskProcessorStep,
    NormalizerProcessorStep,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
    TokenizerProcessorStep,
    UnnormalizerProcessorStep,
    make_policy_processor_pipelines,
)
from lerobot.utils.constants import (
    ACTION,
    OBS_LANGUAGE_ATTENTION_MASK,
    OBS_LANGUAGE_TOKENS,
    OBS_STATE,
    POLICY_POSTPROCESSOR_DEFAULT_NAME,
    POLICY_PREPROCESSOR_DEFAULT_NAME,
)

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.backbone import resolve_backbone
from forcerft_drake.prior.configuration_force_smolvla import (
    PRIOR_STATS_ATTRIBUTE,
    WRENCH_KEY,
    ForceSmolVLAConfig,
)
from forcerft_drake.prior.demo_data import STATE_ORIENTATIONS, PriorStats, dataset_statistics
from forcerft_drake.prior.processor_steps import (
    AddBatchDimensionToKeysStep,
    RelativeActionStep,
    ToolDownStateProcessorStep,
)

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


PREPROCESSOR_FILE = f"{POLICY_PREPROCESSOR_DEFAULT_NAME}.json"
POSTPROCESSOR_FILE = f"{POLICY_POSTPROCESSOR_DEFAULT_NAME}.json"
# The pipelines' own map, whatever the config says: the shipped priors' configs map every
# feature to IDENTITY (older make_prior_config), new ones to lerobot's SmolVLA default, which
# equals this map on the features a prior has.
PRIOR_NORM_MAP = {kind: NormalizationMode.IDENTITY for kind in FeatureType} | {
    FeatureType.STATE: NormalizationMode.MEAN_STD, FeatureType.ACTION: NormalizationMode.MEAN_STD}


def lerobot_stats(stats: PriorStats, config) -> dict[str, dict[str, np.ndarray]]:
    """The frozen statistics in lerobot's layout, for the features ``config`` has: state (of
    the state input ``stats.orientation`` names) and wrench (R2), relative actions (R3), the
    stds already floored when they were frozen."""
    entries = {OBS_STATE: (stats.state_mean, stats.state_std),
               WRENCH_KEY: (stats.wrench_mean, stats.wrench_std),
               ACTION: (stats.action.mean, stats.action.std)}
    features = {**config.input_features, **config.output_features}
    return {key: {"mean": np.asarray(mean, dtype=float), "std": np.asarray(std, dtype=float)}
            for key, (mean, std) in entries.items() if key in features}


def _tokenizer_step(config) -> TokenizerProcessorStep:
    step = TokenizerProcessorStep(tokenizer_name=resolve_backbone(config.vlm_model_name),
                                  padding=config.pad_language_to, padding_side="right",
                                  max_length=config.tokenizer_max_length)
    # Saved as the config stores the backbone (repository-relative), not this clone's path.
    step.tokenizer_name = config.vlm_model_name
    return step


def make_prior_processors(config, stats: PriorStats | dict | None = None,
                          orientation: str = "tool_down") -> tuple[PolicyProcessorPipeline,
                                                                   PolicyProcessorPipeline]:
    """lerobot's pre/post-processor pipelines of a prior (force or plain SmolVLA config).

    ``stats``: a ``PriorStats`` (whose orientation then wins over ``orientation``), the frozen
    statistics already in lerobot's layout (``lerobot_stats``), or None (normalization passes
    through, as lerobot's normalizer does for a key without statistics).
    """
    if isinstance(stats, PriorStats):
        stats, orientation = lerobot_stats(stats, config), stats.orientation
    input_steps = [RenameObservationsProcessorStep(rename_map={}),
                   AddBatchDimensionProcessorStep()]
    if WRENCH_KEY in config.input_features:
        input_steps.append(AddBatchDimensionToKeysStep(keys=[WRENCH_KEY]))
    input_steps.append(RelativeActionStep())  # before the state becomes the tool-down input
    if orientation == "tool_down":
        input_steps.append(ToolDownStateProcessorStep())
    elif orientation not in STATE_ORIENTATIONS:
        raise ValueError(f"state orientation {orientation!r} is not one of "
                         f"{', '.join(STATE_ORIENTATIONS)}")
    input_steps += [
        NewLineTaskProcessorStep(),
        _tokenizer_step(config),
        # eps 0: the floors keep every std positive, and R2 divides by the std itself.
        NormalizerProcessorStep(features={**config.input_features, **config.output_features},
                                norm_map=PRIOR_NORM_MAP, stats=stats, eps=0.0),
        # After the normalization, so a float64 observation is normalized in float64.
        DeviceProcessorStep(device=config.device, float_dtype="float32"),
    ]
    output_steps = [
        UnnormalizerProcessorStep(features=dict(config.output_features), norm_map=PRIOR_NORM_MAP,
                                  stats=None if stats is None else
                                  {k: v for k, v in stats.items() if k == ACTION}, eps=0.0),
        DeviceProcessorStep(device="cpu"),
    ]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)


def make_force_smolvla_pre_post_processors(config: ForceSmolVLAConfig, dataset_stats=None,
                                           dataset_meta=None):
    """lerobot's factory hook for ``force_smolvla``: ``make_prior_processors``.

    The statistics are the prior's frozen ones: a ``PriorStats`` or ``lerobot_stats`` of one, or,
    when the caller hands over a dataset (``dataset_meta``, or the metadata lerobot's
    ``make_policy`` left on the config) and no statistics or that dataset's own raw
    ``meta.stats`` (as ``lerobot-train`` does), the statistics frozen from that dataset as
    ``forcerft train-prior`` freezes them (R2, R3). Those are also kept on the config, so that
    the policy's checkpoints carry them as ``forcerft_prior.json``. Without a ``PriorStats`` the
    state input is "tool_down", the one both trainers freeze."""
    meta = dataset_meta if dataset_meta is not None else getattr(
        config, "_runtime_dataset_meta", None)
    root = getattr(meta, "root", None)
    if root is not None and (dataset_stats is None
                             or dataset_stats is getattr(meta, "stats", None)):
        dataset_stats = dataset_statistics(root)
        # As make_policy leaves the dataset's metadata on the config (_runtime_dataset_meta).
        setattr(config, PRIOR_STATS_ATTRIBUTE, dataset_stats)
    return make_prior_processors(config, dataset_stats)


def save_prior_processors(config, stats: PriorStats, directory: str | Path) -> None:
    """Write the prior's pipelines into a checkpoint directory, as lerobot saves them."""
    preprocessor, postprocessor = make_prior_processors(config, stats)
    preprocessor.save_pretrained(directory)
    postprocessor.save_pretrained(directory)


def load_prior_processors(directory: str | Path, config=None) -> tuple[PolicyProcessorPipeline,
                                                                       PolicyProcessorPipeline]:
    """A checkpoint's saved pipelines through lerobot's ``make_pre_post_processors``, with the
    tokenizer's repository-relative backbone resolved, so any working directory works (lerobot
    alone resolves it against the working directory, as it does the config's backbone)."""
    from lerobot.policies.factory import make_pre_post_processors

    directory = Path(directory)
    if config is None:
        config = PreTrainedConfig.from_pretrained(directory)
    if not (directory / PREPROCESSOR_FILE).is_file():
        raise ForceRFTError(f"{directory}: no {PREPROCESSOR_FILE} (add it with "
                            "scripts/add_prior_processors.py)")
    resolved = resolve_backbone(config.vlm_model_name)
    preprocessor, postprocessor = make_pre_post_processors(
        config, pretrained_path=str(directory),
        preprocessor_overrides={"tokenizer_processor": {"tokenizer_name": resolved}})
    for step in preprocessor.steps:
        if isinstance(step, TokenizerProcessorStep):
            step.tokenizer_name = config.vlm_model_name  # re-saving stays portable
    return preprocessor, postprocessor


def add_processors_to_checkpoint(directory: str | Path) -> list[Path]:
    """Migration of a checkpoint saved without pipelines: write them from its config.json and
    forcerft_prior.json; the weights and both JSON files stay as they are. Returns the
    pipelines' files."""
    directory = Path(directory)
    save_prior_processors(PreTrainedConfig.from_pretrained(directory),
                          PriorStats.load(directory), directory)
    return sorted(directory.glob("policy_*processor*"))
