"""The prior's own lerobot processor steps: the wrap-safe state input (R2, R3) and the batch
dimension of the wrench.

lerobot has no step that re-expresses an orientation relative to a fixed reference with wrapped
angles (its ``RelativeActionsProcessorStep`` subtracts the state from actions, unwrapped), and
its ``AddBatchDimensionProcessorStep`` batches only the state, the environment state and the
images, not the force prior's ``observation.wrench``. Both steps are registered with
lerobot's ``ProcessorStepRegistry``, so a saved pipeline names them and
``PolicyProcessorPipeline.from_pretrained`` rebuilds them once this module is imported. Importing
``forcerft_drake.prior.configuration_force_smolvla`` (which loading a ``force_smolvla`` config
needs anyway) or ``forcerft_drake.prior.factory`` imports it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry
from lerobot.utils.constants import OBS_STATE

from forcerft_drake.actions import ACTION_SIZE, TOOL_DOWN, relative

TOOL_DOWN_STEP = "forcerft_tool_down_state"
BATCH_KEYS_STEP = "forcerft_batch_keys"


@ProcessorStepRegistry.register(name=BATCH_KEYS_STEP)
@dataclass
class AddBatchDimensionToKeysStep(ObservationProcessorStep):
    """A leading batch axis for the 1-D observation vectors of ``keys``, as lerobot's batch step
    gives ``observation.state``; a batched vector passes unchanged."""

    keys: list[str] = field(default_factory=list)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        observation = dict(observation)
        for key in self.keys:
            value = observation.get(key)
            if isinstance(value, torch.Tensor) and value.dim() == 1:
                observation[key] = value.unsqueeze(0)
        return observation

    def get_config(self) -> dict[str, Any]:
        return {"keys": list(self.keys)}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@ProcessorStepRegistry.register(name=TOOL_DOWN_STEP)
@dataclass
class ToolDownStateProcessorStep(ObservationProcessorStep):
    """``observation.state`` <- ``state ⊖ reference`` with R3's operator (``actions.relative``),
    the input ``PriorStats`` describes when its orientation is "tool_down" (R2).

    The reference is stored in the step's config (default: ``actions.TOOL_DOWN``), so the saved
    pipeline says what it subtracts. The difference is taken in float64 and returned in the
    input's dtype: a float64 state keeps the roll's precision at the ±π seam, where a float32
    value is already ~1e-7 rad off, which the ~0.01 rad roll std turns into ~1e-5 units.
    """

    state_key: str = OBS_STATE
    reference: list[float] = field(default_factory=lambda: TOOL_DOWN.tolist())

    def __post_init__(self):
        reference = np.asarray(self.reference, dtype=float)
        if reference.shape != (ACTION_SIZE,) or not np.all(np.isfinite(reference)):
            raise ValueError(f"reference must be {ACTION_SIZE} finite numbers, got "
                             f"{self.reference!r}")
        self.reference = reference.tolist()

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        if self.state_key not in observation:
            raise ValueError(f"observation has no {self.state_key!r}")
        state = torch.as_tensor(observation[self.state_key])
        if state.shape[-1:] != (ACTION_SIZE,):
            raise ValueError(f"{self.state_key} must end in {ACTION_SIZE} entries, got "
                             f"{tuple(state.shape)}")
        features = relative(state.detach().cpu().double().numpy(), self.reference)
        dtype = state.dtype if state.is_floating_point() else torch.float64
        observation = dict(observation)
        observation[self.state_key] = torch.from_numpy(features).to(device=state.device,
                                                                    dtype=dtype)
        return observation

    def get_config(self) -> dict[str, Any]:
        return {"state_key": self.state_key, "reference": list(self.reference)}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features  # same key, same shape
