r"""TorchRL modules for a swarm (:class:`~pirl.envs.SwarmEnv`): the per-agent physicist
and the fixed controls, all reading the group ``agents``'s observations [..., M, obs_dim].

Swimmer i's separation s_i is the first d entries of its observation; s̄ = mean_i s_i
(over the agent axis −2) and r_i = s_i − s̄ are the swarm's centroid and relative modes
(docs/swarm.md). Each module reads every agent's separation to form s̄: they are
centralised (a decentralised agent that observes s̄ itself, ``observe_mean``, has it too).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
from tensordict import unravel_key
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.envs import DTypeCastTransform, EnvBase

from pirl.envs.swarm import GROUP, SwarmEnv
from pirl.modules.bk_value import BKValue, _physical
from pirl.modules.physicist import env_transforms
from pirl.physics import swarm_theory, theory
from pirl.physics.config import ACTION_BOUND, check_action_gain
from pirl.physics.flows.registry import check_known_optimum
from pirl.physics.swarm import mode_diffusivities, swarm_force
from pirl.validation import check_choice, check_int, check_real

OBSERVATION_KEY = (GROUP, "observation")
ACTION_KEY = (GROUP, "action")


def swarm_modes(observation: Tensor, d: int) -> tuple[Tensor, Tensor]:
    """s̄ [..., 1, d] and r_i = s_i − s̄ [..., M, d] from the agents' observations
    [..., M, obs_dim] (s_i their first d entries), in the observation's dtype."""
    s = observation[..., :d]
    mean = s.mean(-2, keepdim=True)
    return mean, s - mean


def _swarm_env(env: EnvBase, reads_separation: bool | None = True) -> SwarmEnv:
    """The :class:`~pirl.envs.SwarmEnv` under ``env``, refusing a transform (other than a
    dtype cast) that rewrites the agents' observation or the time, which the modules
    read raw, and, if the module reads s_i (``reads_separation``; ``None``: in vector
    mode only, where a policy forms the force from it), an observation that does not
    start with s_i."""
    base, transforms = env_transforms(env)
    if not isinstance(base, SwarmEnv):
        raise ValueError(f"env must be a SwarmEnv or a TransformedEnv over one, got {type(base).__name__}")
    if reads_separation is None:
        reads_separation = base.config.action_mode == "vector"
    if reads_separation and base.config.observe[0] != "separation":
        raise ValueError(
            f"the swarm's modules read s_i from the first d entries of each observation: flow.observe must start "
            f"with separation, got {base.config.observe}"
        )
    for transform in transforms:
        if isinstance(transform, DTypeCastTransform):
            continue
        written = {unravel_key(key) for key in transform.out_keys} & {OBSERVATION_KEY, "time"}
        if written:
            raise ValueError(
                f"env: its transform {type(transform).__name__} rewrites {sorted(map(str, written))} in place, where "
                "the swarm's modules read the raw separations and time: give the transform distinct out_keys"
            )
    return base


class SwarmBKValue(BKValue):
    r"""Swimmer i's :math:`V_i = −(B_∥|s̄|^2 + B_⊥|r_i|^2 + 2B_× s̄·r_i + C)` from the
    agents' observations [*batch, M, width] and the time [*batch, 1], after the checks
    of :class:`~pirl.modules.bk_value.BKValue` (finite, 0 ≤ t ≤ T). Its buffers ``phi``
    and ``kappa`` hold (φ_∥, φ_⊥) and (κ_∥, κ_⊥); the closed form is evaluated at every
    call (no step table)."""

    def __init__(
        self,
        phi: Tensor,
        beta: float,
        cohesion: float,
        kappa: Tensor,
        nu: float,
        horizon: float,
        delta: float,
        dtilde: float,
        d: int,
        width: int,
        keys: tuple[NestedKey, NestedKey],
    ):
        f64 = torch.float64
        super().__init__(
            phi, beta, kappa, nu, horizon, delta, torch.tensor(dtilde, dtype=f64), d, slice(0, d), width, keys, f64
        )
        self.register_buffer("cohesion", torch.tensor(float(cohesion), dtype=f64))

    def coefficients(self, tau: Tensor, phi: Tensor, dtilde: Tensor, kappa: Tensor) -> tuple[Tensor, Tensor]:
        """(B_∥, B_⊥, B_×) stacked on a last axis, and C, in float64 at ``tau`` (``phi``'s
        last axis holds (φ_∥, φ_⊥), its others broadcast against ``tau``)."""
        B_par, B_perp, B_cross, C = swarm_theory.swarm_value_coefficients_unchecked(
            tau, phi[..., 0], phi[..., 1], self.beta, self.cohesion, kappa[0], kappa[1], self.nu, dtilde, self.d
        )
        return torch.stack([B_par, B_perp, B_cross], -1), C

    def row_gains(self, tau: Tensor) -> Tensor:
        """The gains that value each row of ``tau`` [R, ..., 1, 1]: ``phi`` [2] for all, or
        (``phi`` [P, 2], a population's: :meth:`SwarmPhysicistValue.stack`) member i's on
        the i-th of P equal blocks of the R rows, [R, 1, ..., 2]."""
        if self.phi.ndim == 1:
            return self.phi
        members, rows = self.phi.shape[0], tau.shape[0]
        if rows % members:
            raise ValueError(f"a population's physicist of {members} members got {rows} rows, not P equal blocks")
        return self.phi.repeat_interleave(rows // members, 0).view(rows, *(1,) * (tau.ndim - 1), 2)

    def check_shapes(self, observation: Tensor, time: Tensor) -> None:
        """Raise ``ValueError`` unless observation is [*batch, M, width] and time
        [*batch, 1] (shapes alone: no compute)."""
        if observation.ndim < 2 or observation.shape[-1] != self.width:
            raise ValueError(
                f"{self.observation_key} must have shape [..., M, {self.width}] (M agents, each with {self.width} "
                f"components, its {self.d}-dimensional separation first), got {list(observation.shape)}"
            )
        expected = torch.Size((*observation.shape[:-2], 1))
        if time.shape != expected:
            raise ValueError(
                f"{self.time_key} must have shape {list(expected)} (the batch shape of {self.observation_key} "
                f"without its agent axis, then 1), got {list(time.shape)}"
            )

    def forward(self, observation: Tensor, time: Tensor) -> Tensor:
        self.check_shapes(observation, time)
        t = time.to(torch.float64)
        self.check_values(_physical(observation), _physical(t), torch.ones((), dtype=torch.bool))
        mean, relative = swarm_modes(observation.to(torch.float64), self.d)
        # τ ≥ −(slack)·T clamped (the float32 rounding of t = T gives V = 0), on the agent axis
        tau = (self.horizon - t).clamp_min(0.0).unsqueeze(-2)
        B, C = self.coefficients(tau, self.row_gains(tau), self.dtilde, self.kappa)
        B_par, B_perp, B_cross = B.unbind(-1)
        relative2 = relative.square().sum(-1, keepdim=True)
        cross = (mean * relative).sum(-1, keepdim=True)
        value = B_par * mean.square().sum(-1, keepdim=True) + B_perp * relative2 + 2 * B_cross * cross + C
        return (-value).to(observation.dtype)


class SwarmPhysicistValue(TensorDictModule):
    r"""The per-agent physicist of a swarm on white BK: swimmer i's expected discounted
    return-to-go under the fixed gains (φ_∥, φ_⊥), :math:`a_i = φ_∥ s̄ + φ_⊥ r_i`,

    .. math::  V_i(t) = −\bigl(B_∥(τ)|s̄|^2 + B_⊥(τ)|r_i|^2 + 2B_×(τ)\, s̄·r_i + C(τ)\bigr),

    τ = T − t, from :func:`pirl.physics.swarm_theory.swarm_value_coefficients` (exact on
    white BK, a model on the other flows). It is a *centralised* value: s̄ is the mean
    of every agent's separation (the first d entries of ``("agents", "observation")``,
    over the agent axis −2). Reads ``in_keys`` = (agents' observation [..., M, width],
    time [..., 1], broadcast over the agents) and writes ``("agents", "state_value")``
    [..., M, 1] in the observation's dtype, computing in float64. Inputs are checked as
    :class:`~pirl.modules.PhysicistValue`'s (shapes, finite, 0 ≤ t ≤ T; ``ValueError``
    naming the key), under ``torch.vmap`` too (TorchRL's estimators). At λ = 0 and
    φ_∥ = φ_⊥ = φ it is each swimmer's :class:`~pirl.modules.PhysicistValue`.

    Args:
        phi: the gains (φ_∥, φ_⊥), each ≥ 0.
        beta: weight β ≥ 0 of |s_i|² in the cost.
        cohesion: weight λ ≥ 0 of |s_i − s̄|².
        kappa: the mode diffusivities (κ_∥, κ_⊥) (:func:`pirl.physics.swarm.mode_diffusivities` of the flow's κ_s).
        nu: discount rate ν ≥ 0 (:attr:`gamma` = e^{−νΔ}).
        horizon: episode length T > 0.
        delta: env step Δ in (0, T].
        d: space dimension, 2 or 3.
        dtilde: growth rate D̃ ≥ 0 of E|s|².
        observation_width: each agent's observation size (default d).
        in_keys, out_keys: the observation and time keys, the value key.
    """

    def __init__(
        self,
        phi: Sequence[float],
        *,
        beta: float,
        cohesion: float,
        kappa: Sequence[float],
        nu: float,
        horizon: float,
        delta: float,
        d: int,
        dtilde: float,
        observation_width: int | None = None,
        in_keys: Sequence[NestedKey] = (OBSERVATION_KEY, "time"),
        out_keys: Sequence[NestedKey] = ((GROUP, "state_value"),),
    ):
        phi, kappa = swarm_theory.as_pair("phi", phi), swarm_theory.as_pair("kappa", kappa)
        swarm_theory.check_swarm_physicist(phi, beta, cohesion, kappa, nu, dtilde, d)
        check_real("horizon", horizon, low=0.0, low_open=True)
        check_real("delta", delta, low=0.0, low_open=True, high=horizon)
        width = d if observation_width is None else check_int("observation_width", observation_width, low=d)
        in_keys, out_keys = list(in_keys), list(out_keys)
        if len(in_keys) != 2 or len(out_keys) != 1:
            raise ValueError(
                f"in_keys must be [observation_key, time_key] and out_keys [value_key], got {in_keys} and {out_keys}"
            )
        f64 = torch.float64
        core = SwarmBKValue(
            torch.tensor(phi, dtype=f64),
            beta,
            cohesion,
            torch.tensor(kappa, dtype=f64),
            nu,
            horizon,
            delta,
            float(dtilde),
            d,
            width,
            (in_keys[0], in_keys[1]),
        )
        B, C = core.coefficients(core.horizon, core.phi, core.dtilde, core.kappa)
        if not torch.maximum(B.max(), C) < torch.finfo(torch.float32).max:
            raise ValueError(
                f"phi: the swarm's value overflows float32 over the horizon T = {horizon:g} at phi={phi} "
                f"(a mode with 2*phi + nu < dtilde = {dtilde:g} grows exponentially); use larger gains or a shorter "
                "horizon"
            )
        super().__init__(core, in_keys=in_keys, out_keys=out_keys)
        self.delta = float(delta)
        #: The per-step discount γ = e^{−νΔ} that matches the physicist.
        self.gamma = math.exp(-nu * delta)

    @classmethod
    def from_env(
        cls, env: EnvBase, phi: Sequence[float] | None = None, dtilde: float | None = None, **kwargs
    ) -> SwarmPhysicistValue:
        r"""The physicist of a :class:`~pirl.envs.SwarmEnv` (or a ``TransformedEnv`` over
        one that leaves its observation and time alone): β, ν, T, Δ, d from its flow, λ
        from its swarm, (κ_∥, κ_⊥) from :func:`pirl.physics.swarm.mode_diffusivities`,
        D̃ = D(d+2)(d−1) unless ``dtilde`` is given and the stationary optimal gains
        (:func:`pirl.physics.swarm_theory.stationary_gains`) unless ``phi`` is; ``kwargs`` are
        the constructor's, overriding those read off the env (``nu=…``: another discount rate);
        on the env's device."""
        base = _swarm_env(env)
        flow, swarm = base.config, base.swarm
        if dtilde is None:
            dtilde = theory.dtilde(flow.D, flow.dim)
        if phi is None:
            phi = swarm_theory.stationary_gains(dtilde, flow.beta, swarm.cohesion)
        constants = {
            "beta": flow.beta,
            "cohesion": swarm.cohesion,
            "kappa": mode_diffusivities(base.flow.separation_diffusivity, swarm),
            "nu": flow.nu,
            "horizon": flow.horizon,
            "delta": flow.delta,
            "d": flow.dim,
            "dtilde": dtilde,
            "observation_width": env.observation_spec[OBSERVATION_KEY].shape[-1],
        }
        return cls(phi, **(constants | kwargs)).to(env.device)

    @classmethod
    def stack(cls, values: Sequence[SwarmPhysicistValue]) -> SwarmPhysicistValue:
        """The physicists of a population's P members (of one swarm, flow and discount) as
        one module over a member-major batch: member i's gains on the i-th of P equal
        blocks of rows (:meth:`SwarmBKValue.row_gains`)."""
        first = values[0].module.state_dict()
        for value in values[1:]:
            state = value.module.state_dict()
            if any(not torch.equal(state[key], first[key]) for key in first if key != "phi"):
                raise ValueError("values: a population's physicists may differ in their gains alone")
        stacked = copy.deepcopy(values[0])
        stacked.module.phi = torch.stack([value.module.phi for value in values])
        return stacked

    @property
    def phi(self) -> tuple[float, float]:
        """The gains (φ_∥, φ_⊥)."""
        return tuple(self.module.phi.tolist())

    @property
    def kappa(self) -> tuple[float, float]:
        """The mode diffusivities (κ_∥, κ_⊥)."""
        return tuple(self.module.kappa.tolist())


class _SwarmAction(nn.Module):
    """Gains [..., M, 2] to the env's action: the gains themselves (``gain`` mode, the
    env recomputes the force at every substep) or the force φ_∥ s̄ + φ_⊥ r_i (``vector``)."""

    def __init__(self, action_mode: str, d: int):
        super().__init__()
        self.vector = check_choice("action_mode", action_mode, ("gain", "vector")) == "vector"
        self.d = check_int("d", d, low=2, high=3)

    def action(self, gains: Tensor, observation: Tensor) -> Tensor:
        gains = gains.expand(*observation.shape[:-1], 2)
        if not self.vector:
            return gains.clamp(-ACTION_BOUND, ACTION_BOUND)
        force = swarm_force(observation[..., : self.d], gains[..., :1], gains[..., 1:], dim=-2)
        return force.clamp(-ACTION_BOUND, ACTION_BOUND)


class _ConstantGains(_SwarmAction):
    def __init__(self, gains: Tensor, action_mode: str, d: int):
        super().__init__(action_mode, d)
        self.register_buffer("gains", gains)

    def forward(self, observation: Tensor) -> Tensor:
        return self.action(self.gains.to(observation.dtype), observation)


class _RiccatiGains(_SwarmAction):
    def __init__(
        self, horizon: float, beta: float, cohesion: float, nu: float, dtilde: float, action_mode: str, d: int
    ):
        super().__init__(action_mode, d)
        self.horizon, self.beta, self.cohesion, self.nu, self.dtilde = horizon, beta, cohesion, nu, dtilde

    def forward(self, observation: Tensor, time: Tensor) -> Tensor:
        tau = (self.horizon - time.to(torch.float64)).clamp_min(0.0)
        gains = torch.cat(swarm_theory.optimal_gains(tau, self.beta, self.cohesion, self.nu, self.dtilde), -1)
        return self.action(gains.unsqueeze(-2).to(observation.dtype), observation)


class SwarmPrescribed(TensorDictModule):
    r"""Prescribed control of a swarm at the constant gains (φ_∥, φ_⊥), each in [−5, 5]:
    writes ``("agents", "action")``, the gains [..., M, 2] in ``gain`` mode, the force
    :math:`a_i = φ_∥ s̄ + φ_⊥ r_i` (clamped to [−5, 5]^d) in ``vector`` mode (centralised:
    s̄ is read off every agent's observation)."""

    def __init__(self, gains: Sequence[float], *, action_mode: str = "gain", d: int = 2):
        gains = swarm_theory.as_pair("gains", gains)
        checked = [check_action_gain(f"gains[{i}]", gain) for i, gain in enumerate(gains)]
        module = _ConstantGains(torch.tensor(checked), action_mode, d)
        super().__init__(module, in_keys=[OBSERVATION_KEY], out_keys=[ACTION_KEY])

    @classmethod
    def from_env(cls, env: EnvBase, gains: Sequence[float] | None = None) -> SwarmPrescribed:
        """Prescribed control for ``env`` (its action mode and d), at ``gains``, by default
        the stationary optimal gains (φ*(β), φ*(β + λ)) of :func:`pirl.physics.swarm_theory.stationary_gains`."""
        base = _swarm_env(env, reads_separation=None)
        flow = base.config
        if gains is None:
            gains = swarm_theory.flow_stationary_gains(flow, base.swarm.cohesion)
        return cls(gains, action_mode=flow.action_mode, d=flow.dim).to(env.device)

    @classmethod
    def stack(cls, policies: Sequence[SwarmPrescribed], rows: int) -> SwarmPrescribed:
        """The prescribed controls of a population's P members (of one env) as one over a
        member-major batch of ``rows`` swarms each: member i's gains on its block."""
        stacked = copy.deepcopy(policies[0])
        gains = torch.stack([policy.module.gains for policy in policies]).repeat_interleave(rows, 0)
        stacked.module.gains = gains.unsqueeze(-2)  # [P·rows, 1, 2]: the same for a swarm's agents
        return stacked


class SwarmOptimal(TensorDictModule):
    r"""The team optimum of white BK, :math:`a_i = φ_∥(τ) s̄ + φ_⊥(τ) r_i` with the Riccati
    gains φ_∥ = P(τ; β), φ_⊥ = P(τ; β + λ) (:func:`pirl.physics.swarm_theory.optimal_gains`,
    clamped to [−5, 5]), τ = T − t: it minimises the swimmers' mean discounted cost.
    Writes ``("agents", "action")`` as :class:`SwarmPrescribed`; build it with :meth:`from_env`."""

    def __init__(
        self, *, horizon: float, beta: float, cohesion: float, nu: float, dtilde: float, action_mode: str, d: int
    ):
        for name, value in (("beta", beta), ("cohesion", cohesion), ("nu", nu), ("dtilde", dtilde)):
            check_real(name, value, low=0.0)
        check_real("horizon", horizon, low=0.0, low_open=True)
        module = _RiccatiGains(horizon, beta, cohesion, nu, dtilde, action_mode, d)
        super().__init__(module, in_keys=[OBSERVATION_KEY, "time"], out_keys=[ACTION_KEY])

    @classmethod
    def from_env(cls, env: EnvBase) -> SwarmOptimal:
        """The optimum of ``env``'s flow (white BK only: ``ValueError`` on another) and swarm."""
        base = _swarm_env(env, reads_separation=None)
        flow = base.config
        check_known_optimum(flow, who="SwarmOptimal")
        return cls(
            horizon=flow.horizon,
            beta=flow.beta,
            cohesion=base.swarm.cohesion,
            nu=flow.nu,
            dtilde=theory.dtilde(flow.D, flow.dim),
            action_mode=flow.action_mode,
            d=flow.dim,
        ).to(env.device)
