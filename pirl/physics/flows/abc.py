r"""The Arnold–Beltrami–Childress flow (``abc``), 3-D, both particles advected:

:math:`v = (A \sin z + C \cos y,\; B \sin x + A \cos z,\; C \sin y + B \cos x)`,
A, B, C = 1, 0.7, 0.43 by default.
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
class ABCConfig(FlowConfig):
    """Arnold–Beltrami–Childress flow, 3-D, both particles advected. ``D`` is the
    physicist's (D̃ = D (d+2)(d−1) = 1.0, the authors' choice)."""

    name: str = "abc"
    dim: int = 3
    #: the amplitudes of v = (A sin z + C cos y, B sin x + A cos z, C sin y + B cos x)
    A: float = 1.0
    B: float = 0.7
    C: float = 0.43

    RANGES: ClassVar[dict[str, dict[str, Any]]] = {
        **FlowConfig.RANGES,
        **{key: {"low": -100.0, "high": 100.0} for key in ("A", "B", "C")},
    }

    def validate(self, prefix: str = "flow") -> ABCConfig:
        check_int(f"{prefix}.dim", self.dim, low=3, high=3)
        return super().validate(prefix)


@register_flow
class ABCFlow(AdvectedPair):
    r"""Arnold–Beltrami–Childress flow with both particles advected:

    :math:`dx_p = v(x_p) dt + \sqrt{κ} dW_p`, :math:`dx_a = v(x_a) dt + a\,dt + \sqrt{κ} dW_a`,
    :math:`v = (A \sin z + C \cos y,\; B \sin x + A \cos z,\; C \sin y + B \cos x)`.
    """

    config_class = ABCConfig
    gym_id = "pirl/ABC-v0"

    def __init__(self, config: ABCConfig):
        super().__init__(config)
        self._amplitudes = (config.A, config.B, config.C)
        self._weights: dict[tuple, Tensor] = {}

    def velocity(self, x: Tensor, scale: float = 1.0, out: Tensor | None = None) -> Tensor:
        """``scale`` times the ABC velocity at component-first positions ``x`` [3, ...];
        with ``out`` (of ``x``'s shape, not differentiable) written into it, without
        the copy that stacking the three components costs."""
        A, B, C = (scale * amp for amp in self._amplitudes)
        # component k = w_i sin(x_i) + w_j cos(x_j), i = k + 2 and j = k + 1 (mod 3), where
        # each coordinate's sine and cosine share one amplitude w = (B, C, A): one pass
        # scales the three sines
        weights = (B, C, A)
        sin = x.sin().mul_(self._weights_tensor(weights, x)).unbind(0)
        cos = x.cos().unbind(0)
        rows = [(sin[(k + 2) % 3], cos[(k + 1) % 3], weights[(k + 1) % 3]) for k in range(3)]
        if out is None:
            return torch.stack([torch.add(sin_i, cos_j, alpha=w) for sin_i, cos_j, w in rows])
        for out_k, (sin_i, cos_j, w) in zip(out.unbind(0), rows, strict=True):
            torch.add(sin_i, cos_j, alpha=w, out=out_k)
        return out

    def _weights_tensor(self, weights: tuple[float, float, float], x: Tensor) -> Tensor:
        """``weights`` as a tensor [3, 1, …] that broadcasts against ``x``, kept per weights,
        shape, dtype and device (a new one per substep would be a sizeable part of a small
        batch's step); made afresh under ``torch.compile``, to which it is a constant."""

        def make() -> Tensor:
            return x.new_tensor(weights).view(3, *(1,) * (x.ndim - 1))

        if torch.compiler.is_compiling():
            return make()
        key = (weights, x.ndim, x.dtype, x.device)
        if key not in self._weights:
            self._weights[key] = make()
        return self._weights[key]

    def velocity_gradient(self, x: Tensor, scale: float = 1.0) -> Tensor:
        r"""``scale`` times :math:`∂v_i/∂x_j` at component-first positions ``x`` [3, ...],
        shape [3, 3, ...] (traceless):

        .. math::  ∇v = \begin{pmatrix} 0 & −C\sin y & A\cos z \\ B\cos x & 0 & −A\sin z \\
                   −B\sin x & C\cos y & 0 \end{pmatrix}.
        """
        A, B, C = (scale * amp for amp in self._amplitudes)
        sin, cos = x.sin(), x.cos()
        zero = torch.zeros_like(x[0])
        return torch.stack(
            (
                torch.stack((zero, -C * sin[1], A * cos[2])),
                torch.stack((B * cos[0], zero, -A * sin[2])),
                torch.stack((-B * sin[0], C * cos[1], zero)),
            )
        )

    def scalar_velocity(self, x: list[float]) -> list[float]:
        A, B, C = self._amplitudes
        return [
            A * math.sin(x[2]) + C * math.cos(x[1]),
            B * math.sin(x[0]) + A * math.cos(x[2]),
            C * math.sin(x[1]) + B * math.cos(x[0]),
        ]
