"""The swarm's closed forms (pirl.physics.swarm_theory) and its modules (pirl.modules.swarm)
against independent numerical solutions, the single-swimmer physicist and Monte Carlo on
SwarmEnv (docs/swarm.md)."""

import math

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp
from tensordict import TensorDict

from pirl.modules import PhysicistValue
from pirl.modules.swarm import SwarmPhysicistValue, SwarmPrescribed, swarm_modes
from pirl.physics import swarm_theory, theory

D, BETA, KAPPA, NU, T, DELTA = 0.1, 0.1, 0.001, 0.99, 10.0, 0.05
TAUS = np.array([1e-6, 0.05, 1.0, 10.0])
DT2 = theory.dtilde(D, 2)


def _mode_kappas(M: int, f: float = 0.5, kappa: float = KAPPA) -> tuple[float, float]:
    """(κ_∥, κ_⊥) of the contract's noise split (written out here, independently of pirl.physics.swarm)."""
    return f * kappa + (1 - f) * kappa / M, (1 - f) * kappa * (1 - 1 / M)


def _physicist(phi, cohesion, M, d=2, **kwargs) -> SwarmPhysicistValue:
    return SwarmPhysicistValue(
        phi,
        beta=BETA,
        cohesion=cohesion,
        kappa=_mode_kappas(M),
        nu=NU,
        horizon=T,
        delta=DELTA,
        d=d,
        dtilde=theory.dtilde(D, d),
        **kwargs,
    )


def _swarm_batch(n: int, M: int, d: int = 2, seed: int = 0, dtype=torch.float64) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    observation = torch.randn(n, M, d, generator=g, dtype=dtype)
    time = (torch.randint(0, 201, (n, 1), generator=g) * DELTA).to(dtype)
    return TensorDict({"agents": TensorDict({"observation": observation}, [n, M]), "time": time}, [n])


@pytest.mark.parametrize("nu", [0.0, NU])
@pytest.mark.parametrize("phi", [(0.574, 1.27), (0.0, 0.3), (0.1, 0.1), (2.0, 0.05)])
def test_swarm_coefficients_solve_their_backward_equations(phi, nu):
    """(B_∥, B_⊥, B_×, C) against the backward equations of docs/swarm.md §3, integrated
    numerically: dB/dτ = w − (ν + g)B per mode, dC/dτ = d(κ_∥B_∥ + κ_⊥B_⊥) − νC."""
    cohesion, d = 0.5, 3
    dt, (k_par, k_perp) = theory.dtilde(D, d), _mode_kappas(4)
    modes = [  # (w, g) of the centroid, relative and cross forms
        (BETA + phi[0] ** 2, 2 * phi[0] - dt),
        (BETA + cohesion + phi[1] ** 2, 2 * phi[1] - dt),
        (BETA + phi[0] * phi[1], phi[0] + phi[1] - dt),
    ]

    def rhs(tau, y):
        B = y[:3]
        dB = [w - (nu + g) * b for (w, g), b in zip(modes, B, strict=True)]
        return [*dB, d * (k_par * B[0] + k_perp * B[1]) - nu * y[3]]

    sol = solve_ivp(rhs, (0.0, TAUS[-1]), [0.0] * 4, method="DOP853", t_eval=TAUS, rtol=1e-13, atol=1e-30)
    assert sol.success
    got = swarm_theory.swarm_value_coefficients(torch.tensor(TAUS), phi, BETA, cohesion, (k_par, k_perp), nu, dt, d)
    for name, value, expected in zip(("B_par", "B_perp", "B_cross", "C"), got, sol.y, strict=True):
        np.testing.assert_allclose(value.numpy(), expected, rtol=1e-8, atol=0, err_msg=f"{name}, phi={phi}")


@pytest.mark.parametrize("M", [1, 3])
@pytest.mark.parametrize("d", [2, 3])
def test_without_cohesion_at_equal_gains_each_swimmer_has_the_single_physicist(M, d):
    """λ = 0, φ_∥ = φ_⊥ = φ: V_i = V_φ(s_i) of PhysicistValue with κ_s, whatever M."""
    td = _swarm_batch(64, M, d)
    swarm = _physicist((0.7, 0.7), 0.0, M, d)(td.clone())["agents", "state_value"]
    single = PhysicistValue(
        0.7, beta=BETA, kappa=KAPPA, nu=NU, horizon=T, delta=DELTA, d=d, dtilde=theory.dtilde(D, d), dtype=torch.float64
    )
    per_swimmer = TensorDict(
        observation=td["agents", "observation"], time=td["time"].unsqueeze(-2).expand(64, M, 1), batch_size=[64, M]
    )
    assert swarm.shape == (64, M, 1) and swarm.dtype == torch.float64
    torch.testing.assert_close(swarm, single(per_swimmer)["state_value"], rtol=1e-12, atol=1e-15)


def test_one_swimmer_is_the_single_physicist_at_the_centroid_gain_whatever_the_cohesion():
    """M = 1: r = 0 and κ_⊥ = 0, so neither λ nor φ_⊥ matters."""
    td = _swarm_batch(16, 1)
    got = _physicist((0.6, 3.0), 2.0, 1)(td.clone())["agents", "state_value"]
    expected = theory.value(
        T - td["time"], td["agents", "observation"].square().sum(-1), 0.6, BETA, KAPPA, NU, DT2, 2
    ).unsqueeze(-1)
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-15)


def test_the_cross_term_cancels_in_the_swarm_mean():
    """Σ_i s̄·r_i = 0: the swarm's mean value has no B_× term (docs/swarm.md §3)."""
    td = _swarm_batch(32, 5)
    phi, cohesion = (0.6, 1.2), 0.3
    value = _physicist(phi, cohesion, 5)(td.clone())["agents", "state_value"].squeeze(-1)
    mean, relative = swarm_modes(td["agents", "observation"], 2)
    tau = T - td["time"]
    B_par, B_perp, _, C = swarm_theory.swarm_value_coefficients(tau, phi, BETA, cohesion, _mode_kappas(5), NU, DT2, 2)
    expected = -(B_par * mean.square().sum(-1) + B_perp * relative.square().sum(-1).mean(-1, keepdim=True) + C)
    torch.testing.assert_close(value.mean(-1, keepdim=True), expected, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("nu", [0.0, NU])
def test_the_matrix_riccati_equation_splits_into_centroid_and_relative_modes(nu):
    """The M×M Riccati equation of the team optimum, dP/dτ = Q + (D̃ − ν)P − M P² with
    dq/dτ = d tr(PN) − νq, integrated numerically, against the split P = (p_∥Π + p_⊥(I − Π))/M
    (docs/swarm.md §4): the gains, the force U = M X P and the cost-to-go at random swarms."""
    M, cohesion, f, d = 3, 0.7, 0.3, 2
    Pi = np.full((M, M), 1 / M)
    Q = (BETA * np.eye(M) + cohesion * (np.eye(M) - Pi)) / M
    N = f * KAPPA + (1 - f) * KAPPA * np.eye(M)

    def rhs(tau, y):
        P = y[:-1].reshape(M, M)
        dP = Q + (DT2 - nu) * P - M * P @ P
        return [*dP.ravel(), d * np.trace(P @ N) - nu * y[-1]]

    sol = solve_ivp(rhs, (0, TAUS[-1]), [0.0] * (M * M + 1), method="DOP853", t_eval=TAUS, rtol=1e-12, atol=1e-30)
    assert sol.success
    p_par, p_perp = (g.numpy() for g in swarm_theory.optimal_gains(torch.tensor(TAUS), BETA, cohesion, nu, DT2))
    for k, tau in enumerate(TAUS):
        P = sol.y[:-1, k].reshape(M, M)
        np.testing.assert_allclose(M * P, p_par[k] * Pi + p_perp[k] * (np.eye(M) - Pi), rtol=1e-8, atol=1e-14)
        X = np.random.default_rng(k).normal(size=(d, M))
        mean, relative = X.mean(1, keepdims=True), X - X.mean(1, keepdims=True)
        np.testing.assert_allclose(M * X @ P, p_par[k] * mean + p_perp[k] * relative, rtol=1e-8, atol=1e-14)
        kappas = (f * KAPPA + (1 - f) * KAPPA / M, (1 - f) * KAPPA * (1 - 1 / M))
        J = swarm_theory.optimal_cost_to_go(
            tau, (mean**2).sum(), (relative**2).sum(0).mean(), BETA, cohesion, kappas, nu, DT2, d
        )
        np.testing.assert_allclose(J.item(), np.trace(X @ P @ X.T) + sol.y[-1, k], rtol=1e-7)


def test_one_swimmer_optimum_is_the_single_swimmer_optimum():
    tau = torch.tensor(TAUS)
    phi_par, _ = swarm_theory.optimal_gains(tau, BETA, 5.0, NU, DT2)
    torch.testing.assert_close(phi_par, theory.riccati_gain(tau, BETA, NU, DT2))
    got = swarm_theory.optimal_cost_to_go(tau, 0.4, 0.0, BETA, 5.0, (KAPPA, 0.0), NU, DT2, 2)
    torch.testing.assert_close(got, theory.optimal_cost_to_go(tau, 0.4, BETA, KAPPA, NU, DT2, 2))
    assert swarm_theory.stationary_gains(DT2, BETA, 0.0) == (theory.optimal_gain(DT2, BETA),) * 2


def test_swarm_moments_are_the_mode_equations():
    """E|s̄|², E|r_i|², E s̄·r_i against dm/dt = −g m + dκ integrated per mode (§2's table)."""
    phi, kappa, t = (0.3, 0.9), _mode_kappas(4), np.array([0.5, 2.0])
    got = swarm_theory.swarm_moments(torch.tensor(t), 0.4, 0.2, -0.05, phi, kappa, DT2, 2)
    for m0, g, k, value in zip(
        (0.4, 0.2, -0.05), (2 * phi[0] - DT2, 2 * phi[1] - DT2, sum(phi) - DT2), (*kappa, 0.0), got, strict=True
    ):
        sol = solve_ivp(lambda u, m, g=g, k=k: -g * m + 2 * k, (0, t[-1]), [m0], t_eval=t, rtol=1e-12, atol=1e-30)
        np.testing.assert_allclose(value.numpy(), sol.y[0], rtol=1e-9)


BAD_PARAMETERS = {
    "a negative centroid gain": (lambda: _physicist((-0.1, 0.5), 0.0, 4), r"phi_par must be in \[0, inf\)"),
    "a NaN relative gain": (lambda: _physicist((0.5, math.nan), 0.0, 4), r"phi_perp must be finite"),
    "a negative cohesion": (lambda: _physicist((0.5, 0.5), -1.0, 4), r"cohesion must be in \[0, inf\)"),
    "one gain": (lambda: _physicist(0.5, 0.0, 4), r"phi must be a pair \(phi_par, phi_perp\), got 0.5"),
    "a negative mode noise": (
        lambda: swarm_theory.swarm_value_coefficients(1.0, (0.5, 0.5), BETA, 0.0, (KAPPA, -1.0), NU, DT2, 2),
        r"kappa_perp must be in \[0, inf\)",
    ),
    "a negative time to go": (
        lambda: swarm_theory.swarm_value_coefficients(-1.0, (0.5, 0.5), BETA, 0.0, (KAPPA, 0.0), NU, DT2, 2),
        r"tau \(time to go T - t\) must be >= 0",
    ),
    "gains whose value overflows float32": (
        lambda: SwarmPhysicistValue(
            (0.0, 0.0), beta=BETA, cohesion=0.0, kappa=(KAPPA, 0.0), nu=0.0, horizon=1e4, delta=DELTA, d=2, dtilde=DT2
        ),
        r"phi: the swarm's value overflows float32 over the horizon T = 10000",
    ),
    "a prescribed gain out of the action bound": (lambda: SwarmPrescribed((0.5, 6.0)), r"gains\[1\] must be in"),
    "an unknown action mode": (lambda: SwarmPrescribed((0.5, 0.5), action_mode="force"), r"action_mode must be one"),
}


@pytest.mark.parametrize("call, message", BAD_PARAMETERS.values(), ids=BAD_PARAMETERS.keys())
def test_bad_parameters_raise_naming_them(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def _with(td: TensorDict, key, value) -> TensorDict:
    td = td.clone(recurse=False)
    td.set(key, value)
    return td


BAD_INPUTS = {
    "an observation without an agent axis": (
        TensorDict(agents=TensorDict(observation=torch.ones(5), batch_size=[]), time=torch.zeros(1)),
        r"\('agents', 'observation'\) must have shape \[\.\.\., M, 2\].*got \[5\]",
    ),
    "time over the agents": (
        TensorDict({"agents": TensorDict(observation=torch.ones(3, 4, 2)), "time": torch.zeros(3, 4, 1)}, [3]),
        r"'time' must have shape \[3, 1\] \(the batch shape of \('agents', 'observation'\) without its agent axis",
    ),
    "a NaN separation": (
        _swarm_batch(4, 3).set(("agents", "observation"), torch.full((4, 3, 2), math.nan, dtype=torch.float64)),
        r"\('agents', 'observation'\) must be finite, got 24 non-finite",
    ),
    "time past the horizon": (
        _swarm_batch(4, 3).set("time", torch.full((4, 1), 10.5, dtype=torch.float64)),
        r"'time' must be in \[0, T\] with T = 10.*10\.5",
    ),
}


@pytest.mark.parametrize("td, message", BAD_INPUTS.values(), ids=BAD_INPUTS.keys())
def test_bad_input_raises_naming_the_key_and_writes_nothing(td, message):
    with pytest.raises(ValueError, match=message):
        _physicist((0.6, 0.8), 0.1, 3)(td)
    assert td.get(("agents", "state_value"), None) is None


def test_the_value_is_in_the_observation_dtype_and_zero_at_the_horizon():
    td = _swarm_batch(8, 4, dtype=torch.float32).set("time", torch.full((8, 1), T, dtype=torch.float32))
    value = _physicist((0.6, 0.8), 0.1, 4)(td)["agents", "state_value"]
    assert value.dtype == torch.float32 and (value == 0).all()


def test_prescribed_vector_force_is_the_mode_feedback():
    td = _swarm_batch(6, 4, dtype=torch.float32)
    gains = SwarmPrescribed((0.6, 0.8))(td.clone())["agents", "action"]
    assert gains.shape == (6, 4, 2) and (gains == torch.tensor([0.6, 0.8])).all()
    force = SwarmPrescribed((0.6, 0.8), action_mode="vector")(td.clone())["agents", "action"]
    s = td["agents", "observation"]
    expected = (0.6 * s.mean(-2, keepdim=True) + 0.8 * (s - s.mean(-2, keepdim=True))).clamp(-5, 5)
    torch.testing.assert_close(force, expected)
