r"""The 2-D Taylor–Green cellular flow (``taylor_green``) of the smart-microswimmer
literature (Colabrese et al., PRL 118, 158004, 2017; Gustavsson et al., EPJE 2017),
both particles advected:

:math:`u(x, y) = U (\sin x \cos y,\; −\cos x \sin y)`, U = 1 by default. Its
hyperbolic points (x, y) ∈ πℤ² stretch pairs at rate U: below φ ≈ U the return has a
heavy tail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor

from pirl.physics.config import FlowConfig
from pirl.physics.flows.advected import AdvectedPair
from pirl.physics.flows.registry import register_flow
from pirl.validation import check_int


@dataclass
class TaylorGreenConfig(FlowConfig):
    """The Taylor–Green cellular flow, 2-D, both particles advected. ``D`` is the
    physicist's (D̃ = D (d+2)(d−1) = 0.4 unless ``baseline.dtilde`` says otherwise)."""

    name: str = "taylor_green"
    dim: int = 2
    #: the velocity scale U of u = U (sin x cos y, −cos x sin y)
    U: float = 1.0

    RANGES: ClassVar[dict[str, dict[str, Any]]] = {**FlowConfig.RANGES, "U": {"low": -100.0, "high": 100.0}}

    def validate(self, prefix: str = "flow") -> TaylorGreenConfig:
        check_int(f"{prefix}.dim", self.dim, low=2, high=2)
        return super().validate(prefix)


@register_flow
class TaylorGreenFlow(AdvectedPair):
    r"""Taylor–Green flow with both particles advected:
    :math:`u = U (\sin x \cos y,\; −\cos x \sin y)`."""

    config_class = TaylorGreenConfig
    gym_id = "pirl/TaylorGreen-v0"

    def velocity(self, x: Tensor, scale: float = 1.0, out: Tensor | None = None) -> Tensor:
        """``scale`` times the velocity at component-first positions ``x`` [2, ...]; with
        ``out`` written into it (the same rounding either way: (sin·cos)·U)."""
        U = scale * self.config.U
        (sin_x, sin_y), (cos_x, cos_y) = x.sin().unbind(0), x.cos().unbind(0)
        if out is None:
            return torch.stack(((sin_x * cos_y) * U, (cos_x * sin_y) * -U))
        u_x, u_y = out.unbind(0)
        torch.mul(sin_x, cos_y, out=u_x).mul_(U)
        torch.mul(cos_x, sin_y, out=u_y).mul_(-U)
        return out

    def velocity_gradient(self, x: Tensor, scale: float = 1.0) -> Tensor:
        r"""``scale`` times :math:`∂u_i/∂x_j` at component-first positions ``x`` [2, ...],
        shape [2, 2, ...] (traceless):

        .. math::  ∇u = U \begin{pmatrix} \cos x \cos y & −\sin x \sin y \\
                   \sin x \sin y & −\cos x \cos y \end{pmatrix}.
        """
        U = scale * self.config.U
        (sin_x, sin_y), (cos_x, cos_y) = x.sin().unbind(0), x.cos().unbind(0)
        cc, ss = U * cos_x * cos_y, U * sin_x * sin_y
        return torch.stack((torch.stack((cc, -ss)), torch.stack((ss, -cc))))

    def scalar_velocity(self, x: list[float]) -> list[float]:
        U = self.config.U
        return [U * math.sin(x[0]) * math.cos(x[1]), -U * math.cos(x[0]) * math.sin(x[1])]
