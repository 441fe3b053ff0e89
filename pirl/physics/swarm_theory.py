r"""Closed forms of a swarm on white Batchelor–Kraichnan (the derivation: docs/swarm.md).

M swimmers chase one passive target in one flow: separations s_i, their mean s̄ (the
centroid mode) and r_i = s_i − s̄ (the relative modes). Under isotropic white BK
:math:`E[(dΣ\, a)·(dΣ\, b)] = \tilde D\, a·b\, dt` for any two vectors, so the quadratic
forms |s̄|², |r_i|² and s̄·r_i close under the linear feedback
:math:`a_i = φ_∥ s̄ + φ_⊥ r_i`: each is a mode of :func:`pirl.physics.theory.mode_value_coefficients`
with its own weight, rate and noise (κ_∥ and κ_⊥ the modes' diffusivities,
:func:`pirl.physics.swarm.mode_diffusivities`; the cross term has none). The team
optimum splits into the single-swimmer Riccati problem at β (centroid) and at β + λ
(relative modes), λ the cohesion weight.

Notation as :mod:`pirl.physics.theory`; ``phi`` = (φ_∥, φ_⊥), ``kappa`` = (κ_∥, κ_⊥).
Functions accept floats or tensors for τ, t and the quadratic forms, and compute in float64.
"""

from __future__ import annotations

from torch import Tensor

from pirl.physics import theory
from pirl.physics.config import FlowConfig
from pirl.physics.theory import Number, _as64
from pirl.validation import check_int, check_real

Pair = tuple[float, float]


def check_swarm_physicist(phi: Pair, beta: float, cohesion: float, kappa: Pair, nu: float, dt: float, d: int) -> None:
    r"""Raise ``ValueError`` naming the parameter unless the swarm's value is defined:
    φ_∥, φ_⊥ ≥ 0, λ ≥ 0, κ_∥, κ_⊥ ≥ 0, D̃, β, ν ≥ 0 and d ∈ {2, 3} (at a finite horizon
    any such gains, growing modes included)."""
    for name, value in (("phi_par", phi[0]), ("phi_perp", phi[1]), ("kappa_par", kappa[0]), ("kappa_perp", kappa[1])):
        check_real(name, value, low=0.0)
    for name, value in (("beta", beta), ("cohesion", cohesion), ("nu", nu), ("dtilde", dt)):
        check_real(name, value, low=0.0)
    check_int("d", d, low=2, high=3)


def as_pair(name: str, value: Pair) -> Pair:
    """``value`` as the pair (∥, ⊥), or a ``ValueError`` naming ``name``."""
    if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"{name} must be a pair ({name}_par, {name}_perp), got {value!r}")
    return value[0], value[1]


def swarm_value_coefficients(
    tau: Number, phi: Pair, beta: float, cohesion: float, kappa: Pair, nu: float, dt: float, d: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    r"""(B_∥, B_⊥, B_×, C) of swimmer i's value at the fixed gains (φ_∥, φ_⊥),

    .. math::  V_i = −\bigl(B_∥ |s̄|^2 + B_⊥ |r_i|^2 + 2 B_× s̄·r_i + C\bigr),

    each B the mode formula :math:`B = w\, τ φ_1((ν+g)τ)` with

    - centroid: :math:`w = β + φ_∥^2`, :math:`g = 2φ_∥ − \tilde D`, noise κ_∥;
    - relative: :math:`w = β + λ + φ_⊥^2`, :math:`g = 2φ_⊥ − \tilde D`, noise κ_⊥;
    - cross: :math:`w = β + φ_∥φ_⊥`, :math:`g = φ_∥ + φ_⊥ − \tilde D`, no noise;

    and C = C_∥ + C_⊥ (:func:`pirl.physics.theory.mode_value_coefficients`). Checked."""
    phi, kappa = as_pair("phi", phi), as_pair("kappa", kappa)
    check_swarm_physicist(phi, beta, cohesion, kappa, nu, dt, d)
    tau = _as64(tau)
    if (tau < 0).any():
        raise ValueError("tau (time to go T - t) must be >= 0")
    return swarm_value_coefficients_unchecked(tau, *phi, beta, cohesion, *kappa, nu, dt, d)


def swarm_value_coefficients_unchecked(
    tau: Tensor,
    phi_par: Number,
    phi_perp: Number,
    beta: Number,
    cohesion: Number,
    kappa_par: Number,
    kappa_perp: Number,
    nu: Number,
    dt: Number,
    d: int,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`swarm_value_coefficients` for float64 tensor parameters that broadcast with
    τ ≥ 0, without the checks (no data-dependent branch: it runs under ``vmap``)."""
    B_par, C_par = theory.mode_value_coefficients(tau, beta + phi_par**2, 2 * phi_par - dt, kappa_par, nu, d)
    B_perp, C_perp = theory.mode_value_coefficients(
        tau, beta + cohesion + phi_perp**2, 2 * phi_perp - dt, kappa_perp, nu, d
    )
    B_cross, _ = theory.mode_value_coefficients(tau, beta + phi_par * phi_perp, phi_par + phi_perp - dt, 0.0, nu, d)
    return B_par, B_perp, B_cross, C_par + C_perp


def swarm_value(
    tau: Number,
    mean2: Number,
    relative2: Number,
    cross: Number,
    phi: Pair,
    beta: float,
    cohesion: float,
    kappa: Pair,
    nu: float,
    dt: float,
    d: int,
) -> Tensor:
    r"""Swimmer i's value :math:`V_i = −(B_∥|s̄|^2 + B_⊥|r_i|^2 + 2B_× s̄·r_i + C)` from
    ``mean2`` = |s̄|², ``relative2`` = |r_i|² and ``cross`` = s̄·r_i (exact on white BK)."""
    B_par, B_perp, B_cross, C = swarm_value_coefficients(tau, phi, beta, cohesion, kappa, nu, dt, d)
    return -(B_par * _as64(mean2) + B_perp * _as64(relative2) + 2 * B_cross * _as64(cross) + C)


def swarm_moments(
    t: Number, mean2: Number, relative2: Number, cross: Number, phi: Pair, kappa: Pair, dt: float, d: int
) -> tuple[Tensor, Tensor, Tensor]:
    r"""E|s̄(t)|², E|r_i(t)|² and E[s̄·r_i](t) under the gains (φ_∥, φ_⊥) from their
    values at 0: each :func:`pirl.physics.theory.second_moment`, at the rates
    D̃ − 2φ_∥ (noise dκ_∥), D̃ − 2φ_⊥ (noise dκ_⊥) and D̃ − φ_∥ − φ_⊥ (no noise: the
    mode noises are uncorrelated), i.e. the cross term at the mean gain (φ_∥ + φ_⊥)/2."""
    phi, kappa = as_pair("phi", phi), as_pair("kappa", kappa)
    check_swarm_physicist(phi, 0.0, 0.0, kappa, 0.0, dt, d)
    return (
        theory.second_moment(t, mean2, phi[0], dt, kappa[0], d),
        theory.second_moment(t, relative2, phi[1], dt, kappa[1], d),
        theory.second_moment(t, cross, (phi[0] + phi[1]) / 2, dt, 0.0, d),
    )


def optimal_gains(tau: Number, beta: float, cohesion: float, nu: float, dt: float) -> tuple[Tensor, Tensor]:
    r"""The team optimum's gains at τ: φ_∥(τ) = P(τ; β) and φ_⊥(τ) = P(τ; β + λ), P the
    single-swimmer Riccati gain (:func:`pirl.physics.theory.riccati_gain`); the optimal
    force is :math:`a_i = φ_∥ s̄ + φ_⊥ r_i`."""
    check_real("cohesion", cohesion, low=0.0)
    return theory.riccati_gain(tau, beta, nu, dt), theory.riccati_gain(tau, beta + cohesion, nu, dt)


def stationary_gains(dt: float, beta: float, cohesion: float) -> Pair:
    r"""The stationary optimal gains (φ*(β), φ*(β + λ)),
    :math:`φ^*(b) = (\tilde D + \sqrt{\tilde D^2 + 4b})/2` (:func:`pirl.physics.theory.optimal_gain`)."""
    check_real("cohesion", cohesion, low=0.0)
    return theory.optimal_gain(dt, beta), theory.optimal_gain(dt, beta + cohesion)


def flow_stationary_gains(flow: FlowConfig, cohesion: float) -> Pair:
    r""":func:`stationary_gains` at the flow's β and :math:`\tilde D = D(d+2)(d−1)`: the default
    gains of a swarm's prescribed control and of its physicist."""
    return stationary_gains(theory.dtilde(flow.D, flow.dim), flow.beta, cohesion)


def optimal_cost_to_go(
    tau: Number,
    mean2: Number,
    relative2: Number,
    beta: float,
    cohesion: float,
    kappa: Pair,
    nu: float,
    dt: float,
    d: int,
) -> Tensor:
    r"""The team optimum's expected discounted cost-to-go per swimmer (the mean over
    swimmers), :math:`P_∥|s̄|^2 + q_∥ + P_⊥\, \overline{|r_i|^2} + q_⊥`, from ``mean2`` = |s̄|²
    and ``relative2`` = the mean over swimmers of |r_i|²: each mode the single swimmer's
    :func:`pirl.physics.theory.optimal_cost_to_go`, at (β, κ_∥) resp. (β + λ, κ_⊥)."""
    kappa = as_pair("kappa", kappa)
    for name, value in (("cohesion", cohesion), ("kappa_par", kappa[0]), ("kappa_perp", kappa[1])):
        check_real(name, value, low=0.0)
    return theory.optimal_cost_to_go(tau, mean2, beta, kappa[0], nu, dt, d) + theory.optimal_cost_to_go(
        tau, relative2, beta + cohesion, kappa[1], nu, dt, d
    )
