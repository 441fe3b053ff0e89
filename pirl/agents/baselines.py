"""The baselines: the value in the advantage (the ``baseline`` config group).

``physicist`` (the BK closed form V_φ, :class:`~pirl.modules.PhysicistValue`),
``critic`` (an MLP trained by the loss) and ``none`` (V ≡ 0: REINFORCE). Each is a
config dataclass and a :class:`Baseline` registered in :data:`BASELINES`; an agent
asks its baseline for the value module and for its loss (the baseline decides whether
the loss trains a critic), so no code outside this module names a baseline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule, ValueEstimators

from pirl.envs.swimmer import resolve_dtype
from pirl.modules.baselines import mlp_critic, zero_value
from pirl.modules.calibration import TARGETS, fit_constants, per_member, set_per_member, value_targets
from pirl.modules.physicist import PhysicistValue
from pirl.modules.population import member_critic
from pirl.physics import theory
from pirl.physics.config import ACTION_BOUND, FlowConfig
from pirl.validation import check_choice, check_layers, check_option, check_real

if TYPE_CHECKING:
    from pirl.agents.actor_critic import ActorCriticAgent


@dataclass
class BaselineConfig:
    """Common to every baseline."""

    name: str = ""

    def validate(self, prefix: str = "baseline") -> BaselineConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        check_option(prefix, self)
        return self


class Baseline:
    """The value of one run's advantage, from the composed config and the flow."""

    config_class: ClassVar[type[BaselineConfig]]
    #: the ``loss`` options this baseline leaves unread, and why
    unread_loss_options: ClassVar[dict[str, str]] = {}

    def __init__(self, cfg: DictConfig, flow: FlowConfig):
        self.cfg, self.flow = cfg, flow

    @classmethod
    def option(cls) -> str:
        """The baseline's name (its config's and its YAML's)."""
        return cls.config_class.__dataclass_fields__["name"].default

    @property
    def phi(self) -> float | None:
        """The prescribed gain φ the baseline values (the physicist's), None otherwise."""
        return None

    def check(self, learns: bool) -> None:
        """The baseline's own rules that need the flow (``learns``: the agent trains)."""

    def value(self, gamma: float, cache_dir: Path | None = None, phi: Any = None) -> TensorDictModuleBase:
        """The value module writing ``state_value`` (``phi``: the physicist's gains, one per env)."""
        raise NotImplementedError

    def loss(self, agent: ActorCriticAgent, actor, value, gamma: float, lmbda: float, **kwargs) -> LossModule:
        """The agent's loss over ``value``, with GAE(γ, λ) (λ = 0 is TD(0))."""
        raise NotImplementedError

    def constants(self, value: TensorDictModuleBase, members: int = 1) -> list[dict[str, float]]:
        """The physicist's constants ``value`` holds now, one dict per member of a population,
        as ``curve.csv``'s columns (``physicist_phi``, ``physicist_dtilde``,
        ``physicist_kappa``); those left out are NaN there (none: no physicist)."""
        return [{} for _ in range(members)]

    def final_constants(self, value: TensorDictModuleBase, members: int = 1) -> list[dict[str, float]]:
        """What ``eval.json`` reports of the constants at the end of training, one dict per
        member: ``final_phi`` (a tracking physicist's), ``final_dtilde`` and ``final_kappa``
        (a calibrated one's); empty otherwise."""
        return [{} for _ in range(members)]

    def after_update(self, value: TensorDictModuleBase, actor, data: TensorDictBase, members: int = 1) -> None:
        """What the baseline does after each update of the actor on the collected batch
        ``data`` (member-major over ``members``): nothing, unless it follows the actor."""

    def stack(self, values: list, rows: int, gamma: float, over_time: bool = True) -> TensorDictModuleBase:
        """The values ``values`` of a population's members (each :meth:`value`'s) as one
        module over a member-major batch of ``rows`` rows per member (``over_time``: of
        collected batches [P·rows, T], else of envs [P·rows])."""
        raise NotImplementedError


#: Every baseline by name.
BASELINES: dict[str, type[Baseline]] = {}
#: Every baseline's config dataclass by name (the Hydra ``baseline`` group's schemas).
BASELINE_CONFIGS: dict[str, type[BaselineConfig]] = {}


def register_baseline(baseline: type[Baseline]) -> type[Baseline]:
    """Register ``baseline`` under its config's name; a class decorator."""
    BASELINES[baseline.option()] = baseline
    BASELINE_CONFIGS[baseline.option()] = baseline.config_class
    return baseline


# ---------------------------------------------------------------- physicist
def tracked_gain(phi: Tensor, gain: Tensor, dtilde: Tensor, nu: float, rate: float, margin: float) -> Tensor:
    """A tracking physicist's next gain: φ + rate·(ḡ − φ) toward the actor's mean gain ḡ,
    kept ``margin`` above the bound of a value that stays bounded as T grows, 2φ + ν > D̃,
    and at most the action bound."""
    low = ((dtilde - nu) / 2 + margin).clamp_min(0.0)
    return torch.maximum(phi + rate * (gain - phi), low).clamp_max(ACTION_BOUND)


@dataclass
class PhysicistBaselineConfig(BaselineConfig):
    """The BK closed form V_φ at a fixed φ (null: the flow's φ*), or following the actor's
    gain (``track``). ``dtilde``: ``auto`` (default) is 2λ̄₁(1 + 2/d) from the flow's own
    finite-time Lyapunov exponent (cached in the run directory; 0.29 on bk_colored, 0.45
    on abc), null the flow's D(d+2)(d−1) (the paper's choice: 0.4 and 1.0), a number is
    taken as given."""

    name: str = "physicist"
    #: the prescribed gain φ ≥ 0 the physicist values (null: the flow's φ*); with
    #: ``track``, where the physicist and the actor start
    phi: float | None = None
    #: D̃: auto (the flow's Lyapunov estimate), null (D(d+2)(d−1)) or a number
    dtilde: Any = "auto"
    #: where ``dtilde=auto`` caches its estimate (null: the run directory); a sweep
    #: that shares one directory estimates D̃ once per flow and seed
    cache_dir: str | None = None
    #: the self-consistent physicist: after each update its φ moves to the actor's mean
    #: deterministic gain over the batch's states (the critic of the current policy)
    track: bool = False
    #: with ``track``, the share of the way to the actor's mean gain moved per update (1: all)
    track_rate: float = 1.0
    #: with ``track``, the tracked φ stays this far above the bound of a value that stays
    #: bounded as T grows, 2φ + ν > D̃ (ν the physicist's discount rate), and at most 5
    track_margin: float = 0.05
    #: the calibrated physicist: after each update its D̃ moves toward the least-squares
    #: fit of the closed form to the batch's value targets (pirl.modules.calibration)
    calibrate: bool = False
    #: with ``calibrate``, fit the effective noise κ in C as well as D̃
    calibrate_kappa: bool = False
    #: with ``calibrate``, the share of the way to the batch's fit moved per update (1: all)
    calibrate_rate: float = 0.1
    #: with ``calibrate``, the fit's targets: ``td1`` (the batch's discounted returns-to-go,
    #: bootstrapped with V where the batch cuts an episode) or ``td0`` (r + γV(s'))
    calibrate_target: str = "td1"

    def validate(self, prefix: str = "baseline") -> PhysicistBaselineConfig:
        if self.phi is not None:
            check_real(f"{prefix}.phi", self.phi, low=0.0, high=ACTION_BOUND)
        if self.dtilde is not None and self.dtilde != "auto":
            allowed = "'auto', null or a real number in (0, 100]"
            if isinstance(self.dtilde, bool) or not isinstance(self.dtilde, (int, float)):
                raise ValueError(f"{prefix}.dtilde must be {allowed}, got {self.dtilde!r}")
            check_real(f"{prefix}.dtilde", self.dtilde, low=0.0, high=100.0, low_open=True)
        if not isinstance(self.track, bool):
            raise ValueError(f"{prefix}.track must be true or false, got {self.track!r}")
        check_real(f"{prefix}.track_rate", self.track_rate, low=0.0, high=1.0, low_open=True)
        check_real(f"{prefix}.track_margin", self.track_margin, low=0.0, high=ACTION_BOUND)
        for key in ("calibrate", "calibrate_kappa"):
            if not isinstance(getattr(self, key), bool):
                raise ValueError(f"{prefix}.{key} must be true or false, got {getattr(self, key)!r}")
        check_real(f"{prefix}.calibrate_rate", self.calibrate_rate, low=0.0, high=1.0, low_open=True)
        check_choice(f"{prefix}.calibrate_target", self.calibrate_target, TARGETS)
        for switch, keys in (
            ("track", ("track_rate", "track_margin")),
            ("calibrate", ("calibrate_kappa", "calibrate_rate", "calibrate_target")),
        ):
            if getattr(self, switch):
                continue
            for key in keys:
                if getattr(self, key) != getattr(PhysicistBaselineConfig, key):
                    raise ValueError(
                        f"{prefix}.{key} is read with {prefix}.{switch}=true only, got {getattr(self, key)}"
                    )
        return super().validate(prefix)


def flow_optimal_gain(flow: FlowConfig) -> float:
    """φ* of the flow, from its own D̃ = D(d+2)(d−1) and β."""
    return theory.optimal_gain(theory.dtilde(flow.D, flow.dim), flow.beta)


@register_baseline
class PhysicistBaseline(Baseline):
    """The physicist V_φ: ``baseline.phi`` (null: φ*), D̃ from ``baseline.dtilde``."""

    config_class = PhysicistBaselineConfig

    @property
    def phi(self) -> float:
        phi = self.cfg.baseline.phi
        return flow_optimal_gain(self.flow) if phi is None else float(phi)

    def dtilde(self, cache_dir: Path | None = None) -> float:
        """D̃: the flow's D(d+2)(d−1), the given number, or (``auto``) the flow's own
        finite-time Lyapunov estimate, cached in ``baseline.cache_dir`` or ``cache_dir``."""
        value = self.cfg.baseline.dtilde
        if value is None:
            return theory.dtilde(self.flow.D, self.flow.dim)
        if value == "auto":
            from pirl.physics.lyapunov import estimate_dtilde

            cache = self.cfg.baseline.cache_dir or cache_dir
            return estimate_dtilde(self.flow, seed=int(self.cfg.seed), cache_dir=cache)
        return float(value)

    def constants(self, value, members=1):
        like = torch.as_tensor(value.phi)
        names = ("phi", "dtilde", "kappa") if self.cfg.baseline.calibrate else ("phi",)
        columns = {name: per_member(getattr(value, name), members, like).tolist() for name in names}
        return [{f"physicist_{name}": column[i] for name, column in columns.items()} for i in range(members)]

    def final_constants(self, value, members=1):
        baseline = self.cfg.baseline
        kept = {"physicist_phi": baseline.track, "physicist_dtilde": baseline.calibrate}
        kept["physicist_kappa"] = baseline.calibrate
        return [
            {key.replace("physicist_", "final_"): v for key, v in row.items() if kept[key]}
            for row in self.constants(value, members)
        ]

    @torch.no_grad()
    def after_update(self, value, actor, data, members=1):
        """``baseline.calibrate`` first, at the constants that valued ``data``: each member's
        D̃ (and κ) ← D̃ + rate·(D̃_fit − D̃), D̃_fit the least-squares fit of the closed form
        to its frames' value targets (:mod:`pirl.modules.calibration`) within
        [0, 2φ + ν − 2·margin] (``track_margin``: the bound tracking keeps).

        Then ``baseline.track``: each member's φ ← φ + rate·(ḡ − φ), ḡ the mean over its
        frames of ``data`` of its actor's deterministic gain (the actor just updated),
        clipped to [max(0, (D̃ − ν)/2 + margin), 5]: policy iteration with the analytic
        critic of the current policy, the closed form rebuilt at the new gain (and D̃)."""
        baseline = self.cfg.baseline
        if not (baseline.calibrate or baseline.track):
            return
        like = torch.as_tensor(value.phi)
        nu, margin = float(value.module.nu), float(baseline.track_margin)
        if baseline.calibrate:
            targets = value_targets(value, data, baseline.calibrate_target)
            phi = per_member(value.phi, members, like)
            high = 2 * phi + nu - 2 * margin
            fit, kappa_fit = fit_constants(value, data, targets, members, high=high, fit_kappa=baseline.calibrate_kappa)
            rate = float(baseline.calibrate_rate)
            for name, target in (("dtilde", fit), ("kappa", kappa_fit)):
                old = per_member(getattr(value, name), members, like)
                set_per_member(value, name, old + rate * (target.to(old) - old))
        if not baseline.track:
            return
        states = data.reshape(-1).select(*actor.in_keys)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            gain = actor(states)["action"].double().reshape(members, -1).mean(1)
        phi, dtilde = per_member(value.phi, members, like), per_member(value.dtilde, members, like)
        set_per_member(value, "phi", tracked_gain(phi, gain.to(phi), dtilde, nu, float(baseline.track_rate), margin))

    def value(self, gamma: float, cache_dir: Path | None = None, phi: Any = None) -> PhysicistValue:
        """V_φ at the estimator's discount rate ν = −ln(γ)/Δ, so that it values the return
        the advantage is computed for; its gain is the baseline's φ, or ``phi``."""
        return PhysicistValue.from_config(
            self.flow,
            self.phi if phi is None else phi,
            self.dtilde(cache_dir),
            nu=-math.log(gamma) / self.flow.delta,
            dtype=resolve_dtype(self.cfg.dtype),
        )

    def loss(self, agent, actor, value, gamma, lmbda, **kwargs):
        return agent.physicist_loss_class(actor, value, value_estimator="gae", lmbda=lmbda, **kwargs)

    def stack(self, values, rows, gamma, over_time=True):
        """One physicist with each member's gain, D̃ and κ on its rows."""

        def per_row(name: str) -> Tensor:
            column = torch.tensor([float(getattr(v, name)) for v in values], dtype=torch.float64)
            column = column.repeat_interleave(rows)
            return column.unsqueeze(-1) if over_time else column

        return PhysicistValue.from_config(
            self.flow,
            per_row("phi"),
            per_row("dtilde"),
            kappa=per_row("kappa"),
            nu=-math.log(gamma) / self.flow.delta,
            dtype=resolve_dtype(self.cfg.dtype),
        )


# ---------------------------------------------------------------- critic
@dataclass
class CriticBaselineConfig(BaselineConfig):
    """An MLP critic (TorchRL ``ValueOperator``) trained by the loss."""

    name: str = "critic"
    #: the critic's hidden layers (tanh)
    hidden: list[int] = field(default_factory=lambda: [64, 64])
    #: weight of the critic's loss
    coeff: float = 1.0

    def validate(self, prefix: str = "baseline") -> CriticBaselineConfig:
        check_layers(f"{prefix}.hidden", self.hidden)
        check_real(f"{prefix}.coeff", self.coeff, low=0.0, low_open=True)
        return super().validate(prefix)


def _gae_loss(loss: LossModule, gamma: float, lmbda: float) -> LossModule:
    loss.make_value_estimator(ValueEstimators.GAE, gamma=gamma, lmbda=lmbda)
    return loss


@register_baseline
class CriticBaseline(Baseline):
    """A learned critic: the agent's TorchRL loss with its critic loss on."""

    config_class = CriticBaselineConfig

    def value(self, gamma, cache_dir=None, phi=None):
        return mlp_critic(self.flow, self.cfg.baseline.hidden).to(resolve_dtype(self.cfg.dtype))

    def loss(self, agent, actor, value, gamma, lmbda, **kwargs):
        loss = agent.loss_class(actor, value, critic_coeff=float(self.cfg.baseline.coeff), **kwargs)
        return _gae_loss(loss, gamma, lmbda)

    def stack(self, values, rows, gamma, over_time=True):
        """The members' critics stacked (a batched matmul per layer)."""
        return member_critic(values)


# ---------------------------------------------------------------- none
@dataclass
class NoBaselineConfig(BaselineConfig):
    """A zero value: the advantage is the return-to-go (REINFORCE)."""

    name: str = "none"


@register_baseline
class NoBaseline(Baseline):
    """V ≡ 0 with λ = 1: the advantage is the batch's return-to-go (REINFORCE)."""

    config_class = NoBaselineConfig
    unread_loss_options: ClassVar[dict[str, str]] = {
        "lmbda": "baseline=none learns from the batch's returns (lambda = 1)"
    }

    def value(self, gamma, cache_dir=None, phi=None):
        return zero_value()

    def stack(self, values, rows, gamma, over_time=True):
        return zero_value()

    def loss(self, agent, actor, value, gamma, lmbda, **kwargs):
        loss = agent.loss_class(actor, value, critic_coeff=agent.critic_off, **kwargs)
        return _gae_loss(loss, gamma, 1.0)
