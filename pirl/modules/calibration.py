r"""The calibrated physicist: its constants D̃ (and κ) refitted to the batches it values.

The closed form :math:`V(t, \mathbf s) = −\bigl(B(τ; φ, \tilde D)\,|\mathbf s|^2 + C(τ; φ, \tilde D, κ)\bigr)`
(:func:`pirl.physics.theory.value_coefficients_unchecked`) is exact on white BK and a
model elsewhere, where D̃ and κ become effective constants. :func:`fit_constants` finds
them by least squares against a batch's value targets y (:func:`value_targets`),

.. math::  \min_{\tilde D, κ} \sum_i \bigl(y_i + B(τ_i; \tilde D)|\mathbf s_i|^2 + κ\, C_1(τ_i; \tilde D)\bigr)^2,

with :math:`C_1` the C of κ = 1 (C is linear in κ). For each D̃, κ's least-squares value
is closed-form,

.. math::  κ^*(\tilde D) = \max\Bigl(0, −\frac{\sum_i C_1 (y_i + B |\mathbf s_i|^2)}{\sum_i C_1^2}\Bigr),

and D̃ is a bounded one-dimensional search: a grid, then grids zoomed on the best point.
The frames of one time step share B and C, so the sums reduce to six per step (counts,
Σ|s|², Σ|s|⁴, Σy, Σy|s|², Σy²) and the search costs nothing per frame. Everything is
float64 on the batch's device, deterministic, and per member of a population.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.objectives.value.functional import td0_return_estimate, td1_return_estimate

from pirl.modules.physicist import PhysicistValue
from pirl.physics import theory

#: The value targets a fit may use: the batch's discounted returns-to-go bootstrapped with
#: the physicist where the batch cuts an episode (TD(1)), or one-step TD(0) targets.
TARGETS = ("td1", "td0")
#: Points of the first grid over D̃ (fine enough that the best point brackets the minimum),
#: of each zoomed grid, and the zooms (the spacing shrinks 4-fold per zoom: 32⁻¹·4⁻¹⁰ ≈ 3e-8
#: of the range in all).
_FIRST, _POINTS, _ZOOMS = 33, 9, 10


def per_member(x: float | Tensor, members: int, like: Tensor) -> Tensor:
    """A physicist's constant ``x`` (a scalar, or one per row of a member-major batch of the
    shape ``like``) as one float64 value per member [members]."""
    x = torch.as_tensor(x, dtype=torch.float64)
    return x.expand(like.shape).reshape(members, -1)[:, 0]


def set_per_member(value: PhysicistValue, name: str, new: Tensor) -> None:
    """Set the physicist's constant ``name`` (``phi``, ``dtilde`` or ``kappa``) to one value
    per member, ``new`` [members], on each member's rows."""
    current = torch.as_tensor(getattr(value, name))
    rows = current.numel() // new.numel()
    setattr(value, name, new.item() if current.ndim == 0 else new.repeat_interleave(rows).reshape(current.shape))


@torch.no_grad()
def value_targets(value: PhysicistValue, data: TensorDictBase, target: str = "td1") -> Tensor:
    r"""The value targets [*batch, T, 1] (float64) of a collected batch ``data`` [*batch, T]
    under the physicist ``value`` at its discount γ: ``td1``, the discounted return-to-go
    :math:`\sum_{k ≥ 0} γ^k r_{t+k}` to the episode's end, plus :math:`γ^n V(s_{t+n})` where
    the batch stops before it (TorchRL's ``td1_return_estimate``); ``td0``,
    :math:`r_t + γ V(s_{t+1})` (no bootstrap past a terminal state)."""
    if target not in TARGETS:
        raise ValueError(f"target must be one of {list(TARGETS)}, got {target!r}")
    f64 = torch.float64
    following = data["next"].select(*value.in_keys)
    next_value = value(following)[value.out_keys[0]].to(f64)
    reward = data["next", "reward"].to(f64)
    terminated = data["next", "terminated"]
    if target == "td0":
        return td0_return_estimate(value.gamma, next_value, reward, terminated)
    return td1_return_estimate(value.gamma, next_value, reward, data["next", "done"], terminated)


@torch.no_grad()
def fit_constants(
    value: PhysicistValue,
    data: TensorDictBase,
    targets: Tensor,
    members: int = 1,
    *,
    high: Tensor,
    fit_kappa: bool = False,
) -> tuple[Tensor, Tensor]:
    """The least-squares D̃ ∈ [0, ``high``] and κ ≥ 0 (κ: the physicist's own unless
    ``fit_kappa``) of each member [members] of ``data`` [members·rows, T] (member-major),
    against ``targets`` [members·rows, T, 1] (:func:`value_targets`), at the physicist's
    gains, β and ν (see the module doc)."""
    module = value.module
    f64 = torch.float64
    device = targets.device
    observation, time = data[value.in_keys[0]], data[value.in_keys[1]]
    s2 = observation[..., module.separation].to(f64).square().sum(-1).reshape(members, -1)
    y = targets.to(f64).reshape(members, -1)
    steps = module.n_grid + 1
    step = (time.to(f64) / module.delta).round().clamp(0, module.n_grid).long().reshape(members, -1)
    flat = (step + steps * torch.arange(members, device=device).unsqueeze(-1)).flatten()
    # the six sums per (member, step): n, Σ|s|², Σ|s|⁴, Σy, Σy|s|², Σy²
    columns = torch.stack([torch.ones_like(s2), s2, s2 * s2, y, y * s2, y * y], -1).reshape(-1, 6)
    sums = torch.zeros(members * steps, 6, dtype=f64, device=device).index_add_(0, flat, columns)
    n, S2, S4, Sy, Sys2, Syy = sums.reshape(members, 1, steps, 6).unbind(-1)
    tau = (module.horizon.to(f64) - torch.arange(steps, device=device, dtype=f64) * module.delta).clamp_min(0.0)
    phi = per_member(value.phi, members, observation[..., 0]).to(device).reshape(members, 1, 1)
    kappa_now = per_member(value.kappa, members, observation[..., 0]).to(device)
    high = high.to(device=device, dtype=f64).clamp_min(0.0)
    low = torch.zeros_like(high)
    for points in (_FIRST, *[_POINTS] * _ZOOMS):
        grid = low.unsqueeze(-1) + (high - low).unsqueeze(-1) * torch.linspace(0, 1, points, dtype=f64, device=device)
        B, C1 = theory.value_coefficients_unchecked(
            tau, phi, module.beta.to(f64), 1.0, module.nu.to(f64), grid.unsqueeze(-1), module.d
        )
        if fit_kappa:
            cc = (C1 * C1 * n).sum(-1)
            kappa = (-(C1 * (Sy + B * S2)).sum(-1) / cc.clamp_min(torch.finfo(f64).tiny)).clamp_min(0.0)
        else:
            kappa = kappa_now.unsqueeze(-1).expand_as(grid)
        k = kappa.unsqueeze(-1)
        sse = (Syy + B * B * S4 + k * k * C1 * C1 * n + 2 * B * Sys2 + 2 * k * C1 * Sy + 2 * B * k * C1 * S2).sum(-1)
        best = sse.argmin(-1, keepdim=True)
        dtilde, kappa_best = grid.gather(-1, best).squeeze(-1), kappa.gather(-1, best).squeeze(-1)
        spacing = (high - low) / (points - 1)
        low, high = (dtilde - spacing).clamp_min(low), (dtilde + spacing).clamp_max(high)
    return dtilde, kappa_best
