"""The learning-only networks: the twin critics (R19). The actor network that inference
needs too is ``forcerft_drake.residual_policy``."""

from __future__ import annotations

import torch
from torch import nn

from forcerft_drake.residual_features import ACTOR_INPUT_DIM
from forcerft_drake.residual_policy import mlp


class Critic(nn.Module):
    """Q(xi, delta), xi = [z, b_g] (R19): 2 x 256 SiLU, zero initial weights on the residual
    input so that at first the value does not depend on the proposal."""

    def __init__(self, context_dim: int = ACTOR_INPUT_DIM + 1, residual_dim: int = 6):
        super().__init__()
        self.context_dim = context_dim
        self.body = mlp(context_dim + residual_dim, 1)
        with torch.no_grad():
            self.body[0].weight[:, context_dim:] = 0.0

    def forward(self, xi: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        return self.body(torch.cat([xi, delta], dim=-1)).squeeze(-1)
