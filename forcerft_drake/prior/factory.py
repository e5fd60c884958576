"""Building, saving and loading the motion prior (R5-R8): the API of training and runtime code.

``make_prior_config(use_force=True)`` is the force-conditioned prior (R6), ``use_force=False``
the SmolVLA-SFT baseline of R8: lerobot's plain SmolVLA without the wrench input. Both take the
two camera images, the state and the instruction and produce H = 50 relative actions (R5).
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Iterator
from pathlib import Path

from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from lerobot.policies.smolvla import SmolVLAConfig, SmolVLAPolicy
from safetensors.torch import load_model

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.backbone import TINY_BACKBONE, backbone_geometry, resolve_backbone
from forcerft_drake.prior.configuration_force_smolvla import WRENCH_KEY, ForceSmolVLAConfig
from forcerft_drake.prior.demo_data import ACTION_KEY, IMAGE_KEYS, STATE_KEY
from forcerft_drake.prior.modeling_force_smolvla import ForceSmolVLAPolicy, loading_checkpoint

STATE_DIM, WRENCH_DIM, ACTION_DIM = 7, 6, 7  # R1, R3
POLICY_CLASSES = {"smolvla": SmolVLAPolicy, "force_smolvla": ForceSmolVLAPolicy}
CONFIG_FILE, WEIGHTS_FILE = "config.json", "model.safetensors"


def make_prior_config(use_force: bool, backbone: str = TINY_BACKBONE, image_size: int = 128,
                      chunk_size: int = 50, n_action_steps: int = 50, num_steps: int = 10,
                      **overrides) -> SmolVLAConfig:
    """The prior's config: ForceSmolVLAConfig (``use_force``) or plain SmolVLAConfig (R8).

    The normalization map is lerobot's SmolVLA default (state, wrench and action MEAN_STD,
    images IDENTITY): what the checkpoint's pipelines do with the frozen demonstration
    statistics (R2, R3), and what ``lerobot-train --resume`` hands those pipelines back. The
    model never reads it; ``prepare_batch``'s batches arrive normalized. ``backbone`` is stored
    as given (a repository-relative directory or a hub id). A local backbone without weights
    (the tiny one) is built at random, so everything trains, vision encoder included; a hub
    backbone keeps SmolVLA's defaults for a pretrained VLM (weights loaded, action expert
    trained, VLM frozen). Optimizer presets follow R7 (AdamW, peak lr 1e-4, 500 warm-up
    updates, cosine decay to 2.5e-6 over 10,000 updates). ``overrides`` are further
    SmolVLAConfig / ForceSmolVLAConfig fields.
    """
    input_features = {key: PolicyFeature(FeatureType.VISUAL, (3, image_size, image_size))
                      for key in IMAGE_KEYS}
    input_features[STATE_KEY] = PolicyFeature(FeatureType.STATE, (STATE_DIM,))
    if use_force:
        input_features[WRENCH_KEY] = PolicyFeature(FeatureType.STATE, (WRENCH_DIM,))
    settings = dict(
        vlm_model_name=backbone,
        input_features=input_features,
        output_features={ACTION_KEY: PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
        chunk_size=chunk_size,
        n_action_steps=n_action_steps,
        num_steps=num_steps,
        # Instructions are short (the tasks' take 7 tokens with the newline); a fixed length
        # keeps the prefix at 2 x 16 image + 16 language + 1 state tokens.
        tokenizer_max_length=16,
        pad_language_to="max_length",
        optimizer_lr=1e-4,
        scheduler_warmup_steps=500,
        scheduler_decay_steps=10_000,
        scheduler_decay_lr=2.5e-6,
        device="cpu",
        push_to_hub=False,
    )
    geometry = backbone_geometry(backbone)
    if geometry is not None:
        size = geometry["image_size"]
        # A local backbone is built from its config in float32 and trains end to end unless
        # ``freeze_vision_encoder`` is overridden; pretrained weights, if it has them, are
        # loaded by ``make_policy`` (lerobot's own loading path casts to bfloat16).
        settings.update(num_vlm_layers=geometry["num_layers"],
                        resize_imgs_with_padding=(size, size), load_vlm_weights=False,
                        train_expert_only=False, freeze_vision_encoder=False)
    else:
        settings.update(load_vlm_weights=True)
    settings.update(overrides)
    config_class = ForceSmolVLAConfig if use_force else SmolVLAConfig
    return config_class(**settings)


@contextlib.contextmanager
def _resolved_backbone(config: SmolVLAConfig) -> Iterator[None]:
    """Build with the backbone path resolved, then restore the stored (relative) name."""
    stored = config.vlm_model_name
    config.vlm_model_name = resolve_backbone(stored)
    try:
        # lerobot prints progress lines while building ("Reducing the number of VLM layers");
        # they would mix into the command-line tools' output.
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        config.vlm_model_name = stored


def _policy_class(policy_type: str):
    try:
        return POLICY_CLASSES[policy_type]
    except KeyError:
        raise ForceRFTError(f"policy type {policy_type!r} is not one of "
                            f"{', '.join(POLICY_CLASSES)}") from None


def make_policy(config: SmolVLAConfig) -> SmolVLAPolicy:
    """A freshly initialized prior for ``config`` (in training mode), with the pretrained
    weights of a local backbone that has them (``prior/pretrain.py``)."""
    policy_class = _policy_class(config.type)
    with _resolved_backbone(config):
        policy = policy_class(config)
    weights = backbone_weights(config.vlm_model_name)
    if weights is not None and not config.load_vlm_weights:
        from safetensors.torch import load_file

        vlm = policy.model.vlm_with_expert.vlm
        try:
            vlm.load_state_dict(load_file(str(weights)), strict=True)
        except RuntimeError as error:
            raise ForceRFTError(f"{weights}: does not fit the backbone's config "
                                f"({_first_line(error)})") from None
    return policy


def backbone_weights(name: str) -> Path | None:
    """The weights file of a local, pretrained backbone; None for an untrained or hub one."""
    if backbone_geometry(name) is None:
        return None
    path = Path(resolve_backbone(name)) / WEIGHTS_FILE
    return path if path.is_file() else None


def save_policy(policy: SmolVLAPolicy, directory: str | Path) -> Path:
    """Save config.json and model.safetensors into ``directory`` (lerobot's layout)."""
    directory = Path(directory)
    policy.save_pretrained(directory)
    return directory


def _first_line(error: Exception) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def load_policy(directory: str | Path, expected_action_dim: int = ACTION_DIM) -> SmolVLAPolicy:
    """Load a prior saved by ``save_policy``, in eval mode; ForceRFTError names what is wrong."""
    directory = Path(directory)
    config_file, weights = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    if not directory.is_dir():
        raise ForceRFTError(f"policy directory not found: {directory}")
    if not config_file.is_file():
        raise ForceRFTError(f"policy config not found: {config_file}")
    try:
        raw = json.loads(config_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ForceRFTError(f"{config_file}: unreadable ({_first_line(error)})") from error
    policy_type = raw.get("type") if isinstance(raw, dict) else None
    if policy_type not in POLICY_CLASSES:
        raise ForceRFTError(f"{config_file}: policy type {policy_type!r} is not one of "
                            f"{', '.join(POLICY_CLASSES)}")
    try:
        config = PreTrainedConfig.from_pretrained(directory)
    except Exception as error:  # draccus reports a bad field with assorted exception types
        raise ForceRFTError(f"{config_file}: invalid config ({_first_line(error)})") from error
    action = config.action_feature
    shape = None if action is None else tuple(action.shape)
    if shape != (expected_action_dim,):
        raise ForceRFTError(f"{config_file}: action feature has shape {shape}, expected "
                            f"({expected_action_dim},)")
    if not weights.is_file():
        raise ForceRFTError(f"policy weights not found: {weights}")
    with _resolved_backbone(config), loading_checkpoint():
        try:
            policy = POLICY_CLASSES[policy_type](config)
        except ValueError as error:  # features the policy cannot take (validate_features)
            raise ForceRFTError(f"{config_file}: {_first_line(error)}") from error
        except OSError as error:  # transformers could not load the backbone (e.g. hub offline)
            raise ForceRFTError(f"{config_file}: cannot load backbone {config.vlm_model_name!r} "
                                f"({_first_line(error)})") from error
        try:
            load_model(policy, str(weights), strict=True, device="cpu")
        except (RuntimeError, OSError) as error:
            raise ForceRFTError(f"{weights}: does not fit the {policy_type} policy built from its "
                                f"config ({_first_line(error)})") from error
    policy.to(config.device)
    return policy.eval()
