r"""The colored Batchelor–Kraichnan flow (``bk_colored``): the BK gradient through an
Ornstein–Uhlenbeck filter of correlation time τ, what the authors' code simulates and
what the paper's BK numbers come from.

:math:`dσ = −σ/τ\, dt + dΣ/τ`, :math:`ds = σ s\, dt − a\, dt + \sqrt{κ}\, dW`, dΣ the
white gradient increment of :mod:`pirl.physics.flows.bk`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from operator import mul

import torch
from torch import Tensor

from pirl.physics.flows.base import ScalarState, State, batch_first
from pirl.physics.flows.bk import BKConfig, BKFlow, gradient_increments, matvec
from pirl.physics.flows.registry import register_flow
from pirl.validation import check_real


@dataclass
class BKColoredConfig(BKConfig):
    """Batchelor–Kraichnan gradient through an Ornstein–Uhlenbeck filter of time τ."""

    name: str = "bk_colored"
    #: correlation time τ of the Ornstein–Uhlenbeck filter of the gradient
    tau: float = 1.0

    def validate(self, prefix: str = "flow") -> BKColoredConfig:
        check_real(f"{prefix}.tau", self.tau, low=self.dt, high=1e6)
        return super().validate(prefix)


@register_flow
class ColoredBK(BKFlow):
    r"""BK gradient through an Ornstein–Uhlenbeck filter of correlation time τ:

    :math:`dσ = −σ/τ\, dt + dΣ/τ`, :math:`ds = σ s\, dt − a\, dt + \sqrt{κ}\, dW`.
    σ starts from the stationary law of the discretised filter, covariance
    :math:`E[dΣ dΣ]/(dt (2τ − dt))`, so it is exactly stationary under the scheme.
    """

    config_class = BKColoredConfig
    gym_id = "pirl/BKColored-v0"

    def __init__(self, config: BKColoredConfig):
        super().__init__(config)
        self.extra_start_normals = self.dim * self.dim  # the gradient's start G

    @property
    def gradient_scale(self) -> float:
        """1/τ: the filter's input is dΣ/τ."""
        return 1.0 / self.config.tau

    def _initial_extra(self, separation, normals):
        cfg = self.config
        d, n = separation.shape
        G = normals.reshape(d, d, n)
        return {"gradient": gradient_increments(G, cfg.D, 1.0 / math.sqrt(2 * cfg.tau - cfg.dt))}

    def next_gradient(self, sigma: Tensor, dsigma_over_tau: Tensor) -> Tensor:
        """The filter's substep :math:`σ + (dΣ − σ dt)/τ`, from the increment dΣ/τ."""
        return torch.add(dsigma_over_tau, sigma, alpha=1 - self.config.dt / self.config.tau)

    def _substep(self, state, control, increments):
        dsigma_over_tau, thermal = increments
        s, sigma = state["separation"], state["gradient"]
        moved = matvec(sigma, s) * self.config.dt
        state = dict(
            state,
            separation=(s + moved).add_(control).add_(thermal),
            gradient=self.next_gradient(sigma, dsigma_over_tau),
        )
        return state, moved

    def _tangent(self, state: State, increment: Tensor) -> Tensor:
        tangent = state["gradient"] * self.config.dt
        state["gradient"] = self.next_gradient(state["gradient"], increment)
        return tangent

    def relative_velocity(self, state):
        """σ s at the current time."""
        return batch_first(matvec(state["gradient"], state["separation"]))

    def scalar_step(self, state: ScalarState, action: list[float], noise: list[list[float]]) -> float:
        cfg, d, rows = self.config, self.dim, self._rows
        dt, thermal, keep = cfg.dt, math.sqrt(cfg.kappa), 1 - cfg.dt / cfg.tau
        (shrink, push), s, weighted_s2 = self.scalar_control(action), state["separation"], 0.0
        sigma = [x for sigma_row in state["gradient"] for x in sigma_row]  # flat, row-major
        for row, weight in zip(noise, self.cost_weights, strict=True):
            s = [
                shrink * x + sum(map(mul, sigma[r], s)) * dt + p + thermal * t
                for r, x, p, t in zip(rows, s, push, row[d * d :], strict=True)
            ]
            sigma = [g + keep * x for g, x in zip(self.scalar_gradient_increment(row), sigma, strict=True)]
            weighted_s2 += weight * sum(map(mul, s, s))
        state["separation"], state["gradient"] = s, [sigma[r] for r in rows]
        return self.scalar_cost(weighted_s2, action)
