r"""Pairs of particles both advected by a steady, 2π-periodic velocity field v(x).

:math:`dx_p = v(x_p)\, dt + \sqrt{κ}\, dW_p`, :math:`dx_a = v(x_a)\, dt + a\, dt + \sqrt{κ}\, dW_a`;
the separation :math:`s = x_p − x_a` diffuses with 2κ. A flow of this kind (ABC,
Taylor–Green) is a subclass that gives the field (:meth:`AdvectedPair.velocity`, its
gradient and a scalar form for the scalar step).
"""

from __future__ import annotations

import math
from abc import abstractmethod
from collections.abc import Iterator
from operator import mul

import torch
from torch import Tensor

from pirl.physics.config import FlowConfig
from pirl.physics.flows.base import Flow, ScalarState, batch_first, float64_normals

#: The largest batch whose pair velocity is evaluated on stacked positions: a few ops
#: fewer than writing them in place, which wins once the copies outweigh the ops.
STACKED_BATCH = 64


class AdvectedPair(Flow):
    r"""Both particles advected by :meth:`velocity`, each with its own noise √κ dW.

    The state keeps x_p (wrapped to [−π, π)^d each step, v being 2π-periodic) and s,
    with x_a = x_p − s, so s keeps full precision however far the pair drifts. The
    passive particle starts uniform in [−π, π)^d. Each substep draws 2d normals of
    standard deviation √(κ dt): the passive particle's d, then the active one's.
    """

    def __init__(self, config: FlowConfig):
        super().__init__(config)
        self.normals_per_substep = 2 * self.dim
        self.extra_start_normals = self.dim  # the passive particle's start
        self.shared_normals = 0  # a steady field: its particles share nothing random

    @abstractmethod
    def velocity(self, x: Tensor, scale: float = 1.0, out: Tensor | None = None) -> Tensor:
        """``scale`` times the velocity at component-first positions ``x`` [d, ...]; with
        ``out`` (of ``x``'s shape, not differentiable) written into it."""

    @abstractmethod
    def velocity_gradient(self, x: Tensor, scale: float = 1.0) -> Tensor:
        r"""``scale`` times :math:`∂v_i/∂x_j` at component-first positions ``x`` [d, ...],
        shape [d, d, ...]."""

    @abstractmethod
    def scalar_velocity(self, x: list[float]) -> list[float]:
        """The velocity at one point, in scalar math (the scalar step's)."""

    @property
    def separation_diffusivity(self) -> float:
        return 2 * self.config.kappa

    def _pair_velocity(self, state, scale: float = 1.0) -> tuple[Tensor, Tensor]:
        """``scale`` times v(x_p) − v(x_a) and v(x_p), component-first [d, N] each (a swarm's:
        [d, M, N] and [d, 1, N], its target x_p [d, 1, N] and swimmers x_a [d, M, N])."""
        xp = state["passive"]
        if xp.shape != state["separation"].shape:  # a swarm: the target, then its swimmers, in one evaluation
            v = self.velocity(torch.cat((xp, xp - state["separation"]), dim=1), scale)
            vp = v[:, :1]
            return vp - v[:, 1:], vp
        # the compiler fuses the stacks away (out= would hinder it), and at a small batch the
        # stacks' copies cost less than the extra ops of writing in place: the same numbers
        if torch.compiler.is_compiling() or xp.shape[-1] <= STACKED_BATCH:
            v = self.velocity(torch.stack((xp, xp - state["separation"]), dim=1), scale)
        else:  # a large eager batch: (x_p, x_a) and the velocity written in place, without the stacks' copies
            x = xp.new_empty((self.dim, 2, *xp.shape[1:]))
            x_passive, x_active = x.unbind(1)
            x_passive.copy_(xp)
            torch.sub(xp, state["separation"], out=x_active)
            v = self.velocity(x, scale, out=torch.empty_like(x))
        vp, va = v.unbind(1)
        return vp - va, vp

    def _initial_extra(self, separation, normals):
        """x_p uniform in [−π, π)^d from normals z: π(2Φ(z) − 1) = π erf(z/√2), wrapped as
        the steps wrap it (float rounding can reach π)."""
        xp = torch.special.erf(normals * math.sqrt(0.5)).mul_(math.pi)
        return {"passive": torch.remainder(xp + math.pi, 2 * math.pi) - math.pi}

    @property
    def noise_std(self) -> float:
        return math.sqrt(self.config.kappa * self.config.dt)

    def _increments(self, noise):
        d = self.dim
        passive = noise[:, :d]
        return passive, passive - noise[:, d:]

    def swarm_increments(self, shared, target, separation):
        """The target's noise, and each separation's (the target's minus its swimmer's)."""
        return target, separation

    def _substep(self, state, control, increments):
        passive_noise, separation_noise = increments
        moved, passive_moved = self._pair_velocity(state, scale=self.config.dt)
        state = dict(
            state,
            passive=(state["passive"] + passive_moved).add_(passive_noise),
            separation=(state["separation"] + moved).add_(control).add_(separation_noise),
        )
        return state, moved

    def _end_step(self, state):
        state["passive"] = torch.remainder(state["passive"] + math.pi, 2 * math.pi) - math.pi
        return state

    def relative_velocity(self, state):
        """v(x_p) − v(x_a) at the current time."""
        return batch_first(self._pair_velocity(state)[0])

    def tangent_increments(self, n: int, generator: torch.Generator, device=None) -> Iterator[Tensor]:
        """dt ∇v(x) along Lagrangian paths :math:`dx = v\\, dt + \\sqrt{κ}\\, dW` from the
        flow's uniform start."""
        cfg = self.config
        x = self.initial_state(n, generator, device, torch.float64)["passive"]
        noise_scale = math.sqrt(cfg.kappa * cfg.dt)
        while True:
            yield self.velocity_gradient(x, scale=cfg.dt)
            x = x + self.velocity(x, scale=cfg.dt) + noise_scale * float64_normals(x.shape, generator, device)

    def scalar_step(self, state: ScalarState, action: list[float], noise: list[list[float]]) -> float:
        d, dt, velocity, components = self.dim, self.config.dt, self.scalar_velocity, range(self.dim)
        (shrink, push), s, xp, weighted_s2 = self.scalar_control(action), state["separation"], state["passive"], 0.0
        for row, weight in zip(noise, self.cost_weights, strict=True):
            vp, va = velocity(xp), velocity([xp[i] - s[i] for i in components])
            s = [shrink * s[i] + (vp[i] - va[i]) * dt + push[i] + row[i] - row[d + i] for i in components]
            xp = [xp[i] + vp[i] * dt + row[i] for i in components]
            weighted_s2 += weight * sum(map(mul, s, s))
        state["separation"], state["passive"] = s, [(x + math.pi) % (2 * math.pi) - math.pi for x in xp]
        return self.scalar_cost(weighted_s2, action)
