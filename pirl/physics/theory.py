r"""Closed forms of Batchelor–Kraichnan theory, each written once (float64-stable).

Notation: d the dimension, D the gradient strength, :math:`\tilde D = D(d+2)(d-1)`,
φ the gain of prescribed control ``a = φ s``, β the weight of |s|² in the cost,
κ the separation diffusivity, ν the discount rate and τ = T − t the time to go.
Functions accept floats or tensors and broadcast; they compute in float64.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from pirl.validation import check_int, check_real

Number = float | Tensor


def _as64(x: Number) -> Tensor:
    return torch.as_tensor(x, dtype=torch.float64)


def dtilde(D: float, d: int) -> float:
    r""":math:`\tilde D = D (d+2)(d-1)`, the growth rate of E|s|² in white BK."""
    check_real("D", D, low=0.0)
    check_int("d", d, low=2, high=3)
    return D * (d + 2) * (d - 1)


def lyapunov_bk(D: float, d: int) -> tuple[float, float]:
    r"""Mean leading Lyapunov exponent :math:`\bar λ_1 = d(d−1)D/2` of white BK and
    the curvature :math:`S''_1 = 1/((d−1)D)` of its (quadratic) Cramér function."""
    check_real("D", D, low=0.0, low_open=True)
    check_int("d", d, low=2, high=3)
    return d * (d - 1) * D / 2, 1.0 / ((d - 1) * D)


def dtilde_from_lyapunov(lambda1: float, d: int) -> float:
    r"""The paper's :math:`\tilde D = 2 \bar λ_1 (1 + 2/d)` (exact for white BK)."""
    check_int("d", d, low=2, high=3)
    return 2 * lambda1 * (1 + 2 / d)


def optimal_gain(dt: float, beta: float) -> float:
    r"""The stationary optimal gain :math:`φ^* = (\tilde D + \sqrt{\tilde D^2 + 4β})/2`
    (eq. SOC-steady), the minimiser of :math:`(φ^2+β)/(2φ − \tilde D)`."""
    check_real("dtilde", dt, low=0.0)
    check_real("beta", beta, low=0.0)
    return (dt + math.sqrt(dt * dt + 4 * beta)) / 2


def check_gain(phi: float, dt: float, name: str = "phi") -> float:
    r"""Raise unless :math:`2φ > \tilde D`, the regime where |s|² is stationary
    (``name`` is the gain's name in the message)."""
    check_real("dtilde", dt, low=0.0)
    phi = check_real(name, phi)
    if not 2 * phi > dt:
        raise ValueError(
            f"{name} must satisfy 2*phi > dtilde (phi > {dt / 2:g}) for a stationary separation; "
            f"got {name}={phi!r} with dtilde={dt!r}"
        )
    return phi


def phi1(x: Number) -> Tensor:
    r""":math:`φ_1(x) = (1 − e^{−x})/x`, with :math:`φ_1(0) = 1` (stable near 0)."""
    x = _as64(x)
    small = x.abs() < 1e-10
    safe = torch.where(small, torch.ones_like(x), x)
    return torch.where(small, 1 - x / 2, -torch.expm1(-safe) / safe)


_SERIES_TERMS = 20


def _exp_moments(a: Tensor, orders: range) -> Tensor:
    r""":math:`M_n(a) = \int_0^1 t^n e^{−a t} dt` for a ≥ 0 and each n in ``orders``,
    stacked on a last axis: the series :math:`\sum_k (−a)^k/(k!(n+k+1))` below a = 1
    (its powers shared by every order), else :math:`n!\,γ(n+1, a)/a^{n+1}`."""
    powers = [torch.ones_like(a)]
    for k in range(1, _SERIES_TERMS):
        powers.append(powers[-1] * (-a / k))
    weights = torch.tensor(
        [[1.0 / (n + k + 1) for n in orders] for k in range(_SERIES_TERMS)], dtype=a.dtype, device=a.device
    )
    series = torch.stack(powers, -1) @ weights
    big = torch.where(a < 1, torch.ones_like(a), a).unsqueeze(-1)
    n = torch.tensor([float(n) for n in orders], dtype=a.dtype, device=a.device)
    closed = torch.special.gammainc(n + 1, big) * torch.exp(torch.lgamma(n + 1)) / big ** (n + 1)
    return torch.where((a < 1).unsqueeze(-1), series, closed)


def _phi1_difference(a: Tensor, h: Tensor) -> Tensor:
    r""":math:`[φ_1(a) − φ_1(a + h)]/h` for a ≥ 0 and h of either sign, without
    cancellation as h → 0 (there the Taylor series :math:`\sum_n (−h)^n M_{n+1}(a)/(n+1)!`
    is used); at h = 0 it is the limit :math:`−φ_1'(a) = M_1(a)`."""
    a, h = torch.broadcast_tensors(a, h)
    small = h.abs() < 1e-3
    safe = torch.where(small, torch.ones_like(h), h)
    direct = (phi1(a) - phi1(a + safe)) / safe
    coefficients = torch.stack([(-h) ** n / math.factorial(n + 1) for n in range(5)], -1)
    series = (coefficients * _exp_moments(a, range(1, 6))).sum(-1)
    return torch.where(small, series, direct)


def second_moment(t: Number, s2: Number, phi: Number, dt: float, kappa: float, d: int) -> Tensor:
    r"""E|s(t)|² on white BK under the gain φ from |s(0)|² = ``s2``: the solution of
    :math:`dm/dt = (\tilde D − 2φ) m + dκ`, i.e. :math:`m_0 e^{−gt} + dκ\, t\, φ_1(gt)`,
    :math:`g = 2φ − \tilde D` (any sign)."""
    t, s2, g = _as64(t), _as64(s2), 2 * _as64(phi) - dt
    return s2 * torch.exp(-g * t) + d * kappa * t * phi1(g * t)


def check_physicist(phi: float, beta: float, kappa: float, nu: float, dt: float, d: int) -> None:
    r"""Raise ``ValueError`` naming the parameter unless :math:`V_φ` is defined: φ ≥ 0,
    D̃, β, κ, ν ≥ 0 and d ∈ {2, 3}. At a finite horizon :math:`V_φ` is finite for every
    gain, 2φ < D̃ (a separation that grows) included; only stationary quantities
    (:func:`optimal_gain`, :func:`stationary_pdf`) need 2φ > D̃ (:func:`check_gain`)."""
    check_real("phi", phi, low=0.0)
    for name, value in (("dtilde", dt), ("beta", beta), ("kappa", kappa), ("nu", nu)):
        check_real(name, value, low=0.0)
    check_int("d", d, low=2, high=3)


def value_coefficients(
    tau: Number, phi: float, beta: float, kappa: float, nu: float, dt: float, d: int
) -> tuple[Tensor, Tensor]:
    r"""B(τ) and C(τ) of the physicist :math:`V_φ = −(B |s|^2 + C)` (eq. b-BK-1):

    :math:`B = (β+φ^2)(1 − e^{−(ν+g)τ})/(ν+g)`,
    :math:`C = dκ(β+φ^2)(1 − e^{−ντ})/(νg) − dκ B/g`, with g = 2φ − D̃ of either sign,
    written as :math:`B = (β+φ^2)\, τ φ_1((ν+g)τ)` and
    :math:`C = dκ(β+φ^2)\, τ^2 [φ_1(ντ) − φ_1((ν+g)τ)]/(gτ)`: the factors 1/(ν+g) and
    1/g are removable singularities, so ν → 0, g → 0 (from either side) and ν + g → 0
    lose no precision.
    """
    check_physicist(phi, beta, kappa, nu, dt, d)
    tau = _as64(tau)
    if (tau < 0).any():
        raise ValueError("tau (time to go T - t) must be >= 0")
    return value_coefficients_unchecked(tau, phi, beta, kappa, nu, dt, d)


def value_coefficients_unchecked(
    tau: Tensor, phi: Number, beta: Number, kappa: Number, nu: Number, dt: Number, d: int
) -> tuple[Tensor, Tensor]:
    r""":func:`value_coefficients` without the checks, for float64 tensor parameters
    that broadcast with τ ≥ 0 (no data-dependent branch, so it runs under ``vmap``).
    The caller validates the parameters once, with :func:`check_physicist`."""
    return mode_value_coefficients(tau, beta + phi * phi, 2 * phi - dt, kappa, nu, d)


def mode_value_coefficients(
    tau: Tensor, weight: Number, rate: Number, kappa: Number, nu: Number, d: int
) -> tuple[Tensor, Tensor]:
    r"""B(τ) and C(τ) of one quadratic mode: the discounted cost-to-go B x + C of a
    quadratic form x (|s|², or a swarm's |s̄|², |r_i|², s̄·r_i) costed at ``weight``·x,
    whose mean obeys :math:`dx/dt = −g x + dκ` (g = ``rate``, of either sign; κ = 0 for a
    mode without noise): the solution of the backward equations
    :math:`dB/dτ = w − (ν + g)B`, :math:`dC/dτ = dκB − νC`, B(0) = C(0) = 0,

    :math:`B = w\, τ φ_1((ν+g)τ)`, :math:`C = dκ w\, τ^2 [φ_1(ντ) − φ_1((ν+g)τ)]/(gτ)`

    (no data-dependent branch: float64 tensors that broadcast with τ ≥ 0, unchecked)."""
    B = weight * tau * phi1((nu + rate) * tau)
    C = d * kappa * weight * tau * tau * _phi1_difference(nu * tau, rate * tau)
    return B, C


def value(tau: Number, s2: Number, phi: float, beta: float, kappa: float, nu: float, dt: float, d: int) -> Tensor:
    r""":math:`V_φ(t, s) = −(B(τ) |s|^2 + C(τ))`: the expected discounted return-to-go
    of prescribed control at gain φ on white BK (exact there)."""
    B, C = value_coefficients(tau, phi, beta, kappa, nu, dt, d)
    return -(B * _as64(s2) + C)


def stationary_exponent(phi: float, D: float, d: int) -> float:
    r"""The exponent p of :math:`P(s|φ) ∝ (1 + (d−1)D s^2/κ)^{−p}`, p = φ/(D(d−1))."""
    check_real("D", D, low=0.0, low_open=True)
    check_int("d", d, low=2, high=3)
    return phi / (D * (d - 1))


def stationary_tail_exponent(phi: float, D: float, d: int) -> float:
    r"""The tail of eq. (P-sw): :math:`P(\mathbf s|φ) ∼ s^{−2φ/(D(d−1))}` for s ≫ s_d
    (the radial density :math:`∝ s^{d−1} P` falls as :math:`s^{d−1−2φ/(D(d−1))}`)."""
    return 2 * stationary_exponent(phi, D, d)


def stationary_normalisation(phi: float, D: float, kappa: float, d: int) -> float:
    r"""The normalisation of eq. (P-sw), :math:`N = \int_{\mathbb R^d} (1 + (d−1)D s^2/κ)^{−p}\, d^d s
    = (πκ/((d−1)D))^{d/2}\, Γ(p − d/2)/Γ(p)`, p = φ/(D(d−1)).

    (The paper writes N with an extra 1/d because its shell measure is the ball
    volume :math:`V_d s^{d−1}`; the radial density is the same.) Requires 2φ > D̃
    (a finite second moment), as the physicist does.
    """
    return math.exp(_log_stationary_normalisation(phi, D, kappa, d))


def _log_stationary_normalisation(phi: float, D: float, kappa: float, d: int) -> float:
    check_gain(phi, dtilde(D, d))
    check_real("kappa", kappa, low=0.0, low_open=True)
    p = stationary_exponent(phi, D, d)
    return (d / 2) * math.log(math.pi * kappa / ((d - 1) * D)) + math.lgamma(p - d / 2) - math.lgamma(p)


def stationary_pdf(s: Number, phi: float, D: float, kappa: float, d: int) -> Tensor:
    r"""Stationary density of the separation vector under the gain φ (eq. P-sw):
    :math:`P(\mathbf s|φ) = N^{−1} (1 + (d−1)D s^2/κ)^{−p}`, p = φ/(D(d−1)), with N
    from :func:`stationary_normalisation`; normalised over :math:`\mathbb R^d`.
    """
    log_norm = _log_stationary_normalisation(phi, D, kappa, d)
    p = stationary_exponent(phi, D, d)
    return torch.exp(-p * torch.log1p((d - 1) * D / kappa * _as64(s) ** 2) - log_norm)


def radial_pdf(s: Number, phi: float, D: float, kappa: float, d: int) -> Tensor:
    r"""Density of |s|: :math:`S_{d−1} s^{d−1} P(\mathbf s|φ)`, :math:`S_{d−1} = 2π^{d/2}/Γ(d/2)`."""
    s = _as64(s)
    shell = 2 * math.pi ** (d / 2) / math.gamma(d / 2)
    return shell * s ** (d - 1) * stationary_pdf(s, phi, D, kappa, d)


def riccati_gain(tau: Number, beta: float, nu: float, dt: float) -> Tensor:
    r"""Optimal gain P(t) on white BK: :math:`dP/dt = P^2 + (ν − \tilde D)P − β`, P(T) = 0.

    With roots :math:`r_± = (\tilde D − ν ± \sqrt{(\tilde D − ν)^2 + 4β})/2`,
    :math:`P(τ) = β(1 − e^{−(r_+ − r_−)τ})/(r_+ e^{−(r_+ − r_−)τ} − r_−)`; the optimal
    control is a = P s, and P → φ* as τ → ∞ at ν = 0.
    """
    check_real("beta", beta, low=0.0)
    check_real("nu", nu, low=0.0)
    check_real("dtilde", dt, low=0.0)
    tau = _as64(tau)
    root = math.sqrt((dt - nu) ** 2 + 4 * beta)
    r_plus, r_minus = (dt - nu + root) / 2, (dt - nu - root) / 2
    decay = torch.exp(-root * tau)
    if beta == 0:
        return torch.zeros_like(tau)
    return beta * -torch.expm1(-root * tau) / (r_plus * decay - r_minus)


def optimal_cost_to_go(
    tau: Number, s2: Number, beta: float, kappa: float, nu: float, dt: float, d: int, nodes: int = 64
) -> Tensor:
    r"""Optimal expected discounted cost-to-go :math:`P(τ)|s|^2 + q(τ)` on white BK,
    :math:`q(τ) = dκ \int_0^τ e^{−ν(τ−u)} P(u)\, du` (Gauss–Legendre, ``nodes`` points)."""
    check_real("kappa", kappa, low=0.0)
    check_int("d", d, low=2, high=3)
    tau = _as64(tau)
    x, w = np.polynomial.legendre.leggauss(nodes)
    x, w = torch.as_tensor((x + 1) / 2), torch.as_tensor(w / 2)
    u = tau.unsqueeze(-1) * x
    q = d * kappa * tau * (w * torch.exp(-nu * (tau.unsqueeze(-1) - u)) * riccati_gain(u, beta, nu, dt)).sum(-1)
    return riccati_gain(tau, beta, nu, dt) * _as64(s2) + q
