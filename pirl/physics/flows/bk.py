r"""The white-in-time Batchelor–Kraichnan flow (``bk``), the theory's flow, d = 2 or 3.

:math:`ds = dΣ\, s − a\, dt + \sqrt{κ}\, dW`, with the velocity-gradient increment
:math:`E[dΣ_{ij} dΣ_{kl}] = D[(d+1)δ_{ik}δ_{jl} − δ_{ij}δ_{kl} − δ_{il}δ_{jk}]\,dt`.
Itô and Stratonovich agree for this gradient, and
:math:`dE|s|^2/dt = (\tilde D − 2φ) E|s|^2 + dκ` under the gain φ,
:math:`\tilde D = D(d+2)(d−1)`. Its optimal control is known (the Riccati gain).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from operator import add, mul

import torch
from torch import Tensor

from pirl.physics.config import FlowConfig
from pirl.physics.flows.base import Flow, ScalarState, State, float64_normals
from pirl.physics.flows.registry import register_flow
from pirl.validation import check_int


@dataclass
class BKConfig(FlowConfig):
    """White-in-time Batchelor–Kraichnan flow, d = 2 or 3."""

    name: str = "bk"

    def validate(self, prefix: str = "flow") -> BKConfig:
        check_int(f"{prefix}.dim", self.dim, low=2, high=3)
        return super().validate(prefix)


def gradient_coefficients(D: float, d: int, scale: float = 1.0) -> tuple[float, float, float]:
    r"""The coefficients (a, b, c) of :math:`dΣ = a G + b G^\top − c\,\mathrm{tr}(G) I`:
    :math:`a, b = (\sqrt{Dd} \pm \sqrt{D(d+2)})/2`, :math:`c = \sqrt{D/d}`, times ``scale``."""
    a = scale * (math.sqrt(D * d) + math.sqrt(D * (d + 2))) / 2
    b = scale * (math.sqrt(D * d) - math.sqrt(D * (d + 2))) / 2
    return a, b, scale * math.sqrt(D / d)


def gradient_increments(G: Tensor, D: float, scale: float = 1.0) -> Tensor:
    r"""BK velocity-gradient increments from iid normal matrices ``G`` [..., d, d, N],
    times ``scale`` (folded into the coefficients: no pass of its own).

    :math:`dΣ = a G + b G^\top - \sqrt{D/d}\,\mathrm{tr}(G) I` (:func:`gradient_coefficients`),
    so that :math:`E[dΣ_{ij} dΣ_{kl}] = D[(d+1)δ_{ik}δ_{jl} − δ_{ij}δ_{kl} − δ_{il}δ_{jk}]\,\mathrm{Var}(G)`;
    it is traceless.
    """
    a, b, c = gradient_coefficients(D, G.shape[-2], scale)
    out = torch.add(a * G, G.transpose(-2, -3), alpha=b)
    trace = G.diagonal(dim1=-3, dim2=-2).sum(-1)
    diagonal = out.diagonal(dim1=-3, dim2=-2)
    diagonal -= c * trace.unsqueeze(-1)
    return out


def matvec(M: Tensor, s: Tensor) -> Tensor:
    """Batched M s for component-first matrices [d, d, N] and vectors [d, N] (s broadcast
    over M's rows: no op of its own to unsqueeze it)."""
    return (M * s).sum(1)


class BKFlow(Flow):
    """Noise layout shared by the BK flows: d² gradient normals then d thermal ones,
    all drawn with standard deviation √dt; the gradient increments are those of
    :func:`gradient_increments` times ``gradient_scale``."""

    #: factor on the gradient increments dΣ (1/τ for the colored flow)
    gradient_scale = 1.0

    def __init__(self, config: BKConfig):
        super().__init__(config)
        d = self.dim
        self.normals_per_substep = d * d + d
        self.shared_normals = d * d
        # what the scalar steps read of dΣ = a G + b Gᵀ − c tr(G) I, once: its coefficients,
        # where Gᵀ's entries sit in G's row-major row, G's diagonal, and the rows of a d×d matrix
        self._scalar_coefficients = gradient_coefficients(config.D, d, self.gradient_scale)
        self._transposed = [k * d + i for i in range(d) for k in range(d)]
        self._diagonal = range(0, d * d, d + 1)
        self._rows = [slice(i * d, (i + 1) * d) for i in range(d)]

    @property
    def noise_std(self) -> float:
        return math.sqrt(self.config.dt)

    def _increments(self, noise: Tensor) -> tuple[Tensor, Tensor]:
        d = self.dim
        thermal = noise[:, d * d :] * math.sqrt(self.config.kappa)
        return self._gradient_increments(noise[:, : d * d]), thermal

    def _gradient_increments(self, normals: Tensor) -> Tensor:
        """dΣ (times :attr:`gradient_scale`) [n_sub, d, d, ...] from the substeps' d² normals [n_sub, d², ...]."""
        return gradient_increments(normals.unflatten(1, (self.dim, self.dim)), self.config.D, self.gradient_scale)

    def swarm_increments(self, shared, target, separation):
        """The gradient shared by the env's particles (a singleton swimmer axis), the thermal
        noise of each separation (the target's in all of them)."""
        return self._gradient_increments(shared).unsqueeze(-2), separation

    def scalar_gradient_increment(self, row: list[float]) -> list[float]:
        """:func:`gradient_increments` in scalar math: a substep's row of normals (G
        row-major first) to dΣ times ``gradient_scale``, a flat row-major list."""
        a, b, c = self._scalar_coefficients
        trace = c * sum(row[i] for i in self._diagonal)
        out = [a * g + b * row[t] for g, t in zip(row, self._transposed, strict=False)]
        for i in self._diagonal:
            out[i] -= trace
        return out

    def tangent_increments(self, n: int, generator: torch.Generator, device=None) -> Iterator[Tensor]:
        """The gradient increments the flow's own substeps use (dΣ, or σ dt on the
        colored flow), along paths started from the flow's start."""
        cfg = self.config
        state = self.initial_state(n, generator, device, torch.float64)
        while True:
            G = float64_normals((cfg.n_substeps, self.dim, self.dim, n), generator, device)
            for increment in gradient_increments(G, cfg.D, math.sqrt(cfg.dt) * self.gradient_scale):
                yield self._tangent(state, increment)

    def _tangent(self, state: State, increment: Tensor) -> Tensor:
        """The tangent increment of one substep from the scaled gradient increment
        (updating ``state`` where the flow carries one)."""
        return increment


@register_flow
class WhiteBK(BKFlow):
    r"""White-in-time Batchelor–Kraichnan flow: :math:`ds = dΣ\, s − a\, dt + \sqrt{κ}\, dW`.

    The observed relative velocity is the mean over the last step, Σ dΣ s / Δ.
    """

    config_class = BKConfig
    gym_id = "pirl/BK-v0"
    velocity_from_steps = True
    has_known_optimum = True

    def _substep(self, state, control, increments):
        dsigma, thermal = increments
        s = state["separation"]
        moved = matvec(dsigma, s)
        return dict(state, separation=(s + moved).add_(control).add_(thermal)), moved

    def scalar_step(self, state: ScalarState, action: list[float], noise: list[list[float]]) -> float:
        d, rows, thermal = self.dim, self._rows, math.sqrt(self.config.kappa)
        (shrink, push), s, weighted_s2 = self.scalar_control(action), state["separation"], 0.0
        displacement = [0.0] * d if self.mean_velocity else None
        for row, weight in zip(noise, self.cost_weights, strict=True):
            dsigma = self.scalar_gradient_increment(row)
            moved = [sum(map(mul, dsigma[r], s)) for r in rows]
            s = [shrink * x + m + p + thermal * t for x, m, p, t in zip(s, moved, push, row[d * d :], strict=True)]
            weighted_s2 += weight * sum(map(mul, s, s))
            if displacement is not None:
                displacement = list(map(add, displacement, moved))
        state["separation"] = s
        if displacement is not None:
            state["mean_velocity"] = [x / self.config.delta for x in displacement]
        return self.scalar_cost(weighted_s2, action)
