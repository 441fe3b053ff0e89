r"""Swarms: M active swimmers after one passive target, all in one realisation of a flow.

The swimmers x_i and the target x_0 share the flow (the same velocity gradient on the BK
flows, the same field on the advected ones), and the separations s_i = x_0 − x_i move as
the pair's separation does, each under its own swimmer's force:

.. math::  ds_i = (\text{the flow's relative displacement of } s_i) − a_i\, dt + dη_0 − dη_i,

with the target's noise dη_0 common to every s_i and each swimmer's dη_i its own. The
flow's separation diffusivity κ_s (κ on the BK flows, 2κ on the advected ones) is split:
the target carries f κ_s, each swimmer (1 − f) κ_s, f = ``target_noise``; so every s_i
alone has the single swimmer's law, whatever f and M. The mean separation s̄ and the
relative ones r_i = s_i − s̄ then diffuse with (:func:`mode_diffusivities`)

.. math::  κ_∥ = f κ_s + (1 − f) κ_s / M,  \qquad  κ_⊥ = (1 − f) κ_s (1 − 1/M).

The action of each swimmer is, in ``gain`` mode, two gains (φ_∥, φ_⊥) with the force
:math:`a_i = φ_∥ \bar s + φ_⊥ (s_i − \bar s)`, recomputed at every substep as the pair's
φ s is (at M = 1 it is the pair's a = φ_∥ s); in ``vector`` mode a force held over the step.
Swimmer i's cost of a step is the pair's plus the cohesion λ|s_i − s̄|²:

.. math::  c_{i,k} = \sum_j w_j \bigl(|a_{ij}|^2 + β|s_{ij}|^2 + λ|s_{ij} − \bar s_j|^2\bigr),

the right-endpoint substep sum with the pair's weights w_j = dt e^{−ν j dt}.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from pirl.physics.config import FlowConfig
from pirl.physics.flows.base import Flow, State, batch_first, unit_vectors
from pirl.validation import check_int, check_real

#: The most swimmers one swarm may have.
MAX_SWIMMERS = 1024
#: The largest cohesion weight λ (β's bound: a float32 episode stays finite).
MAX_COHESION = 100.0


@dataclass
class SwarmConfig:
    """What makes a swarm of the pair problem: the schema of the Hydra ``swarm`` group.

    Attributes:
        swimmers: M, the number of swimmers after the one target.
        cohesion: λ, the weight of |s_i − s̄|² in each swimmer's cost.
        target_noise: f, the share of the separation diffusivity the target carries
            (common to every s_i); each swimmer carries 1 − f of its own.
        observe_mean: each swimmer also observes the mean separation s̄.
        neighbours: k, each swimmer also observes its k nearest swimmers' relative
            positions x_j − x_i = s_i − s_j, nearest first.
    """

    swimmers: int = 4
    cohesion: float = 0.0
    target_noise: float = 0.5
    observe_mean: bool = False
    neighbours: int = 0

    def validate(self, prefix: str = "swarm") -> SwarmConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        check_int(f"{prefix}.swimmers", self.swimmers, low=1, high=MAX_SWIMMERS)
        check_real(f"{prefix}.cohesion", self.cohesion, low=0.0, high=MAX_COHESION)
        check_real(f"{prefix}.target_noise", self.target_noise, low=0.0, high=1.0)
        if not isinstance(self.observe_mean, bool):
            raise ValueError(f"{prefix}.observe_mean must be true or false, got {self.observe_mean!r}")
        check_int(f"{prefix}.neighbours", self.neighbours, low=0, high=self.swimmers - 1)
        return self

    def observation_dim(self, flow: FlowConfig) -> int:
        """The width of one swimmer's observation: the pair's (s_i, then its relative
        velocity if observed), then s̄ if observed, then the k neighbours' positions."""
        return flow.dim * (len(flow.observe) + self.observe_mean + self.neighbours)


def mode_diffusivities(separation_diffusivity: float, swarm: SwarmConfig) -> tuple[float, float]:
    r"""(κ_∥, κ_⊥): the diffusivities of the mean separation s̄ and of each relative one
    r_i = s_i − s̄, :math:`κ_∥ = fκ_s + (1−f)κ_s/M`, :math:`κ_⊥ = (1−f)κ_s(1 − 1/M)`, from the
    flow's separation diffusivity κ_s (:attr:`~pirl.physics.flows.base.Flow.separation_diffusivity`)."""
    f, m = swarm.target_noise, swarm.swimmers
    own = (1 - f) * separation_diffusivity
    return f * separation_diffusivity + own / m, own * (1 - 1 / m)


def swarm_force(
    separation: Tensor, phi_par: Tensor | float, phi_perp: Tensor | float, dim: int, mean: Tensor | None = None
) -> Tensor:
    """The gain mode's force :math:`a_i = φ_∥ \bar s + φ_⊥ (s_i − \bar s)` of the separations
    ``separation`` with the swimmers along ``dim`` (s̄ their mean there, or ``mean`` where the
    caller has it); the gains broadcast against it. The one form of it: the env's substeps
    and the swarm's vector-mode controls."""
    if mean is None:
        mean = separation.mean(dim, keepdim=True)
    return torch.addcmul(mean * (phi_par - phi_perp), separation, phi_perp)


class SwarmFlow(Flow):
    """M separations s_i in one realisation of the pair flow ``pair``, batched over envs.

    The state is the pair flow's with a swimmer axis: the separations component-first
    [d, M, N], what the particles share with a singleton one ([d, d, 1, N] for the colored
    gradient, [d, 1, N] for the advected target). Each substep is the pair flow's own
    :meth:`~pirl.physics.flows.base.Flow._substep` on it (broadcast over the swimmers), with
    the increments :meth:`~pirl.physics.flows.base.Flow.swarm_increments` makes of the
    step's normals: per env and substep the flow's shared ones, then the target's d, then
    the swimmers' M·d, all drawn in one call as the pair flow draws its own.
    """

    def __init__(self, pair: Flow, swarm: SwarmConfig):
        if pair.shared_normals is None:
            raise ValueError(f"flow {pair.config.name!r} cannot carry a swarm (it defines no swarm_increments)")
        self.velocity_from_steps = pair.velocity_from_steps
        super().__init__(pair.config)
        self.pair, self.swarm = pair, swarm.validate()
        d, m = self.dim, swarm.swimmers
        self.action_dim = 2 if self.gain_mode else d
        self.normals_per_substep = pair.shared_normals + d + m * d
        self.extra_start_normals = (m - 1) * d + pair.extra_start_normals
        kappa_s = pair.separation_diffusivity
        self._target_scale = math.sqrt(swarm.target_noise * kappa_s)
        self._swimmer_scale = math.sqrt((1 - swarm.target_noise) * kappa_s)

    @property
    def separation_diffusivity(self) -> float:
        return self.pair.separation_diffusivity

    @property
    def noise_std(self) -> float:
        return math.sqrt(self.config.dt)

    def start_from_normals(self, normals: Tensor) -> State:
        """Fresh states from normals [n, normals_per_start]: each swimmer's s_i = s0 z_i/|z_i|
        from its d (swimmer-major), then the pair flow's own start from the rest."""
        d, m, n = self.dim, self.swarm.swimmers, normals.shape[0]
        z = normals.T.contiguous()
        directions = z[: m * d].view(m, d, n).transpose(0, 1)
        s = (self.config.s0 * unit_vectors(directions, dim=0)).contiguous()
        extra = self.pair._initial_extra(s[:, 0], z[m * d :])
        state = {"separation": s, **{key: value.unsqueeze(-2) for key, value in extra.items()}}
        if self.mean_velocity:
            state["mean_velocity"] = torch.zeros_like(s)
        return state

    def _increments(self, noise: Tensor) -> tuple[Tensor, ...]:
        shared, d = self.pair.shared_normals, self.dim
        target = noise[:, shared : shared + d].unsqueeze(-2) * self._target_scale
        swimmers = noise[:, shared + d :].unflatten(1, (d, self.swarm.swimmers)) * self._swimmer_scale
        return self.pair.swarm_increments(noise[:, :shared], target, target - swimmers)

    def _substep(self, state: State, control: Tensor, increments: tuple[Tensor, ...]) -> tuple[State, Tensor]:
        return self.pair._substep(state, control, increments)

    def _end_step(self, state: State) -> State:
        return self.pair._end_step(state)

    def _advance(self, state: State, action: Tensor, noise: Tensor) -> tuple[State, Tensor]:
        """The step of every swarm under ``action`` [N, M, action_dim]; the cost [N, M]."""
        cfg, dt, cohesion = self.config, self.config.dt, self.swarm.cohesion
        increments = self._increments(noise)
        s = state["separation"]
        if self.gain_mode:
            gains = (action[..., 0].T, action[..., 1].T)  # [M, N] each
            force = swarm_force(s, *gains, dim=1)
        else:
            force = batch_first(action)  # held over the step
            control = force * -dt
        weighted = torch.zeros_like(s[0])
        displacement = torch.zeros_like(s) if self.mean_velocity else None
        per_substep = zip(*(x.unbind(0) for x in increments), strict=True)
        for weight, substep_increments in zip(self.cost_weights, per_substep, strict=True):
            if self.gain_mode:
                control = force * -dt
            state, moved = self._substep(state, control, substep_increments)
            s = state["separation"]
            rate = cfg.beta * s.square().sum(0)
            mean = s.mean(1, keepdim=True) if cohesion or self.gain_mode else None  # s̄, once a substep
            if cohesion:
                rate.add_((s - mean).square().sum(0), alpha=cohesion)
            if self.gain_mode:  # the force at the substep's end: its cost, and the next substep's push
                force = swarm_force(s, *gains, dim=1, mean=mean)
                rate.add_(force.square().sum(0))
            weighted.add_(rate, alpha=weight)
            if displacement is not None:
                displacement.add_(moved)
        if not self.gain_mode:
            weighted.add_(force.square().sum(0), alpha=self._weights_sum)
        if displacement is not None:
            state["mean_velocity"] = displacement / cfg.delta
        return self._end_step(state), weighted.T

    def mean_separation(self, state: State) -> Tensor:
        """s̄, the swimmers' mean separation, shape [N, d]."""
        return state["separation"].mean(1).T

    def relative_velocity(self, state: State) -> Tensor:
        """Each pair's relative flow velocity, shape [N, M, d]."""
        return self.pair.relative_velocity(state)
