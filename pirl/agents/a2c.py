"""Advantage actor-critic (``agent=a2c``): TorchRL's ``A2CLoss``. With
``baseline=physicist`` it is the paper's actor-physicist
(:class:`~pirl.objectives.ActorPhysicistLoss`)."""

from __future__ import annotations

from dataclasses import dataclass

from torchrl.objectives import A2CLoss

from pirl.agents.actor_critic import ActorCriticAgent, ActorCriticConfig
from pirl.agents.base import register_agent
from pirl.objectives import ActorPhysicistLoss
from pirl.validation import check_int


@dataclass
class A2CAgentConfig(ActorCriticConfig):
    """Advantage actor-critic (TorchRL ``A2CLoss``); ``baseline`` picks the critic."""

    name: str = "a2c"
    #: gradient steps on each collected batch
    updates_per_batch: int = 1

    def validate(self, prefix: str = "agent") -> A2CAgentConfig:
        check_int(f"{prefix}.updates_per_batch", self.updates_per_batch, low=1, high=1000)
        return super().validate(prefix)


@register_agent
class A2C(ActorCriticAgent):
    """``agent.updates_per_batch`` gradient steps on each whole batch."""

    config_class = A2CAgentConfig
    loss_class = A2CLoss
    physicist_loss_class = ActorPhysicistLoss
    critic_off = None  # A2CLoss: None switches the critic loss off

    def minibatches(self, frames, generator=None):
        return [slice(None)] * self.cfg.agent.updates_per_batch
