r"""TorchRL's A2C and clip-PPO losses preset for the physicist with a learned residual.

As :mod:`pirl.objectives.physicist` (the TorchRL classes themselves, the value estimator
at the physicist's discount γ = e^{−νΔ}, TD(0) by default), but the critic is a
:class:`~pirl.modules.PhysicistResidualValue` and its loss is *on*: with TD(0) the critic
term is the loss of the TD error, :math:`\ell\bigl(V(s_k),\, r_k + γ(1 − \mathrm{terminated})
V(s_{k+1})\bigr)` (TorchRL's ``loss_critic_type``, smooth L1 by default), at the weight
``critic_coeff``; its gradient reaches the residual f_θ only (V_φ holds buffers).
"""

from __future__ import annotations

from torchrl.objectives import A2CLoss, ClipPPOLoss

from pirl.modules.residual import PhysicistResidualValue
from pirl.objectives.physicist import _PhysicistCritic
from pirl.validation import check_real


class _ResidualCritic(_PhysicistCritic):
    """The physicist losses with a residual critic trained at ``critic_coeff`` > 0 (default 1)."""

    @classmethod
    def _critic_coeff(cls, physicist: PhysicistResidualValue, kwargs: dict) -> float:
        if not isinstance(physicist, PhysicistResidualValue):
            raise ValueError(f"the critic must be a pirl PhysicistResidualValue, got {type(physicist).__name__}")
        return check_real("critic_coeff", kwargs.pop("critic_coeff", 1.0), low=0.0, low_open=True)


class ResidualA2CLoss(_ResidualCritic, A2CLoss):
    r"""The actor-physicist with a learned residual: ``A2CLoss(actor, value,
    critic_coeff=critic_coeff)`` with the value estimator built from the physicist's γ.

    Args:
        actor_network: the probabilistic actor.
        physicist: the critic V_φ + f_θ.
        value_estimator: ``ValueEstimators.TD0`` (default), ``TD1``, ``TDLambda`` or ``GAE``,
            or their names.
        lmbda: λ of GAE / TD(λ) (TorchRL's default when ``None``).
        **kwargs: any other keyword of :class:`~torchrl.objectives.A2CLoss`;
            ``critic_coeff`` > 0 (default 1).
    """


class ResidualPPOLoss(_ResidualCritic, ClipPPOLoss):
    r"""Clip-PPO with the physicist plus a learned residual as its critic:
    ``ClipPPOLoss(actor, value, critic_coeff=critic_coeff)`` with the value estimator
    built from the physicist's γ.

    Args: as :class:`ResidualA2CLoss` (``**kwargs``: of :class:`~torchrl.objectives.ClipPPOLoss`).
    """
