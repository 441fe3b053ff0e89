"""The closed forms of pirl.physics.theory against independent numerical computations."""

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.integrate import quad, solve_ivp

from pirl.physics import theory

D, BETA, KAPPA, NU = 0.1, 0.1, 0.001, 0.99
TAUS = np.array([1e-6, 0.05, 1.0, 10.0])
SEPARATIONS = (0.0, 0.05, 2 * math.pi / 10, 3.0)


def _gains(dtilde: float) -> tuple[float, ...]:
    """No control, below the bound 2φ = D̃ (a growing separation: V_φ is finite at a finite
    horizon), either side of the removable singularity g = 2φ − D̃ → 0 (in the series
    branch and just past it), φ*, and far above."""
    below = (0.0, dtilde / 4, dtilde / 2 - 2e-3, dtilde / 2 * (1 - 1e-9))
    above = (dtilde / 2 * (1 + 1e-9), dtilde / 2 + 2e-3, theory.optimal_gain(dtilde, BETA), dtilde / 2 + 1.0, 5.0)
    return below + above


def _quadrature_value(tau: np.ndarray, s2: float, phi: float, nu: float, dtilde: float, d: int) -> np.ndarray:
    """−∫_0^τ e^{−νu}(β+φ²) m(u) du with dm/du = (D̃ − 2φ)m + dκ, m(0) = s², by one ODE solve."""

    def rhs(u, y):
        m, _ = y
        return [(dtilde - 2 * phi) * m + d * KAPPA, (BETA + phi * phi) * math.exp(-nu * u) * m]

    sol = solve_ivp(rhs, (0.0, tau[-1]), [s2, 0.0], method="DOP853", t_eval=tau, rtol=1e-13, atol=1e-30)
    assert sol.success
    return -sol.y[1]


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("nu", [0.0, NU])
def test_value_equals_quadrature_of_the_discounted_second_moment(d, nu):
    dtilde = theory.dtilde(D, d)
    for phi, s in itertools.product(_gains(dtilde), SEPARATIONS):
        expected = _quadrature_value(TAUS, s * s, phi, nu, dtilde, d)
        got = theory.value(torch.tensor(TAUS), s * s, phi, BETA, KAPPA, nu, dtilde, d).numpy()
        np.testing.assert_allclose(got, expected, rtol=1e-8, atol=0, err_msg=f"phi={phi}, s={s}")


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("nu", [0.0, NU])
def test_value_coefficients_solve_the_backward_equation(d, nu):
    """B and C each against the backward (Feynman–Kac) equation of the cost-to-go
    B(τ)|s|² + C(τ), with the generator L|s|² = (D̃ − 2φ)|s|² + dκ of white BK:
    dB/dτ = (β+φ²) − (ν + 2φ − D̃)B, dC/dτ = dκB − νC, B(0) = C(0) = 0, integrated
    numerically (another equation than the forward second moment of the test above);
    and V vanishes at the horizon for any s."""
    dtilde = theory.dtilde(D, d)
    for phi in _gains(dtilde):

        def rhs(tau, y, phi=phi):
            B, C = y
            return [BETA + phi * phi - (nu + 2 * phi - dtilde) * B, d * KAPPA * B - nu * C]

        sol = solve_ivp(rhs, (0.0, TAUS[-1]), [0.0, 0.0], method="DOP853", t_eval=TAUS, rtol=1e-13, atol=1e-30)
        assert sol.success
        B, C = theory.value_coefficients(torch.tensor(TAUS), phi, BETA, KAPPA, nu, dtilde, d)
        np.testing.assert_allclose(B.numpy(), sol.y[0], rtol=1e-9, atol=0, err_msg=f"B, phi={phi}")
        np.testing.assert_allclose(C.numpy(), sol.y[1], rtol=1e-8, atol=0, err_msg=f"C, phi={phi}")
        assert theory.value(0.0, 4.0, phi, BETA, KAPPA, nu, dtilde, d).item() == 0.0


def test_second_moment_solves_its_ode_for_either_sign_of_the_growth():
    dtilde = theory.dtilde(D, 2)
    for phi in (0.05, dtilde / 2, 0.574):
        sol = solve_ivp(
            lambda u, m, phi=phi: (dtilde - 2 * phi) * m + 2 * KAPPA,
            (0.0, 10.0),
            [0.4],
            method="DOP853",
            t_eval=TAUS,
            rtol=1e-13,
            atol=1e-30,
        )
        got = theory.second_moment(torch.tensor(TAUS), 0.4, phi, dtilde, KAPPA, 2).numpy()
        np.testing.assert_allclose(got, sol.y[0], rtol=1e-9)


@pytest.mark.parametrize("d", [2, 3])
def test_stationary_pdf_is_normalised_and_has_the_stationary_second_moment(d):
    dtilde = theory.dtilde(D, d)
    for phi in (dtilde / 2 + 0.1, theory.optimal_gain(dtilde, BETA), 1.1, 3.0):
        scale = math.sqrt(KAPPA / ((d - 1) * D))

        def radial(s, k, phi=phi):
            return s**k * theory.radial_pdf(s, phi, D, KAPPA, d).item()

        norm = sum(quad(radial, a, b, args=(0,), epsabs=0, epsrel=1e-12, limit=200)[0] for a, b in _pieces(scale))
        second = sum(quad(radial, a, b, args=(2,), epsabs=0, epsrel=1e-12, limit=200)[0] for a, b in _pieces(scale))
        assert norm == pytest.approx(1.0, rel=1e-8)
        # the stationary point of dE|s|²/dt = (D̃ − 2φ)E|s|² + dκ
        assert second == pytest.approx(d * KAPPA / (2 * phi - dtilde), rel=1e-8)


def _pieces(scale: float) -> list[tuple[float, float]]:
    """Integration pieces of (0, ∞) around the diffusive scale s_d."""
    cuts = [0.0, scale, 10 * scale, 100 * scale, 1e4 * scale, math.inf]
    return list(itertools.pairwise(cuts))


def test_stationary_pdf_has_zero_probability_flux():
    """φ s P + ½ (D(d−1)s² + κ) dP/ds = 0, the zero-flux solution of eq. KFP-swimmers."""
    for d in (2, 3):
        phi = theory.optimal_gain(theory.dtilde(D, d), BETA)
        s = torch.logspace(-4, 1, 50, dtype=torch.float64).requires_grad_()
        P = theory.stationary_pdf(s, phi, D, KAPPA, d)
        (dP,) = torch.autograd.grad(P.sum(), s)
        flux = phi * s * P + 0.5 * (D * (d - 1) * s**2 + KAPPA) * dP
        assert (flux.abs() <= 1e-12 * (phi * s * P).abs()).all()


def test_stationary_tail_exponent_is_the_log_slope_far_out():
    for d in (2, 3):
        phi = 1.1
        s = torch.tensor([1e3, 1e4], dtype=torch.float64)
        logp = theory.stationary_pdf(s, phi, D, KAPPA, d).log()
        slope = ((logp[1] - logp[0]) / math.log(10)).item()
        assert -slope == pytest.approx(theory.stationary_tail_exponent(phi, D, d), rel=1e-6)


def test_stationary_normalisation_matches_the_paper_form():
    """The paper's N carries 1/d against the ball-volume shell measure π^{d/2}/Γ(d/2+1) s^{d−1}."""
    for d in (2, 3):
        phi = 1.1
        p = phi / (D * (d - 1))
        paper = (math.pi * KAPPA / ((d - 1) * D)) ** (d / 2) * math.gamma(p - d / 2) / (d * math.gamma(p))
        assert theory.stationary_normalisation(phi, D, KAPPA, d) == pytest.approx(d * paper, rel=1e-12)


@pytest.mark.parametrize("nu", [0.0, NU])
def test_riccati_gain_solves_its_ode_and_the_cost_to_go_its_own(nu):
    dtilde = theory.dtilde(D, 2)
    d = 2

    def rhs(tau, y):  # in τ = T − t: dP/dτ = −(P² + (ν − D̃)P − β), dq/dτ = −νq + dκ P
        P, q = y
        return [-(P * P + (nu - dtilde) * P - BETA), -nu * q + d * KAPPA * P]

    sol = solve_ivp(rhs, (0.0, 10.0), [0.0, 0.0], method="DOP853", t_eval=TAUS, rtol=1e-13, atol=1e-30)
    P = theory.riccati_gain(torch.tensor(TAUS), BETA, nu, dtilde).numpy()
    np.testing.assert_allclose(P, sol.y[0], rtol=1e-9)
    J = theory.optimal_cost_to_go(torch.tensor(TAUS), 0.3, BETA, KAPPA, nu, dtilde, d).numpy()
    np.testing.assert_allclose(J, 0.3 * sol.y[0] + sol.y[1], rtol=1e-9)


def test_riccati_gain_tends_to_phi_star_and_beats_every_prescribed_gain():
    dtilde = theory.dtilde(D, 2)
    assert theory.riccati_gain(200.0, BETA, 0.0, dtilde).item() == pytest.approx(
        theory.optimal_gain(dtilde, BETA), rel=1e-12
    )
    tau = torch.tensor(TAUS)
    optimal = theory.optimal_cost_to_go(tau, 0.4, BETA, KAPPA, NU, dtilde, 2)
    for phi in (0.25, 0.4, 0.574, 0.8, 1.5):
        prescribed = -theory.value(tau, 0.4, phi, BETA, KAPPA, NU, dtilde, 2)
        assert (optimal < prescribed).all()


def test_lyapunov_closure_recovers_dtilde_on_bk():
    for d in (2, 3):
        lam, curvature = theory.lyapunov_bk(D, d)
        assert theory.dtilde_from_lyapunov(lam, d) == pytest.approx(theory.dtilde(D, d), rel=1e-15)
        # eq. (s_dist), radial law ∝ s^{−1−2(φ−λ̄)S''}, against the exact s^{d−1} P(s|φ)
        phi = 1.1
        assert 2 * (phi - lam) * curvature == pytest.approx(theory.stationary_tail_exponent(phi, D, d) - d)


@pytest.mark.parametrize(
    "call",
    [
        lambda phi, dt: theory.stationary_pdf(0.1, phi, dt / 4, KAPPA, 2),
        lambda phi, dt: theory.stationary_normalisation(phi, dt / 4, KAPPA, 2),
    ],
)
@pytest.mark.parametrize("phi", [0.2, 0.1, -1.0])
def test_outside_the_stationary_regime_is_a_value_error_naming_phi_dtilde_and_the_bound(call, phi):
    with pytest.raises(ValueError, match=r"phi.*2\*phi > dtilde \(phi > 0\.2\).*dtilde=0\.4"):
        call(phi, 0.4)


def test_the_value_takes_every_gain_phi_from_zero_and_refuses_a_negative_one():
    """V_φ is a finite-horizon value: defined for 2φ ≤ D̃ too (test_value_equals_quadrature…
    checks it there), a negative gain is named."""
    for phi in (0.0, 0.1, 0.2):
        B, C = theory.value_coefficients(torch.tensor(TAUS), phi, BETA, KAPPA, NU, 0.4, 2)
        assert torch.isfinite(B).all() and torch.isfinite(C).all() and (B[1:] > 0).all()
    with pytest.raises(ValueError, match=r"phi must be in \[0, inf\), got -1\.0"):
        theory.value(1.0, 0.1, -1.0, BETA, KAPPA, NU, 0.4, 2)


def test_bad_parameters_are_named():
    with pytest.raises(ValueError, match="beta"):
        theory.value_coefficients(1.0, 0.6, -0.1, KAPPA, NU, 0.4, 2)
    with pytest.raises(ValueError, match="kappa"):
        theory.value_coefficients(1.0, 0.6, BETA, -1.0, NU, 0.4, 2)
    with pytest.raises(ValueError, match="nu"):
        theory.value_coefficients(1.0, 0.6, BETA, KAPPA, -1.0, 0.4, 2)
    with pytest.raises(ValueError, match="d must be an integer in \\[2, 3\\]"):
        theory.value_coefficients(1.0, 0.6, BETA, KAPPA, NU, 0.4, 4)
    with pytest.raises(ValueError, match="tau"):
        theory.value_coefficients(-1.0, 0.6, BETA, KAPPA, NU, 0.4, 2)


def test_closed_forms_stay_finite_at_their_removable_singularities():
    tau = torch.tensor([0.0, 1e-300, 1e-12, 1.0, 1e3], dtype=torch.float64)
    for phi in (0.2 - 1e-3, 0.2 - 1e-15, 0.2, 0.2 + 1e-15, 0.2 + 1e-6, 0.2 + 1e-3):
        B, C = theory.value_coefficients(tau, phi, BETA, KAPPA, 0.0, 0.4, 2)
        assert torch.isfinite(B).all() and torch.isfinite(C).all()
    # g = 2φ − D̃ → 0⁺ at ν = 0: B → (β+φ²)τ and C → dκ(β+φ²)τ²/2 (here gτ ≤ 3e-12)
    phi = 0.2 + 1e-15
    B, C = theory.value_coefficients(tau, phi, BETA, KAPPA, 0.0, 0.4, 2)
    weight = BETA + phi * phi
    torch.testing.assert_close(B, weight * tau, rtol=1e-11, atol=0)
    torch.testing.assert_close(C, 2 * KAPPA * weight * tau**2 / 2, rtol=1e-11, atol=0)
    assert torch.isfinite(theory.second_moment(tau, 1.0, 0.2, 0.4, KAPPA, 2)).all()
    assert torch.isfinite(theory.riccati_gain(tau, BETA, 0.4, 0.4)).all()
