r"""The paper's hybrid (``agent=hybrid``): the actor-physicist's actor, falling back to
prescribed control while the mean physicist advantage of the last steps is poor
(:class:`~pirl.modules.hybrid.HybridPolicy`). It trains as ``agent=a2c`` does.

The threshold, on principle (``agent.threshold=auto``): fall back when the actor's window
mean of the advantage is worse than prescribed control's would be at z standard
deviations, :math:`μ_n − z σ_n`, with :math:`μ_n` and :math:`σ_n` the mean and the
standard deviation of the window mean of the physicist's advantage under prescribed
control at φ itself (:func:`pc_advantage_statistics`). On white BK :math:`μ_n = 0` (V_φ is
PC's exact value); elsewhere the physicist's model error sets it, and the rule measures
the actor against PC on the physicist's own scale rather than against 0.

The fallback is tested at every step, so its level is set per episode, not per window: with
``agent.z`` null (the default) the threshold is the ``agent.alpha`` quantile (0.05), over
prescribed control's episodes, of each episode's lowest window mean
(:func:`pc_episode_quantile`), so that an actor as good as prescribed control falls back in
a share α of its episodes. It reads no distribution: the window means have heavy tails
(their spread grows with |s|²), under which μ_n − z σ_n at a Bonferroni z over the windows
falls back in several times α of the episodes. A z of its own (``agent.z``) gives μ_n − z σ_n.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torchrl.envs import TransformedEnv

from pirl.agents.a2c import A2C, A2CAgentConfig
from pirl.agents.base import register_agent
from pirl.envs.swimmer import SwimmerEnv
from pirl.envs.transforms import PreviousReward
from pirl.modules.hybrid import HybridPolicy
from pirl.modules.physicist import PhysicistValue
from pirl.modules.policies import prescribed_control
from pirl.physics.config import FlowConfig, check_action_gain
from pirl.validation import check_int, check_real

#: The seed of the prescribed-control episodes that set an ``auto`` threshold: one for every
#: run, apart from the training (``seed``) and evaluation (``seed + 1_000_003``) seeds.
THRESHOLD_SEED = 2_000_003
#: The prescribed-control episodes that set an ``auto`` threshold.
THRESHOLD_EPISODES = 1024


#: :func:`pc_window_means` by its setting, once per process (a population of hybrids over
#: seeds and thresholds shares a few settings).
_WINDOW_MEANS: dict[tuple, torch.Tensor] = {}


def pc_window_means(flow: FlowConfig, phi: float, physicist: PhysicistValue, window: int) -> torch.Tensor:
    """The window mean of the advantage of ``physicist`` (a scalar one: its D̃ and discount
    rate are the hybrid's) at every step of :data:`THRESHOLD_EPISODES` episodes of prescribed
    control at ``phi`` (seed :data:`THRESHOLD_SEED`): [episodes, steps], float64, NaN until
    ``window`` steps are known."""
    # every input of the rollout: the flow, the fallback gain, the window and the physicist's
    # own constants (its φ may be the baseline's, not the fallback's)
    constants = tuple(float(getattr(physicist, name)) for name in ("phi", "dtilde", "kappa"))
    key = (json.dumps(asdict(flow), sort_keys=True), float(phi), int(window), constants, physicist.gamma)
    if key not in _WINDOW_MEANS:
        env = TransformedEnv(SwimmerEnv(flow, num_envs=THRESHOLD_EPISODES, seed=THRESHOLD_SEED), PreviousReward())
        control = prescribed_control(flow, phi)
        policy = HybridPolicy(control, control, physicist, window=window)
        with torch.no_grad():
            means = env.rollout(flow.n_steps, policy, break_when_any_done=False)["advantage_mean"]
        _WINDOW_MEANS[key] = means.squeeze(-1).double()
    return _WINDOW_MEANS[key]


def pc_advantage_statistics(
    flow: FlowConfig, phi: float, physicist: PhysicistValue, window: int
) -> tuple[float, float]:
    """The mean μ_n and the standard deviation σ_n of :func:`pc_window_means` over every
    step where ``window`` steps are known."""
    means = pc_window_means(flow, phi, physicist, window)
    means = means[means.isfinite()]
    return means.mean().item(), means.std().item()


def pc_episode_quantile(flow: FlowConfig, phi: float, physicist: PhysicistValue, window: int, alpha: float) -> float:
    """The ``alpha`` quantile, over the episodes of :func:`pc_window_means`, of each
    episode's lowest window mean: prescribed control as its own actor would fall below it
    somewhere in a share ``alpha`` of its episodes."""
    lowest = pc_window_means(flow, phi, physicist, window).nan_to_num(nan=math.inf).amin(-1)
    return torch.quantile(lowest, alpha).item()


@dataclass
class HybridAgentConfig(A2CAgentConfig):
    """The trained actor with a fallback to fixed-φ control while the mean physicist
    advantage over the last ``window`` steps is below ``threshold``."""

    name: str = "hybrid"
    #: the n of "the mean advantage over the last n steps"
    window: int = 10
    #: fall back while that mean is below it: a number, or ``auto``, μ_n − z σ_n of that mean
    #: under prescribed control at φ
    threshold: Any = 0.0
    #: with ``threshold=auto``, how many of prescribed control's standard deviations σ_n below
    #: its mean μ_n the actor's window mean may fall before the fallback acts; null: the
    #: threshold of ``alpha`` (:func:`pc_episode_quantile`)
    z: float | None = None
    #: with ``threshold=auto`` and ``z`` null, the share of its episodes in which an actor as
    #: good as prescribed control falls back
    alpha: float = 0.05
    #: fallback gain; null is the baseline's φ
    phi: float | None = None

    def validate(self, prefix: str = "agent") -> HybridAgentConfig:
        check_int(f"{prefix}.window", self.window, low=1, high=1_000_000)
        if self.threshold != "auto":
            if isinstance(self.threshold, (bool, str)):
                raise ValueError(f"{prefix}.threshold must be a real number or 'auto', got {self.threshold!r}")
            check_real(f"{prefix}.threshold", self.threshold)
            if self.z is not None:
                raise ValueError(f"{prefix}.z is read with {prefix}.threshold=auto only, got {self.z}")
        if self.z is not None:
            check_real(f"{prefix}.z", self.z, low=-10.0, high=10.0)
        check_real(f"{prefix}.alpha", self.alpha, low=0.0, high=1.0, low_open=True, high_open=True)
        if self.alpha != HybridAgentConfig.alpha and (self.threshold != "auto" or self.z is not None):
            raise ValueError(
                f"{prefix}.alpha is read with {prefix}.threshold=auto and {prefix}.z=null only, got {self.alpha}"
            )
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

    def threshold(self, physicist: PhysicistValue) -> float:
        """``agent.threshold``, or (``auto``) μ_n − z σ_n of :func:`pc_advantage_statistics`
        at the fallback gain with ``physicist`` (``agent.z``), or with ``agent.z`` null
        :func:`pc_episode_quantile` at ``agent.alpha``."""
        agent = self.cfg.agent
        if agent.threshold != "auto":
            return float(agent.threshold)
        if agent.z is None:
            return pc_episode_quantile(self.flow, self.fallback_gain(), physicist, agent.window, float(agent.alpha))
        mean, std = pc_advantage_statistics(self.flow, self.fallback_gain(), physicist, agent.window)
        return mean - float(agent.z) * std

    def policy(self, trained=None, cache_dir=None):
        physicist = self.baseline.value(self.gamma, cache_dir)
        return HybridPolicy(
            self.evaluation_actor(trained),
            prescribed_control(self.flow, self.fallback_gain()),
            physicist,
            window=self.cfg.agent.window,
            threshold=self.threshold(physicist),
        )

    @classmethod
    def population_policy(cls, agents, rows, actor=None):
        """The members' actors, each with its own fixed-φ fallback, physicist, window and threshold."""
        first = agents[0]
        values = [a.baseline.value(a.gamma, a.cfg.baseline.cache_dir) for a in agents]

        def per_row(values: list) -> list:
            return [v for v in values for _ in range(rows)]

        return HybridPolicy(
            actor,
            prescribed_control(first.flow, per_row([a.fallback_gain() for a in agents])),
            first.baseline.stack(values, rows, first.gamma, over_time=False),
            window=per_row([a.cfg.agent.window for a in agents]),
            threshold=per_row([a.threshold(v) for a, v in zip(agents, values, strict=True)]),
        )
