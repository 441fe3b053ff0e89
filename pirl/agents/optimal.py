"""The known optimum (``agent=optimal``): a = P(t) s with the Riccati gain P of white BK."""

from __future__ import annotations

from dataclasses import dataclass

from pirl.agents.base import Agent, AgentConfig, register_agent
from pirl.modules.policies import optimal_control


@dataclass
class OptimalAgentConfig(AgentConfig):
    """The optimal linear control of white BK, a = P(t) s (Riccati)."""

    name: str = "optimal"


@register_agent
class OptimalControl(Agent):
    """The Riccati control of a flow whose optimum is known (white BK)."""

    config_class = OptimalAgentConfig
    baselines = ("physicist",)
    baselines_reason = "learns nothing, so baseline={baseline} has nothing to train"
    needs_known_optimum = True

    @property
    def phi(self) -> None:
        return None

    joins_populations = True

    def policy(self, trained=None, cache_dir=None):
        return optimal_control(self.flow)

    @classmethod
    def population_policy(cls, agents, rows, actor=None):
        return optimal_control(agents[0].flow)
