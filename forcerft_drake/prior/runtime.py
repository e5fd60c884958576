"""The trained prior as the MotionPrior's policy callable (R5, R8)."""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from forcerft_drake.prior.demo_data import (
    IMAGE_KEYS,
    STATE_KEY,
    WRENCH_KEY,
    PriorStats,
)

CAMERA_KEYS = dict(zip(("camera_ext", "camera_wrist"), IMAGE_KEYS, strict=True))


class PriorPolicy:
    """``policy(observation) -> (50, 7)`` actions normalized relative to the observation's
    state (R3, R5): normalizes state and wrench with the frozen statistics (R2), runs the
    flow-matching decoder (10 Euler steps, R7) and returns the first 7 action coordinates.

    ``noise_scale`` scales the decoder's initial noise x_1 ~ N(0, I) (scenario key
    ``prior.noise_scale``). 1 is SmolVLA's sampler and draws the very same noise; 0 starts
    every chunk from x_1 = 0, the flow's deterministic path (a deviation, docs/prior.md)."""

    def __init__(self, checkpoint: str | Path, noise_scale: float = 1.0):
        from forcerft_drake.prior.factory import load_policy
        from forcerft_drake.prior.modeling_force_smolvla import enable_cached_denoising

        self.checkpoint = Path(checkpoint)
        self.noise_scale = float(noise_scale)
        self.stats = PriorStats.load(self.checkpoint)
        self.policy = load_policy(self.checkpoint)
        # The force prior's model always decodes this way; lerobot's plain SmolVLA (the SFT
        # baseline) otherwise decodes uncached, to the same chunks but slower.
        enable_cached_denoising(self.policy.model)
        self.uses_force = self.policy.config.type == "force_smolvla"
        self.image_size = tuple(self.policy.config.input_features[IMAGE_KEYS[0]].shape[1:])
        self._decoding = threading.Lock()

    def reset(self, seed: int) -> None:
        """Seed the decoder's noise so that an episode is reproducible."""
        torch.manual_seed(seed)

    def raw_batch(self, observation: dict) -> dict:
        batch = {}
        for camera, key in CAMERA_KEYS.items():
            image = np.asarray(observation["images"][camera])
            batch[key] = torch.from_numpy(np.ascontiguousarray(
                image.transpose(2, 0, 1)))[None].float() / 255.0
        batch[STATE_KEY] = torch.as_tensor(
            self.stats.normalize_state(observation["tcp_state"]), dtype=torch.float32)[None]
        batch[WRENCH_KEY] = torch.as_tensor(
            self.stats.normalize_wrench(observation["wrench"]), dtype=torch.float32)[None]
        batch["task"] = [observation.get("instruction") or self.stats.instruction]
        return batch

    def prepare(self, observation: dict) -> Callable[[], np.ndarray]:
        """Draw the chunk's initial noise now, in the caller's thread, and return its
        decoding, which may run in another thread (``MotionPrior`` overlaps it with the
        simulation). Only the draw touches the random stream, so the stream is consumed in
        the same order wherever and whenever the decoding runs, and a seeded episode stays
        bit-identical. The draw is SmolVLA's own ``sample_noise`` (torch.normal, float32)."""
        config = self.policy.config
        noise = scaled_noise(self.noise_scale, config.chunk_size, config.max_action_dim)
        return functools.partial(self._decode, observation, noise)

    def __call__(self, observation: dict) -> np.ndarray:
        return self.prepare(observation)()

    def _decode(self, observation: dict, noise: torch.Tensor) -> np.ndarray:
        from forcerft_drake.prior.processor_force_smolvla import prepare_batch

        # One decoding at a time: the cached denoising keeps a chunk's prefix on the model.
        with self._decoding, torch.inference_mode():
            chunk = self.policy.predict_action_chunk(
                prepare_batch(self.policy, self.raw_batch(observation)), noise=noise)
        return chunk[0, :, :7].double().numpy()


def scaled_noise(scale: float, chunk_size: int, max_action_dim: int) -> torch.Tensor:
    """The decoder's initial noise for ``noise_scale``: SmolVLA's draw (``sample_noise``),
    scaled, so that every scale consumes the same random stream."""
    noise = torch.normal(mean=0.0, std=1.0, size=(1, chunk_size, max_action_dim),
                         dtype=torch.float32)
    return noise if scale == 1.0 else noise * scale


@functools.cache
def load_prior(checkpoint: str, noise_scale: float = 1.0) -> PriorPolicy:
    """One loaded prior per checkpoint, noise scale and process (episodes of an evaluation
    share it)."""
    return PriorPolicy(checkpoint, noise_scale)
