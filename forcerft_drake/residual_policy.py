"""The residual actor network (R15, R16): what inference needs, below both the ResidualActor
system that runs it and the learner that trains it (the critics are in ``rl.networks``)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from forcerft_drake.residual_features import ACTOR_INPUT_DIM

HIDDEN = 256


def mlp(input_dim: int, output_dim: int, hidden: int = HIDDEN) -> nn.Sequential:
    """2 x 256 SiLU (R15, R19)."""
    return nn.Sequential(nn.Linear(input_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden),
                         nn.SiLU(), nn.Linear(hidden, output_dim))


class ResidualPolicyNet(nn.Module):
    """pi_omega(z) = c_res * tanh(f_omega(z)) (R15) with a zero-initialized output layer, so
    the initial proposals equal the prior's."""

    def __init__(self, c_res: float, input_dim: int = ACTOR_INPUT_DIM, hidden: int = HIDDEN):
        super().__init__()
        if not c_res > 0:
            raise ValueError("c_res must be positive")
        self.c_res = float(c_res)
        self.body = mlp(input_dim, 6, hidden)
        nn.init.zeros_(self.body[-1].weight)
        nn.init.zeros_(self.body[-1].bias)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.c_res * torch.tanh(self.body(z))


def infer_residual(network: ResidualPolicyNet, z: np.ndarray) -> np.ndarray:
    """pi(z_n) for one decision, as float64 (the network runs in float32)."""
    with torch.inference_mode():
        out = network(torch.as_tensor(z, dtype=torch.float32)[None])[0]
    return out.double().numpy()
