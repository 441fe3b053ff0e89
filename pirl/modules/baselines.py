"""Baselines for the advantage besides the physicist: a learned critic and zero."""

from __future__ import annotations

import torch
from torch import nn
from torchrl.modules import MLP, ValueOperator

from pirl.modules.actor import ACTIVATIONS, SwimmerFeatures
from pirl.physics.config import FlowConfig


class _CriticNet(nn.Module):
    def __init__(self, features: SwimmerFeatures, mlp: nn.Module):
        super().__init__()
        self.features, self.mlp = features, mlp

    def forward(self, observation: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.features(observation, time))


def mlp_critic(config: FlowConfig, hidden: list[int] | tuple[int, ...] = (64, 64), activation: str = "tanh"):
    """An MLP ``ValueOperator`` over the swimmer features and the time to go."""
    features = SwimmerFeatures(config, observe_time=True)
    mlp = MLP(
        in_features=features.size, out_features=1, num_cells=list(hidden), activation_class=ACTIVATIONS[activation]
    )
    return ValueOperator(_CriticNet(features, mlp), in_keys=["observation", "time"])


class _Zero(nn.Module):
    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(observation[..., :1])


def zero_value() -> ValueOperator:
    """V ≡ 0 (no parameters): with GAE λ = 1 the advantage is the return-to-go."""
    return ValueOperator(_Zero(), in_keys=["observation"])
