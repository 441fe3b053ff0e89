"""Clipped PPO (``agent=ppo``): TorchRL's ``ClipPPOLoss``; with ``baseline=physicist``,
PPO with the physicist as its fixed critic (:class:`~pirl.objectives.PhysicistPPOLoss`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torchrl.objectives import ClipPPOLoss

from pirl.agents.a2c import A2CAgentConfig
from pirl.agents.actor_critic import ActorCriticAgent
from pirl.agents.base import register_agent
from pirl.objectives import PhysicistPPOLoss
from pirl.validation import check_int, check_real


@dataclass
class PPOAgentConfig(A2CAgentConfig):
    """Clipped PPO (TorchRL ``ClipPPOLoss``)."""

    name: str = "ppo"
    #: the clip range ε of the probability ratio
    clip_epsilon: float = 0.2
    #: passes over each collected batch
    epochs: int = 4
    #: minibatches per pass
    minibatches: int = 4

    def validate(self, prefix: str = "agent") -> PPOAgentConfig:
        check_real(f"{prefix}.clip_epsilon", self.clip_epsilon, low=0.0, high=1.0, low_open=True)
        check_int(f"{prefix}.epochs", self.epochs, low=1, high=1000)
        check_int(f"{prefix}.minibatches", self.minibatches, low=1, high=1_000_000)
        return super().validate(prefix)


@register_agent
class PPO(ActorCriticAgent):
    """``agent.epochs`` passes over each batch in ``agent.minibatches`` random minibatches."""

    config_class = PPOAgentConfig
    loss_class = ClipPPOLoss
    physicist_loss_class = PhysicistPPOLoss
    critic_off = 0.0  # ClipPPOLoss: None would mean 1.0
    writes_log_prob = True
    loss_options = ActorCriticAgent.loss_options | {"normalize_advantage"}

    def check(self) -> None:
        super().check()
        check_int("agent.minibatches", self.cfg.agent.minibatches, low=1, high=self.cfg.collector.num_envs)

    def loss_kwargs(self) -> dict:
        agent = self.cfg.agent
        return super().loss_kwargs() | {
            "clip_epsilon": float(agent.clip_epsilon),
            "normalize_advantage": bool(self.cfg.loss.normalize_advantage),
        }

    def minibatches(self, frames, generator=None):
        agent = self.cfg.agent
        schedule = [torch.randperm(frames, generator=generator).chunk(agent.minibatches) for _ in range(agent.epochs)]
        return [idx for epoch in schedule for idx in epoch]
