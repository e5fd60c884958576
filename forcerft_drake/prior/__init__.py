"""The motion prior (R5-R8): lerobot's SmolVLA and its force-conditioned subclass, on a tiny local
SmolVLM2-style backbone.

The names below load on first use: importing lerobot and transformers takes seconds, and light
modules of this package (demonstration data, the backbone paths) should not pay for it.
Importing ``forcerft_drake.prior.factory`` or ``configuration_force_smolvla`` (which any of the
policy names does) registers policy type ``force_smolvla`` with lerobot.
"""

import importlib

_EXPORTS = {
    "TINY_BACKBONE": "backbone",
    "build_tiny_backbone": "backbone",
    "resolve_backbone": "backbone",
    "WRENCH_KEY": "configuration_force_smolvla",
    "ForceSmolVLAConfig": "configuration_force_smolvla",
    "ACTION_KEY": "factory",
    "IMAGE_KEYS": "factory",
    "STATE_KEY": "factory",
    "load_policy": "factory",
    "make_policy": "factory",
    "make_prior_config": "factory",
    "save_policy": "factory",
    "ForceSmolVLAPolicy": "modeling_force_smolvla",
    "prepare_batch": "processor_force_smolvla",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
