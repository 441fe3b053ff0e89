"""Prescribed control (``agent=pc``): the constant gain a = φ s, nothing learned."""

from __future__ import annotations

from dataclasses import dataclass

from pirl.agents.base import Agent, AgentConfig, register_agent
from pirl.agents.baselines import flow_optimal_gain
from pirl.modules.policies import prescribed_control
from pirl.physics.config import check_action_gain


@dataclass
class PrescribedAgentConfig(AgentConfig):
    """Prescribed control a = φ s at a fixed gain (``phi: null`` is the flow's φ*)."""

    name: str = "pc"
    #: the gain φ (null: the flow's φ*)
    phi: float | None = None

    def validate(self, prefix: str = "agent") -> PrescribedAgentConfig:
        if self.phi is not None:
            check_action_gain(f"{prefix}.phi", self.phi)
        return super().validate(prefix)


@register_agent
class PrescribedControl(Agent):
    """The constant gain ``agent.phi`` (null: the flow's φ*)."""

    config_class = PrescribedAgentConfig
    baselines = ("physicist",)
    baselines_reason = "learns nothing, so baseline={baseline} has nothing to train"

    @property
    def phi(self) -> float:
        phi = self.cfg.agent.phi
        return flow_optimal_gain(self.flow) if phi is None else float(phi)

    def check(self) -> None:
        if self.cfg.agent.phi is None:  # an explicit agent.phi is checked by its schema
            check_action_gain("agent.phi (null: the phi*)", self.phi)

    joins_populations = True

    def policy(self, trained=None, cache_dir=None):
        return prescribed_control(self.flow, self.phi)

    @classmethod
    def population_policy(cls, agents, rows, actor=None):
        """Each member's gain on its rows."""
        return prescribed_control(agents[0].flow, [a.phi for a in agents for _ in range(rows)])
