"""A plain lerobot SmolVLA checkpoint as the start of a prior: finding it, reading its config,
taking its network settings and loading its weights (``forcerft train-prior --init-from`` through
``init_from.py``; ``lerobot-train --policy.init_from`` through ``ForceSmolVLAPolicy``).

Apart from ``init_from.py`` because the policy class itself uses it, and ``init_from.py`` builds
policies through ``factory``, which imports the policy class.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

from forcerft_drake.errors import ForceRFTError

SOURCE_TYPE = "smolvla"
FORCE_PREFIX = "model.force_"
CONFIG_FILE, WEIGHTS_FILE = "config.json", "model.safetensors"
MIN_STATE_DIM = MIN_ACTION_DIM = 7  # R1, R3: the project's state and action sizes

# SmolVLAConfig fields copied from the source: they decide the shape of the SmolVLA weights or
# what the network computes from them.
ARCHITECTURE_FIELDS = (
    "vlm_model_name", "load_vlm_weights", "num_vlm_layers", "num_expert_layers",
    "self_attn_every_n_layers", "expert_width_multiplier", "attention_mode", "max_state_dim",
    "max_action_dim", "resize_imgs_with_padding", "tokenizer_max_length", "pad_language_to",
    "add_image_special_tokens", "prefix_length", "min_period", "max_period", "use_cache",
)
# Which parts train: kept as the source says (lerobot's defaults for a pretrained SmolVLA are
# a frozen vision encoder and the action expert only). The force modules always train.
FINETUNING_FIELDS = ("freeze_vision_encoder", "train_expert_only", "train_state_proj")

# State-dict prefixes of lerobot's normalization modules in checkpoints from before lerobot 0.4:
# they hold the source's dataset statistics, which this project replaces by its own (R2).
LEGACY_NORMALIZATION = ("normalize_inputs.", "normalize_targets.", "unnormalize_outputs.")

_HUB_ID = re.compile(r"[A-Za-z0-9][\w.-]*/[\w.-]+")


def _one_line(error: Exception) -> str:
    text = " ".join(str(error).split())
    return text or type(error).__name__


def source_name(spec: str) -> str:
    """How ``--init-from SPEC`` is recorded: an existing local path as an absolute path (so the
    run's record says which checkpoint it started from), anything else as given (a hub id)."""
    path = Path(spec).expanduser()
    return str(path.resolve()) if path.exists() else spec


def _is_hub_id(spec: str) -> bool:
    if not _HUB_ID.fullmatch(spec) or ".." in spec or spec.endswith((".", "-")):
        return False
    from huggingface_hub.utils import HFValidationError, validate_repo_id

    try:
        validate_repo_id(spec)
    except HFValidationError:
        return False
    return True


def locate_source(spec: str) -> Path:
    """The local directory of ``spec``: a directory as it is, a hub id downloaded (only
    ``config.json`` and ``model.safetensors``) into the Hugging Face cache."""
    path = Path(spec).expanduser()
    if path.exists():
        if not path.is_dir():
            raise ForceRFTError(f"--init-from {spec}: not a directory (expected a SmolVLA "
                                f"checkpoint directory with {CONFIG_FILE} and {WEIGHTS_FILE})")
        return path
    if not _is_hub_id(spec):
        raise ForceRFTError(f"--init-from {spec}: no such directory")
    from huggingface_hub import snapshot_download

    try:
        return Path(snapshot_download(spec, allow_patterns=[CONFIG_FILE, WEIGHTS_FILE]))
    except Exception as error:  # offline, unknown repository, gated, bad revision...
        raise ForceRFTError(f"--init-from {spec}: no such directory, and it could not be "
                            f"downloaded from the Hugging Face hub ({type(error).__name__}: "
                            f"{_one_line(error)})") from error


def read_source_config(directory: Path, label: str):
    """The source's SmolVLAConfig; ForceRFTError unless it is a plain SmolVLA checkpoint."""
    from lerobot.configs import PreTrainedConfig

    # Registers policy type force_smolvla, so its configs parse too and are refused by type
    # below rather than by draccus.
    import forcerft_drake.prior.configuration_force_smolvla  # noqa: F401

    config_file, weights = directory / CONFIG_FILE, directory / WEIGHTS_FILE
    if not config_file.is_file():
        raise ForceRFTError(f"--init-from {label}: no {CONFIG_FILE} (not a lerobot SmolVLA "
                            "checkpoint)")
    if not weights.is_file():
        raise ForceRFTError(f"--init-from {label}: no {WEIGHTS_FILE} (a SmolVLA checkpoint holds "
                            f"{CONFIG_FILE} and {WEIGHTS_FILE})")
    try:
        raw = json.loads(config_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ForceRFTError(f"{config_file}: unreadable ({_one_line(error)})") from error
    policy_type = raw.get("type") if isinstance(raw, dict) else None
    if policy_type is None:
        raise ForceRFTError(f"{config_file}: not a lerobot policy config (no \"type\"); "
                            f"--init-from takes a plain {SOURCE_TYPE} checkpoint")
    if policy_type == "force_smolvla":
        raise ForceRFTError(f"{config_file}: a force_smolvla checkpoint (a trained force prior), "
                            f"not a plain {SOURCE_TYPE} one; --init-from takes a plain SmolVLA "
                            "(use --resume to continue an interrupted run)")
    if policy_type != SOURCE_TYPE:
        raise ForceRFTError(f"{config_file}: policy type {policy_type!r}, not {SOURCE_TYPE!r}; "
                            f"--init-from takes a plain {SOURCE_TYPE} checkpoint")
    try:
        config = PreTrainedConfig.from_pretrained(directory)
    except Exception as error:  # draccus reports a bad field with assorted exception types
        raise ForceRFTError(f"{config_file}: invalid config ({_one_line(error)})") from error
    for field, needed in (("max_state_dim", MIN_STATE_DIM), ("max_action_dim", MIN_ACTION_DIM)):
        if getattr(config, field) < needed:
            raise ForceRFTError(f"{config_file}: {field} = {getattr(config, field)} is smaller "
                                f"than this project's {needed}-D vectors")
    return config


def _check_shapes(policy, weights: Path) -> None:
    from safetensors import safe_open

    own = policy.state_dict()
    try:
        with safe_open(str(weights), framework="pt") as file:
            shapes = {key: tuple(file.get_slice(key).get_shape()) for key in file.keys()}
    except Exception as error:  # safetensors raises its own error types for a damaged file
        raise ForceRFTError(f"{weights}: unreadable ({_one_line(error)})") from error
    wrong = [key for key in shapes if key in own and tuple(own[key].shape) != shapes[key]]
    if wrong:
        key = wrong[0]
        raise ForceRFTError(f"{weights}: {len(wrong)} tensor(s) do not fit the SmolVLA built from "
                            f"its config, e.g. {key} {shapes[key]} in the file, "
                            f"{tuple(own[key].shape)} in the model")


def adopt_source_settings(config) -> Path:
    """For a config whose ``init_from`` names a plain SmolVLA (``--policy.init_from`` of
    ``lerobot-train``): the source's directory, with the source's network and fine-tuning
    settings copied into ``config`` before the policy is built from it, as
    ``init_from.prior_config_from`` takes them. The config keeps its features, chunk size and
    optimizer settings."""
    directory = locate_source(config.init_from)
    source = read_source_config(directory, config.init_from)
    config.init_from = source_name(config.init_from)  # as train-prior records it
    for name in ARCHITECTURE_FIELDS + FINETUNING_FIELDS:
        setattr(config, name, getattr(source, name))
    config.resize_imgs_with_padding = tuple(source.resize_imgs_with_padding)
    return directory


def load_source_weights(policy, directory: Path, spec: str,
                        log: Callable[[str], None] = print):
    """Every SmolVLA tensor of the checkpoint in ``directory`` into ``policy``, whose force
    modules stay as built (gate closed); ForceRFTError if any other tensor is missing, extra or
    of another shape. Returns the policy in training mode."""
    from safetensors.torch import load_model

    use_force = any(key.startswith(FORCE_PREFIX) for key in policy.state_dict())
    weights = directory / WEIGHTS_FILE
    _check_shapes(policy, weights)
    try:
        missing, unexpected = load_model(policy, str(weights), strict=False, device="cpu")
    except (RuntimeError, OSError) as error:
        raise ForceRFTError(f"{weights}: does not fit the SmolVLA built from its config "
                            f"({_one_line(error)})") from error
    missing = sorted(key for key in missing if not key.startswith(FORCE_PREFIX))
    unexpected = [key for key in unexpected if not key.startswith(LEGACY_NORMALIZATION)]
    if missing or unexpected:
        what = (f"{len(missing)} SmolVLA tensor(s) missing, e.g. {missing[0]}" if missing
                else f"{len(unexpected)} unexpected tensor(s), e.g. {sorted(unexpected)[0]}")
        raise ForceRFTError(f"{weights}: does not fit the SmolVLA built from its config ({what})")
    fresh = [key for key in policy.state_dict() if key.startswith(FORCE_PREFIX)]
    loaded = len(policy.state_dict()) - len(fresh)
    kind = "force prior" if use_force else "SmolVLA-SFT prior"
    log(f"initialized the {kind} from {spec}: {loaded} SmolVLA tensors loaded"
        + (f", {len(fresh)} force tensors fresh (gate closed)" if use_force else ""))
    return policy.train()
