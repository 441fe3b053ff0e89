r"""The physicist: the Batchelor–Kraichnan value of prescribed control as a TorchRL critic.

For the gain φ held fixed, τ = T − t the time to go and s the separation,

.. math::  V_φ(t, \mathbf s) = −\bigl(B(τ)\,|\mathbf s|^2 + C(τ)\bigr),

with B and C from :func:`pirl.physics.theory.value_coefficients` (eq. b-BK-1 of the
paper). It is the exact expected discounted return-to-go of prescribed control on
white BK and the paper's approximation elsewhere. Nothing in it is learned: the
module holds buffers only, so it drops into TorchRL's estimators and losses as a
fixed critic. φ may differ per batch element (one physicist per env of a batch).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn

from pirl.physics import theory
from pirl.physics.config import FlowConfig
from pirl.validation import check_real


class _BKValue(nn.Module):
    """:math:`V_φ(t, s)` from the separation (first d components) and the time."""

    def __init__(
        self,
        phi: Tensor,
        beta: float,
        kappa: float,
        nu: float,
        horizon: float,
        dtilde: float,
        d: int,
        dtype: torch.dtype,
    ):
        super().__init__()
        self.d = d
        self.register_buffer("phi", phi.to(dtype))
        for name, value in (
            ("beta", beta),
            ("kappa", kappa),
            ("nu", nu),
            ("horizon", horizon),
            ("dtilde", dtilde),
        ):
            self.register_buffer(name, torch.tensor(float(value), dtype=dtype))

    def forward(self, observation: Tensor, time: Tensor) -> Tensor:
        if observation.shape[-1] < self.d:
            raise ValueError(
                f"observation must hold the {self.d}-dimensional separation in its first components, "
                f"got trailing size {observation.shape[-1]}"
            )
        f64 = torch.float64
        s2 = observation[..., : self.d].to(f64).square().sum(-1, keepdim=True)
        tau = (self.horizon.to(f64) - time.to(f64)).clamp_min(0.0)
        B, C = theory.value_coefficients_unchecked(
            tau,
            self.phi.to(f64),
            self.beta.to(f64),
            self.kappa.to(f64),
            self.nu.to(f64),
            self.dtilde.to(f64),
            self.d,
        )
        return (-(B * s2 + C)).to(self.phi.dtype)


def _gains(phi: float | Sequence[float] | Tensor, dtilde: float) -> Tensor:
    """φ as a float64 tensor (a per-element φ gains a trailing 1, to broadcast with the
    [..., 1] value), each gain checked against 2φ > D̃, its index named."""
    if isinstance(phi, str) or not isinstance(phi, (Tensor, Sequence)):
        return torch.tensor(theory.check_gain(phi, dtilde), dtype=torch.float64)
    gains = torch.as_tensor(phi, dtype=torch.float64).detach().cpu()
    if gains.ndim == 0:
        theory.check_gain(gains.item(), dtilde)
        return gains
    if gains.numel() == 0:
        raise ValueError("phi must hold at least one gain, got an empty tensor")
    for index in itertools.product(*map(range, gains.shape)):
        try:
            theory.check_gain(gains[index].item(), dtilde)
        except ValueError as err:
            raise ValueError(f"phi{list(index)}: {err}") from None
    return gains.unsqueeze(-1)


class PhysicistValue(TensorDictModule):
    r"""The analytic critic :math:`V_φ(t, \mathbf s) = −(B(τ)|\mathbf s|^2 + C(τ))`, τ = T − t.

    Reads the separation (the first ``d`` components of ``in_keys[0]``, the
    env's ``observation``) and the time (``in_keys[1]``, shape [..., 1]) and writes
    ``out_keys[0]`` (``state_value``, shape [..., 1]) for any batch shape. Its
    parameters are buffers (zero trainable parameters): it follows
    ``.to(device)`` and ``.to(dtype)``, computes in float64 and returns the
    buffers' dtype. Past the horizon (τ < 0) it returns 0.

    Use it as ``value_network`` of :class:`~torchrl.objectives.value.GAE`,
    :class:`~torchrl.objectives.value.TD0Estimator` or
    :class:`~torchrl.objectives.value.TDLambdaEstimator`, or as ``critic_network``
    of ``A2CLoss(critic_coeff=None)`` / ``ClipPPOLoss(critic_coeff=0.0)``, with the
    discount :attr:`gamma` = e^{−νΔ}; :mod:`pirl.objectives` presets both losses.

    Args:
        phi: the prescribed gain φ; needs 2φ > D̃. A sequence or tensor gives one
            gain per batch element: its shape must broadcast with the trailing batch
            dimensions of the input (``[N]`` for a batch ``[T, N]`` of ``N`` envs);
            each gain is checked and a bad one named by its index.
        beta: weight β ≥ 0 of |s|² in the cost.
        kappa: separation diffusivity κ ≥ 0.
        nu: discount rate ν ≥ 0.
        horizon: episode length T > 0.
        delta: environment step Δ > 0 (for :attr:`gamma`).
        d: space dimension, 2 or 3.
        dtilde: growth rate D̃ ≥ 0 of E|s|² (D(d+2)(d−1) on BK).
        in_keys: the observation and time keys.
        out_keys: the value key.
        dtype: dtype of the buffers and of the output (default: torch's default
            dtype); build in float64 for a float64 critic, since ``.double()``
            cannot restore digits already rounded to float32.

    Example:
        >>> value = PhysicistValue.from_config(flow_config("bk"))  # φ* = 0.574, D̃ = 0.4
        >>> value(SwimmerEnv("bk", num_envs=8).reset())["state_value"].shape
        torch.Size([8, 1])
    """

    def __init__(
        self,
        phi: float | Sequence[float] | Tensor,
        *,
        beta: float,
        kappa: float,
        nu: float,
        horizon: float,
        delta: float,
        d: int,
        dtilde: float,
        in_keys: Sequence[NestedKey] = ("observation", "time"),
        out_keys: Sequence[NestedKey] = ("state_value",),
        dtype: torch.dtype | None = None,
    ):
        gains = _gains(phi, dtilde)
        # every gain is checked by now: the first stands for them in the other checks
        theory.check_physicist(gains.flatten()[0].item(), beta, kappa, nu, dtilde, d)
        check_real("horizon", horizon, low=0.0, low_open=True)
        check_real("delta", delta, low=0.0, low_open=True, high=horizon)
        in_keys, out_keys = list(in_keys), list(out_keys)
        if len(in_keys) != 2 or len(out_keys) != 1:
            raise ValueError(
                f"in_keys must be [observation_key, time_key] and out_keys [value_key], got {in_keys} and {out_keys}"
            )
        dtype = torch.get_default_dtype() if dtype is None else dtype
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating-point dtype, got {dtype}")
        core = _BKValue(gains, beta, kappa, nu, horizon, dtilde, d, dtype)
        super().__init__(core, in_keys=in_keys, out_keys=out_keys)
        self.delta = float(delta)
        #: The per-step discount γ = e^{−νΔ} that matches the physicist (from the
        #: constructor's ν and Δ, so float32 buffers do not round it).
        self.gamma = math.exp(-nu * delta)

    @classmethod
    def from_config(
        cls,
        flow: FlowConfig,
        phi: float | Sequence[float] | Tensor | None = None,
        dtilde: float | None = None,
        *,
        nu: float | None = None,
        in_keys: Sequence[NestedKey] = ("observation", "time"),
        out_keys: Sequence[NestedKey] = ("state_value",),
        dtype: torch.dtype | None = None,
    ) -> PhysicistValue:
        r"""The physicist of a flow configuration: β, κ, ν, T, Δ and d from ``flow``,
        D̃ = D(d+2)(d−1) unless ``dtilde`` is given,
        :math:`φ = φ^* = (\tilde D + \sqrt{\tilde D^2 + 4β})/2` unless ``phi`` is, and
        the flow's ν unless ``nu`` is (the discount rate of the return it values)."""
        flow = flow.validate()
        if flow.observe[0] != "separation":
            raise ValueError(f"the physicist reads the separation: flow.observe must include it, got {flow.observe}")
        if dtilde is None:
            dtilde = theory.dtilde(flow.D, flow.dim)
        if phi is None:
            phi = theory.optimal_gain(dtilde, flow.beta)
        return cls(
            phi,
            beta=flow.beta,
            kappa=flow.kappa,
            nu=flow.nu if nu is None else nu,
            horizon=flow.horizon,
            delta=flow.delta,
            d=flow.dim,
            dtilde=dtilde,
            in_keys=in_keys,
            out_keys=out_keys,
            dtype=dtype,
        )

    @property
    def phi(self) -> float | Tensor:
        """The prescribed gain φ: a float, or the per-element gains in the shape given."""
        phi = self.module.phi
        return phi.item() if phi.ndim == 0 else phi.squeeze(-1)

    @property
    def dtilde(self) -> float:
        """The growth rate D̃ of E|s|²."""
        return self.module.dtilde.item()
