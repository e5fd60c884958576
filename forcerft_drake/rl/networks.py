"""The residual actor network (R15, R16)."""

from __future__ import annotations

import torch
from torch import nn

STATE_DIM, WRENCH_DIM, BASE_DIM = 7, 6, 6
ACTOR_INPUT_DIM = STATE_DIM + 2 * WRENCH_DIM + BASE_DIM  # z_n = [s, w, dw, b] (R13)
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
