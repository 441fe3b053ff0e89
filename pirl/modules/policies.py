"""Policies that need no training: prescribed control and the BK optimum."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from pirl.physics import theory
from pirl.physics.config import ACTION_BOUND, FlowConfig, check_action_gain
from pirl.physics.flows.registry import check_known_optimum


class _GainToAction(nn.Module):
    """Turn a gain [..., 1] into the env's action: the gain itself, or φ s in vector mode."""

    def __init__(self, config: FlowConfig):
        super().__init__()
        self.vector = config.action_mode == "vector"
        self.dim = config.dim

    def action(self, gain: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
        if self.vector:
            return (gain * observation[..., : self.dim]).clamp(-ACTION_BOUND, ACTION_BOUND)
        return gain


class _PrescribedGain(_GainToAction):
    def __init__(self, config: FlowConfig, phi: torch.Tensor):
        super().__init__(config)
        self.register_buffer("phi", phi.unsqueeze(-1) if phi.ndim else phi)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        gain = self.phi.to(observation.dtype).expand(*observation.shape[:-1], 1)
        return self.action(gain, observation)


class _RiccatiGain(_GainToAction):
    def __init__(self, config: FlowConfig):
        super().__init__(config)
        self.horizon = config.horizon
        self.beta, self.nu = config.beta, config.nu
        self.dtilde = theory.dtilde(config.D, config.dim)

    def forward(self, observation: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        tau = (self.horizon - time.to(torch.float64)).clamp_min(0.0)
        gain = theory.riccati_gain(tau, self.beta, self.nu, self.dtilde).to(observation.dtype)
        return self.action(gain.clamp(-ACTION_BOUND, ACTION_BOUND), observation)


def prescribed_control(config: FlowConfig, phi: float | Sequence[float] | torch.Tensor) -> TensorDictModule:
    """The constant gain φ (force φ s), as a TorchRL policy; a sequence or tensor [N]
    gives one gain per env of a batch [..., N]."""
    if isinstance(phi, (Sequence, torch.Tensor)):
        gains = torch.as_tensor(phi, dtype=torch.float32)
        for i, gain in enumerate(gains.flatten().tolist()):
            check_action_gain(f"agent.phi[{i}]", gain)
    else:
        gains = torch.tensor(check_action_gain("agent.phi", phi), dtype=torch.float32)
    return TensorDictModule(_PrescribedGain(config, gains), in_keys=["observation"], out_keys=["action"])


def optimal_control(config: FlowConfig) -> TensorDictModule:
    """The optimal linear control a = P(t) s of white BK (Riccati gain), as a policy."""
    check_known_optimum(config, who="optimal_control")
    return TensorDictModule(_RiccatiGain(config), in_keys=["observation", "time"], out_keys=["action"])
