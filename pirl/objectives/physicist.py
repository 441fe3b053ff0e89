r"""TorchRL's A2C and clip-PPO losses preset for the physicist critic.

Both are the TorchRL classes themselves (subclasses, so every option, key and
method of :class:`~torchrl.objectives.A2CLoss` and
:class:`~torchrl.objectives.ClipPPOLoss` still applies) with three settings fixed:
the critic is a :class:`~pirl.modules.PhysicistValue`, its loss is switched off
(nothing is learned there), and the value estimator uses the physicist's discount
γ = e^{−νΔ}: TD(0), :math:`A_k = r_k + γ(1 − \mathrm{terminated})V(s_{k+1}) − V(s_k)`
(a swimmer env never terminates: its cut at ``max_separation`` is a truncation, bootstrapped),
by default (the paper's actor-physicist), or GAE / TD(λ) by argument.
"""

from __future__ import annotations

from torchrl.objectives import A2CLoss, ClipPPOLoss
from torchrl.objectives.utils import ValueEstimators

from pirl.modules.physicist import PhysicistValue
from pirl.validation import check_real

#: The estimators a fixed critic serves, and whether each takes λ.
_ESTIMATORS = {
    ValueEstimators.TD0: False,
    ValueEstimators.TD1: False,
    ValueEstimators.TDLambda: True,
    ValueEstimators.GAE: True,
}


def _check_physicist(physicist: PhysicistValue, kwargs: dict) -> None:
    if not isinstance(physicist, PhysicistValue):
        raise ValueError(f"physicist must be a pirl PhysicistValue, got {type(physicist).__name__}")
    if "critic_coeff" in kwargs:
        raise ValueError("critic_coeff is fixed by the physicist losses (the physicist critic is not trained)")


def _estimator_hyperparams(value_estimator: ValueEstimators | str, lmbda: float | None) -> tuple[ValueEstimators, dict]:
    """The estimator type (a member or its name, any case) and its hyper-parameters besides γ."""
    by_name = {estimator.name.lower(): estimator for estimator in _ESTIMATORS}
    key = value_estimator.lower() if isinstance(value_estimator, str) else getattr(value_estimator, "name", "").lower()
    if key not in by_name:
        raise ValueError(f"value_estimator must be one of {list(by_name)}, got {value_estimator!r}")
    value_estimator = by_name[key]
    if not _ESTIMATORS[value_estimator]:
        if lmbda is not None:
            raise ValueError(f"lmbda applies to GAE and TDLambda only, got lmbda={lmbda!r} with {key}")
        return value_estimator, {}
    return value_estimator, {} if lmbda is None else {"lmbda": check_real("lmbda", lmbda, low=0.0, high=1.0)}


class _PhysicistCritic:
    """What both losses share: the physicist as a fixed critic (``critic_coeff`` set
    by the subclass to switch its loss off), γ from the physicist and TD(0) as the
    default estimator."""

    default_value_estimator = ValueEstimators.TD0
    _critic_off: float | None

    def __init__(
        self,
        actor_network,
        physicist: PhysicistValue,
        *,
        value_estimator: ValueEstimators | str = ValueEstimators.TD0,
        lmbda: float | None = None,
        **kwargs,
    ):
        critic_coeff = self._critic_coeff(physicist, kwargs)
        super().__init__(actor_network, physicist, critic_coeff=critic_coeff, **kwargs)
        # LossModule.make_value_estimator defaults γ to ``self.gamma`` when it exists,
        # so a later ``loss.make_value_estimator(...)`` keeps the physicist's discount.
        self.gamma = physicist.gamma
        value_type, hyperparams = _estimator_hyperparams(value_estimator, lmbda)
        self.make_value_estimator(value_type, **hyperparams)

    @classmethod
    def _critic_coeff(cls, physicist: PhysicistValue, kwargs: dict) -> float | None:
        """The loss's ``critic_coeff`` (here: off), once the critic and ``kwargs`` are checked;
        a subclass whose critic learns pops it from ``kwargs``."""
        _check_physicist(physicist, kwargs)
        return cls._critic_off


class ActorPhysicistLoss(_PhysicistCritic, A2CLoss):
    r"""The actor-physicist: ``A2CLoss(actor, physicist, critic_coeff=None)`` with the
    value estimator built from the physicist's γ.

    The policy-gradient loss is :math:`−\log π(a_k|s_k)\, A_k` with the advantage
    :math:`A_k` of the estimator (TD(0) by default, the paper's choice).

    Args:
        actor_network: the probabilistic actor.
        physicist: the fixed critic.
        value_estimator: ``ValueEstimators.TD0`` (default), ``TD1``, ``TDLambda`` or ``GAE``,
            or their names (``"td0"``, ``"td1"``, ``"tdlambda"``, ``"gae"``).
        lmbda: λ of GAE / TD(λ) (TorchRL's default when ``None``).
        **kwargs: any other keyword of :class:`~torchrl.objectives.A2CLoss`
            (``entropy_coeff``, ``functional``, ``reduction``, …) but ``critic_coeff``.
    """

    _critic_off = None  # A2CLoss: None switches the critic loss off


class PhysicistPPOLoss(_PhysicistCritic, ClipPPOLoss):
    r"""Clip-PPO with the physicist as its fixed critic:
    ``ClipPPOLoss(actor, physicist, critic_coeff=0.0)`` with the value estimator
    built from the physicist's γ (TD(0) by default).

    Args:
        actor_network: the probabilistic actor (with ``return_log_prob=True``).
        physicist: the fixed critic.
        value_estimator: as for :class:`ActorPhysicistLoss`.
        lmbda: λ of GAE / TD(λ) (TorchRL's default when ``None``).
        **kwargs: any other keyword of :class:`~torchrl.objectives.ClipPPOLoss`
            (``clip_epsilon``, ``entropy_coeff``, ``normalize_advantage``, …) but ``critic_coeff``.
    """

    _critic_off = 0.0  # ClipPPOLoss: None would mean 1.0
