"""Configuration of the force-conditioned SmolVLA prior (R6, R7).

``ForceSmolVLAConfig`` is lerobot's ``SmolVLAConfig`` plus the force-fusion hyperparameters; it is
registered as policy type ``force_smolvla``, so ``PreTrainedConfig.from_pretrained`` and
``lerobot.policies.factory.get_policy_class("force_smolvla")`` find it (the latter by lerobot's
naming convention: ``modeling_force_smolvla.ForceSmolVLAPolicy`` next to this module).
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import FeatureType, PreTrainedConfig
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

# Registers the prior's processor steps with lerobot: a checkpoint's saved pipeline names them,
# so whoever can load a force_smolvla config can load its processors too (R2, R3).
from forcerft_drake.prior import processor_steps  # noqa: F401

WRENCH_KEY = "observation.wrench"
# The attribute of a config on which a prior's frozen statistics (demo_data.PriorStats) wait for
# the policy's save_pretrained, which writes them as forcerft_prior.json (R2, R3): set by the
# processor factory hook under lerobot-train and by from_pretrained of a forcerft checkpoint.
PRIOR_STATS_ATTRIBUTE = "_forcerft_prior_stats"


@PreTrainedConfig.register_subclass("force_smolvla")
@dataclass
class ForceSmolVLAConfig(SmolVLAConfig):
    """SmolVLA with wrench fusion and gated cross-attention in the action expert (R6).

    The wrench ``w_i`` is the input feature ``observation.wrench`` (STATE, shape
    ``(wrench_dim,)``). ``phi_w`` maps it to one token of width ``force_fusion_dim``; the fusion
    ``F_MoE`` (one self-attention block with a sparse top-``force_top_k`` mixture of
    ``force_num_experts`` FFN experts) runs at that width over the projected prefix features P_i
    plus that token. ``force_gate_init`` is alpha at initialization: 0 makes tanh(alpha) = 0, so
    an untrained force prior decodes exactly like plain SmolVLA. ``L_route`` (R7) =
    ``route_balance_weight`` * Switch load-balancing loss + ``route_z_weight`` * router z-loss.
    """

    wrench_dim: int = 6
    force_fusion_dim: int = 64
    force_fusion_heads: int = 4
    force_num_experts: int = 4
    force_top_k: int = 1
    force_expert_hidden_multiplier: int = 2
    force_cross_heads: int = 4
    force_gate_init: float = 0.0
    route_balance_weight: float = 0.01
    route_z_weight: float = 0.001
    # A plain lerobot SmolVLA checkpoint (a directory or a hub id such as lerobot/smolvla_base)
    # whose network settings and weights a fresh policy starts from, the force modules fresh with
    # the gate closed (prior/init_from.py); so ``lerobot-train --policy.type=force_smolvla
    # --policy.init_from=lerobot/smolvla_base`` fine-tunes the force prior from it. Loading a
    # checkpoint of this type does not read it again.
    init_from: str | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.wrench_dim <= 0:
            raise ValueError(f"wrench_dim must be positive, got {self.wrench_dim}")
        if not 1 <= self.force_top_k <= self.force_num_experts:
            raise ValueError(f"force_top_k must be in [1, force_num_experts="
                             f"{self.force_num_experts}], got {self.force_top_k}")
        for heads_name in ("force_fusion_heads", "force_cross_heads"):
            heads = getattr(self, heads_name)
            if heads <= 0 or self.force_fusion_dim % heads:
                raise ValueError(f"force_fusion_dim {self.force_fusion_dim} must be divisible by "
                                 f"{heads_name}={heads}")
        if self.route_balance_weight < 0 or self.route_z_weight < 0:
            raise ValueError("routing regularizer weights must be non-negative")

    def validate_features(self) -> None:
        super().validate_features()
        feature = self.input_features.get(WRENCH_KEY)
        if feature is None:
            raise ValueError(f"force_smolvla needs the input feature {WRENCH_KEY!r}")
        if feature.type is not FeatureType.STATE or tuple(feature.shape) != (self.wrench_dim,):
            raise ValueError(f"{WRENCH_KEY} must be a STATE feature of shape ({self.wrench_dim},), "
                             f"got {feature.type.value} {tuple(feature.shape)}")
