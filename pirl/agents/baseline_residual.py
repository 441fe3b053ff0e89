"""The physicist with a learned residual (``baseline=physicist_residual``).

V = V_φ + f_θ (:class:`~pirl.modules.PhysicistResidualValue`): the physicist of
``baseline=physicist`` (its φ and D̃, the same fields) plus a small MLP that starts at
zero and that the agent's loss trains on the same value targets as the actor's advantage
(TD(0) with ``loss.lmbda=0``: the TD error). It tells whether the physicist's closed form
misses something a network can learn; in a population, each member has its own residual.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from torchrl.objectives import A2CLoss, ClipPPOLoss

from pirl.agents.baselines import PhysicistBaseline, PhysicistBaselineConfig, register_baseline
from pirl.envs.swimmer import resolve_dtype
from pirl.modules.actor import ACTIVATIONS
from pirl.modules.population import member_critic
from pirl.modules.residual import PhysicistResidualValue, residual_mlp
from pirl.objectives import ResidualA2CLoss, ResidualPPOLoss
from pirl.validation import check_choice, check_layers, check_real

#: The residual preset of each TorchRL loss an agent trains with.
RESIDUAL_LOSSES = {A2CLoss: ResidualA2CLoss, ClipPPOLoss: ResidualPPOLoss}


@dataclass
class PhysicistResidualBaselineConfig(PhysicistBaselineConfig):
    """The physicist V_φ at a fixed φ (``phi``, ``dtilde`` as ``baseline=physicist``'s)
    plus a learned residual f_θ, an MLP over log(|s|/s₀) and (T − t)/T whose last layer
    starts at zero, trained by the loss's critic term."""

    name: str = "physicist_residual"
    #: the residual's hidden layers
    hidden: list[int] = field(default_factory=lambda: [32, 32])
    #: the residual's activation
    activation: str = "tanh"
    #: weight of the critic's loss (the residual's TD error)
    coeff: float = 1.0
    #: σ of f_θ = σ·MLP_θ, in units of the value: how fast Adam can move the residual
    scale: float = 0.01

    def validate(self, prefix: str = "baseline") -> PhysicistResidualBaselineConfig:
        check_layers(f"{prefix}.hidden", self.hidden)
        check_choice(f"{prefix}.activation", self.activation, ACTIVATIONS)
        check_real(f"{prefix}.coeff", self.coeff, low=0.0, low_open=True)
        check_real(f"{prefix}.scale", self.scale, low=0.0, low_open=True, high=100.0)
        for key in ("track", "calibrate"):
            if getattr(self, key) is not False:
                raise ValueError(
                    f"{prefix}.{key} must be false with {prefix}.name=physicist_residual (the residual is learned "
                    f"for the physicist at one phi and D̃), got {getattr(self, key)!r}"
                )
        return super().validate(prefix)


@register_baseline
class PhysicistResidualBaseline(PhysicistBaseline):
    """V_φ + f_θ, trained by the agent's TorchRL loss with its critic loss on."""

    config_class = PhysicistResidualBaselineConfig

    def value(self, gamma, cache_dir=None, phi=None) -> PhysicistResidualValue:
        """:meth:`PhysicistBaseline.value` plus the residual, drawn from torch's global RNG."""
        physicist = super().value(gamma, cache_dir, phi)
        baseline = self.cfg.baseline
        residual = residual_mlp(self.flow, baseline.hidden, baseline.activation, baseline.scale).to(
            resolve_dtype(self.cfg.dtype)
        )
        return PhysicistResidualValue(physicist, residual)

    def constants(self, value, members=1):
        return super().constants(value.physicist, members)

    def loss(self, agent, actor, value, gamma, lmbda, **kwargs):
        loss_class = RESIDUAL_LOSSES.get(agent.loss_class)
        if loss_class is None:
            raise ValueError(
                f"baseline=physicist_residual trains with {[c.__name__ for c in RESIDUAL_LOSSES]}, "
                f"got agent={agent.cfg.agent.name}'s {agent.loss_class.__name__}"
            )
        coeff = float(self.cfg.baseline.coeff)
        return loss_class(actor, value, value_estimator="gae", lmbda=lmbda, critic_coeff=coeff, **kwargs)

    def stack(self, values, rows, gamma, over_time=True):
        """One physicist with a gain and D̃ per member (:meth:`PhysicistBaseline.stack`'s,
        a row each), the residuals as :func:`~pirl.modules.population.member_critic`'s (a
        batched matmul per layer), over member-major batches of any layout: the critic
        loss values the flattened frames, the estimator the [P·rows, T] batch."""
        physicist = super().stack([v.physicist for v in values], 1, gamma, over_time=True)
        return PhysicistResidualValue(physicist, member_critic([v.residual for v in values]), members=len(values))
