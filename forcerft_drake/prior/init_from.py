"""Starting the prior from a real SmolVLA checkpoint (``forcerft train-prior --init-from``).

The source is a plain lerobot SmolVLA checkpoint (``config.json`` of type ``smolvla`` and
``model.safetensors``): a local directory, or a Hugging Face hub id such as
``lerobot/smolvla_base``, fetched with ``huggingface_hub.snapshot_download`` (lerobot's own
download path; it needs the internet, or the hub cache).

The new prior's config takes the SmolVLA network from the source (``ARCHITECTURE_FIELDS``:
backbone, layer counts, action expert, padding sizes, image resize, tokenizer length...) and its
fine-tuning switches (``FINETUNING_FIELDS``: with a pretrained SmolVLA, lerobot's defaults freeze
the vision encoder and train the action expert only). Everything else is this project's
(``make_prior_config``): the two cameras, the 7-D state, the 6-D wrench (force prior), the 7-D
action, IDENTITY normalization, H = 50 and 10 Euler steps (R5, R7) and the R7 optimizer presets.

Every SmolVLA weight has a shape that depends only on the architecture: the state and action
projections act on vectors padded with zeros to ``max_state_dim`` / ``max_action_dim``
(lerobot's ``pad_vector``), whatever the source's feature sizes. So every SmolVLA tensor of the
source loads, exactly; a 7-D state meets the columns the source used for its state plus one more
(a 6-D source's seventh column saw only zero padding). Only the force modules (``model.force_*``:
wrench encoder, fusion, MoE, gated cross-attention) start fresh, with the gate closed
(tanh(alpha) = 0, ``force_gate_init``), so the new force prior decodes bit for bit like the
source SmolVLA on the same observation and noise until SFT opens the gate.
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

    # Importing the factory registers policy type force_smolvla, so its configs parse too and
    # are refused by type below rather than by draccus.
    import forcerft_drake.prior.factory  # noqa: F401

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


def prior_config_from(source, use_force: bool):
    """This project's prior config (``make_prior_config``) with the source's SmolVLA network and
    fine-tuning switches."""
    from forcerft_drake.prior.factory import make_prior_config

    overrides = {name: getattr(source, name) for name in ARCHITECTURE_FIELDS + FINETUNING_FIELDS}
    overrides["resize_imgs_with_padding"] = tuple(source.resize_imgs_with_padding)
    backbone = overrides.pop("vlm_model_name")
    try:
        return make_prior_config(use_force=use_force, backbone=backbone, **overrides)
    except ValueError as error:
        raise ForceRFTError(f"the source's SmolVLA settings do not make a valid prior config "
                            f"({_one_line(error)})") from error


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


def init_from_smolvla(spec: str, use_force: bool = True, log: Callable[[str], None] = print):
    """A prior (ForceSmolVLA, or plain SmolVLA with ``use_force=False``) in training mode, with
    every SmolVLA weight loaded from the checkpoint ``spec`` and fresh force modules (gate
    closed). Builds the model under the caller's torch RNG (train_prior seeds it)."""
    from safetensors.torch import load_model

    from forcerft_drake.prior.factory import make_policy

    directory = locate_source(spec)
    source = read_source_config(directory, spec)
    config = prior_config_from(source, use_force)
    try:
        policy = make_policy(config)
    except ValueError as error:  # features the policy cannot take (validate_features)
        raise ForceRFTError(f"--init-from {spec}: {_one_line(error)}") from error
    except OSError as error:  # transformers could not load the backbone (e.g. hub offline)
        raise ForceRFTError(f"--init-from {spec}: cannot load backbone {config.vlm_model_name!r} "
                            f"({_one_line(error)})") from error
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
