"""lerobot plugin of the force-conditioned SmolVLA prior, policy type ``force_smolvla`` (R6).

lerobot's scripts (``lerobot-train``, ``lerobot-eval``, ``lerobot-record``, the async
``robot_client``) call ``lerobot.utils.import_utils.register_third_party_plugins()``, which
imports every installed *distribution* whose name starts with ``lerobot_policy_`` under that
name. This package is that import: it lives in the ``forcerft_drake`` distribution, and the
one-line distribution in ``plugins/lerobot_policy_force_smolvla`` (installed by
``scripts/setup.sh``) carries the name lerobot looks for.

Importing it registers, the ordinary way:
- ``ForceSmolVLAConfig`` as policy type ``force_smolvla`` (``PreTrainedConfig`` registry), from
  which lerobot finds the policy (``get_policy_class``: ``modeling_force_smolvla``) and the
  processors (``make_pre_post_processors``: ``processor_force_smolvla``) by its naming
  convention;
- the prior's processor steps (``forcerft_*`` in ``ProcessorStepRegistry``), which a saved
  ``policy_preprocessor.json`` names.
"""

import importlib

from forcerft_drake.prior.configuration_force_smolvla import WRENCH_KEY, ForceSmolVLAConfig

POLICY_TYPE = "force_smolvla"

_LAZY = {
    "ForceSmolVLAPolicy": "forcerft_drake.prior.modeling_force_smolvla",
    "make_force_smolvla_pre_post_processors": "forcerft_drake.prior.processor_force_smolvla",
}

__all__ = ["POLICY_TYPE", "WRENCH_KEY", "ForceSmolVLAConfig", *_LAZY]


def __getattr__(name: str):
    # The policy and processor modules build models and pipelines; lerobot imports them itself
    # when it needs them, so a plain plugin import stays a config import.
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_LAZY[name]), name)
