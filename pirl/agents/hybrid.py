"""The paper's hybrid (``agent=hybrid``): the actor-physicist's actor, falling back to
prescribed control while the mean physicist advantage of the last steps is poor
(:class:`~pirl.modules.hybrid.HybridPolicy`). It trains as ``agent=a2c`` does."""

from __future__ import annotations

from dataclasses import dataclass

from pirl.agents.a2c import A2C, A2CAgentConfig
from pirl.agents.base import register_agent
from pirl.modules.hybrid import HybridPolicy
from pirl.modules.policies import prescribed_control
from pirl.physics.config import check_action_gain
from pirl.validation import check_int, check_real


@dataclass
class HybridAgentConfig(A2CAgentConfig):
    """The trained actor with a fallback to fixed-φ control while the mean physicist
    advantage over the last ``window`` steps is below ``threshold``."""

    name: str = "hybrid"
    #: the n of "the mean advantage over the last n steps"
    window: int = 10
    #: fall back while that mean is below it
    threshold: float = 0.0
    #: fallback gain; null is the baseline's φ
    phi: float | None = None

    def validate(self, prefix: str = "agent") -> HybridAgentConfig:
        check_int(f"{prefix}.window", self.window, low=1, high=1_000_000)
        check_real(f"{prefix}.threshold", self.threshold)
        if self.phi is not None:
            check_action_gain(f"{prefix}.phi", self.phi)
        return super().validate(prefix)


@register_agent
class Hybrid(A2C):
    """A2C's training; evaluated as the actor with the fixed-φ fallback."""

    config_class = HybridAgentConfig
    baselines = ("physicist",)
    baselines_reason = "needs the physicist's advantage"

    @classmethod
    def loads_checkpoints_of(cls) -> tuple[str, ...]:
        """The hybrid evaluates the actor-physicist's actor (it trains as ``agent=a2c``)."""
        return ("a2c", cls.option())

    def fallback_gain(self) -> float:
        """The fixed-φ control: ``agent.phi``, null → the baseline's φ."""
        return self.baseline.phi if self.cfg.agent.phi is None else float(self.cfg.agent.phi)

    def check(self) -> None:
        super().check()
        check_int("agent.window", self.cfg.agent.window, low=1, high=self.flow.n_steps)
        if self.cfg.agent.phi is None:
            check_action_gain("agent.phi (null: the baseline phi)", self.fallback_gain())

    def policy(self, trained=None, cache_dir=None):
        return HybridPolicy(
            self.evaluation_actor(trained),
            prescribed_control(self.flow, self.fallback_gain()),
            self.baseline.value(self.gamma, cache_dir),
            window=self.cfg.agent.window,
            threshold=self.cfg.agent.threshold,
        )

    @classmethod
    def population_policy(cls, agents, rows, actor=None):
        """The members' actors, each with its own fixed-φ fallback and physicist."""
        first = agents[0]
        values = [a.baseline.value(a.gamma, a.cfg.baseline.cache_dir) for a in agents]
        fallback = [a.fallback_gain() for a in agents for _ in range(rows)]
        return HybridPolicy(
            actor,
            prescribed_control(first.flow, fallback),
            first.baseline.stack(values, rows, first.gamma, over_time=False),
            window=first.cfg.agent.window,
            threshold=first.cfg.agent.threshold,
        )
