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
action, the normalization map, H = 50 and 10 Euler steps (R5, R7) and the R7 optimizer
presets.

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

from collections.abc import Callable

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.smolvla_source import (  # noqa: F401 (this module's API too)
    ARCHITECTURE_FIELDS,
    FINETUNING_FIELDS,
    FORCE_PREFIX,
    LEGACY_NORMALIZATION,
    _one_line,
    adopt_source_settings,
    load_source_weights,
    locate_source,
    read_source_config,
    source_name,
)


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


def init_from_smolvla(spec: str, use_force: bool = True, log: Callable[[str], None] = print):
    """A prior (ForceSmolVLA, or plain SmolVLA with ``use_force=False``) in training mode, with
    every SmolVLA weight loaded from the checkpoint ``spec`` and fresh force modules (gate
    closed). Builds the model under the caller's torch RNG (train_prior seeds it)."""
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
    if hasattr(policy.config, "init_from"):
        # The checkpoint says where it started, as lerobot-train's --policy.init_from does;
        # loading it never reads the source again (modeling_force_smolvla.loading_checkpoint).
        policy.config.init_from = source_name(spec)
    return load_source_weights(policy, directory, spec, log)
