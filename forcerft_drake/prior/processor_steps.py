"""The prior's own lerobot processor steps: the wrap-safe state input (R2, R3), the batch
dimension of the wrench and the relative action chunk of training batches (R3, R5).

lerobot has no step that re-expresses an orientation relative to a fixed reference with wrapped
angles (its ``RelativeActionsProcessorStep`` subtracts the state from actions, unwrapped), and
its ``AddBatchDimensionProcessorStep`` batches only the state, the environment state and the
images, not the force prior's ``observation.wrench``. A LeRobotDataset's ``action`` is the
absolute target, while the prior learns chunks relative to the request state with R3's wrapped
RPY difference (``RelativeActionStep``; lerobot's ``RelativeActionsProcessorStep`` subtracts
without wrapping), which is what lets ``lerobot-train`` train it on a plain dataset. The steps
are registered with lerobot's ``ProcessorStepRegistry``, so a saved pipeline names them and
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
from lerobot.lerobot_types import EnvTransition, TransitionKey
from lerobot.processor import ObservationProcessorStep, ProcessorStep, ProcessorStepRegistry
from lerobot.utils.constants import OBS_STATE

from forcerft_drake.actions import ACTION_SIZE, TOOL_DOWN, relative

TOOL_DOWN_STEP = "forcerft_tool_down_state"
BATCH_KEYS_STEP = "forcerft_batch_keys"
RELATIVE_ACTION_STEP = "forcerft_relative_action"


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


@ProcessorStepRegistry.register(name=RELATIVE_ACTION_STEP)
@dataclass
class RelativeActionStep(ProcessorStep):
    """``action`` <- ``action ⊖ observation.state`` with R3's operator (``actions.relative``):
    every slot of a (B, H, 7) chunk of absolute targets relative to the frame's measured state,
    the request state of R3/R5; the gripper entry stays absolute. A transition without an action
    (inference) passes unchanged.

    It reads the physical state, so it runs before ``ToolDownStateProcessorStep`` replaces it.
    The difference is returned in float64, so the normalizer after it works on float64 as
    ``forcerft train-prior`` does (``DeviceProcessorStep`` casts to float32 at the end).
    """

    state_key: str = OBS_STATE

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        action = transition.get(TransitionKey.ACTION)
        if action is None:
            return transition
        observation = transition.get(TransitionKey.OBSERVATION) or {}
        if self.state_key not in observation:
            raise ValueError(f"a relative action needs {self.state_key!r} in the observation")
        action = torch.as_tensor(action)
        state = torch.as_tensor(observation[self.state_key])
        if action.shape[-1:] != (ACTION_SIZE,) or state.shape[-1:] != (ACTION_SIZE,):
            raise ValueError(f"action and {self.state_key} must end in {ACTION_SIZE} entries, got "
                             f"{tuple(action.shape)} and {tuple(state.shape)}")
        if action.ndim == state.ndim + 1:  # a chunk: the same request state for every slot
            state = state.unsqueeze(-2)
        if action.ndim != state.ndim:
            raise ValueError(f"action {tuple(action.shape)} does not fit {self.state_key} "
                             f"{tuple(observation[self.state_key].shape)}")
        delta = relative(action.detach().cpu().double().numpy(),
                         state.detach().cpu().double().numpy())
        transition = transition.copy()
        transition[TransitionKey.ACTION] = torch.from_numpy(delta).to(action.device)
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"state_key": self.state_key}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features  # same key, same shape
