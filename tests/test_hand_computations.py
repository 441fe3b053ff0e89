"""One environment step of each flow against a hand computation from DESIGN.md, from
the same normals, and the law of the colored flow's initial gradient.

The references are written here in float64 numpy from the equations of DESIGN.md,
never with the library's helpers. Each step draws its normals in one call of shape
[n_substeps, normals_per_substep, N] from the generator passed in: BK draws the d²
entries of G (row-major) then the d thermal normals, with standard deviation √dt; ABC
draws the passive particle's 3 normals then the active one's, with standard deviation
√(κ dt). The test re-creates the generator and draws standard normals of that shape.
"""

import math

import numpy as np
import pytest
import torch

from pirl import SwimmerEnv
from pirl.physics.flows import make_flow

#: Non-default parameters (a constant hard-wired in the library shows up), two substeps.
PARAMS = {"D": 0.3, "kappa": 0.01, "beta": 0.2, "nu": 0.7, "delta": 0.01, "dt": 0.005}
N = 7
CASES = [("bk", 2), ("bk", 3), ("bk_colored", 2), ("bk_colored", 3), ("abc", 3)]


def _normals(seed: int, substeps: int, per_substep: int) -> np.ndarray:
    """The step's standard normals [substeps, per_substep, N] from a generator seeded ``seed``."""
    generator = torch.Generator().manual_seed(seed)
    return torch.empty((substeps, per_substep, N), dtype=torch.float64).normal_(generator=generator).numpy()


def _dsigma(G: np.ndarray, D: float) -> np.ndarray:
    """dΣ = a G + b Gᵀ − √(D/d) tr(G) I, a, b = (√(Dd) ± √(D(d+2)))/2, for G [d, d, N]."""
    d = G.shape[0]
    a = (math.sqrt(D * d) + math.sqrt(D * (d + 2))) / 2
    b = (math.sqrt(D * d) - math.sqrt(D * (d + 2))) / 2
    trace = np.einsum("iin->n", G)
    return a * G + b * G.transpose(1, 0, 2) - math.sqrt(D / d) * np.eye(d)[:, :, None] * trace


def _abc_velocity(x: np.ndarray, A=1.0, B=0.7, C=0.43) -> np.ndarray:
    """v = (A sin z + C cos y, B sin x + A cos z, C sin y + B cos x) at x [3, N]."""
    return np.stack(
        [
            A * np.sin(x[2]) + C * np.cos(x[1]),
            B * np.sin(x[0]) + A * np.cos(x[2]),
            C * np.sin(x[1]) + B * np.cos(x[0]),
        ]
    )


def _hand_step(name: str, state: dict, action: np.ndarray, gain_mode: bool, z: np.ndarray, p: dict, tau: float):
    """One step Δ in Δ/dt Euler–Maruyama substeps: the new state, the cost and the
    relative velocity the flow reports after the step (all component-first)."""
    s = state["separation"].copy()
    d = s.shape[0]
    dt, D, kappa, beta, nu = p["dt"], p["D"], p["kappa"], p["beta"], p["nu"]
    sigma = state.get("gradient")
    x_passive = state.get("passive")
    cost, displacement = np.zeros(N), np.zeros_like(s)
    for j in range(z.shape[0]):
        force = action[:, 0] * s if gain_mode else action.T  # the force at the substep's start
        if name == "abc":
            noise = math.sqrt(kappa * dt) * z[j]
            x_active = x_passive - s
            x_passive = x_passive + _abc_velocity(x_passive) * dt + noise[:3]
            x_active = x_active + _abc_velocity(x_active) * dt + force * dt + noise[3:]
            s = x_passive - x_active
        else:
            G = math.sqrt(dt) * z[j, : d * d].reshape(d, d, N)
            thermal = math.sqrt(kappa * dt) * z[j, d * d :]
            dsigma = _dsigma(G, D)
            if name == "bk":  # ds = dΣ s − a dt + √κ dW
                moved = np.einsum("ikn,kn->in", dsigma, s)
                displacement += moved
                s = s + moved - force * dt + thermal
            else:  # ds = σ s dt − a dt + √κ dW, dσ = −σ/τ dt + dΣ/τ
                s = s + np.einsum("ikn,kn->in", sigma, s) * dt - force * dt + thermal
                sigma = sigma - sigma * dt / tau + dsigma / tau
        weight = dt * math.exp(-nu * (j + 1) * dt)  # right endpoint
        s2 = (s * s).sum(0)
        cost += weight * ((action[:, 0] ** 2 + beta) * s2 if gain_mode else beta * s2 + (action**2).sum(-1))
    new = {"separation": s}
    if name == "bk":
        velocity = displacement / p["delta"]  # the mean over the step: Σ dΣ s / Δ
    elif name == "bk_colored":
        new["gradient"] = sigma
        velocity = np.einsum("ikn,kn->in", sigma, s)  # σ s now
    else:
        new["passive"] = np.remainder(x_passive + math.pi, 2 * math.pi) - math.pi
        velocity = _abc_velocity(x_passive) - _abc_velocity(x_passive - s)
    return new, cost, velocity


@pytest.mark.parametrize("mode", ["gain", "vector"])
@pytest.mark.parametrize(("name", "dim"), CASES)
def test_one_step_equals_the_hand_computation(name, dim, mode):
    tau = 0.7
    params = PARAMS | ({"tau": tau} if name == "bk_colored" else {})
    flow = make_flow(name, dim=dim, action_mode=mode, observe=["separation", "relative_velocity"], **params)
    state = flow.initial_state(N, torch.Generator().manual_seed(1), dtype=torch.float64)
    # separations of assorted lengths, so that |s| matters
    state["separation"] = state["separation"] * torch.linspace(0.5, 3.0, N, dtype=torch.float64)
    start = {k: v.numpy().copy() for k, v in state.items()}
    generator = torch.Generator().manual_seed(2)
    if mode == "gain":
        action = torch.linspace(-2.0, 4.0, N, dtype=torch.float64).unsqueeze(-1)
    else:
        action = (2 * torch.rand((N, dim), generator=generator, dtype=torch.float64) - 1) * 5
    per_substep = 6 if name == "abc" else dim * dim + dim
    z = _normals(seed=3, substeps=2, per_substep=per_substep)

    new, cost = flow.step(state, action, torch.Generator().manual_seed(3))
    hand, hand_cost, hand_velocity = _hand_step(name, start, action.numpy(), mode == "gain", z, params, tau)

    for key, value in hand.items():
        np.testing.assert_allclose(new[key].numpy(), value, rtol=1e-12, atol=1e-14, err_msg=key)
    np.testing.assert_allclose(cost.numpy(), hand_cost, rtol=1e-12, atol=0, err_msg="cost")
    np.testing.assert_allclose(
        flow.relative_velocity(new).numpy().T, hand_velocity, rtol=1e-11, atol=1e-14, err_msg="relative velocity"
    )


def test_white_bk_observed_relative_velocity_is_the_step_mean_of_dsigma_s():
    """Through the env: observation = (s, Σ_substeps dΣ s_{j−1} / Δ) after a step of 10 substeps."""
    params = {"D": 0.3, "kappa": 0.01}
    env = SwimmerEnv("bk", num_envs=N, seed=4, dtype="float64", observe=["separation", "relative_velocity"], **params)
    d, cfg = 2, env.config
    td = env.reset()
    s = td["observation"][:, :d].numpy().T.copy()
    generator = torch.Generator()
    generator.set_state(env.rng.get_state())  # the generator as the step will find it
    z = torch.empty((10, d * d + d, N), dtype=torch.float64).normal_(generator=generator).numpy()
    phi = torch.linspace(0.0, 2.0, N, dtype=torch.float64).unsqueeze(-1)
    out = env.step(td.set("action", phi))["next", "observation"].numpy()

    displacement = np.zeros_like(s)
    for j in range(10):
        dsigma = _dsigma(math.sqrt(cfg.dt) * z[j, : d * d].reshape(d, d, N), params["D"])
        moved = np.einsum("ikn,kn->in", dsigma, s)
        displacement += moved
        s = s + moved - phi.numpy()[:, 0] * s * cfg.dt + math.sqrt(params["kappa"] * cfg.dt) * z[j, d * d :]
    np.testing.assert_allclose(out[:, :d], s.T, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(out[:, d:], displacement.T / 0.05, rtol=1e-11, atol=1e-13)


def _gradient_covariance(D: float, d: int) -> np.ndarray:
    """E[dΣ_ij dΣ_kl]/dt = D[(d+1)δ_ik δ_jl − δ_ij δ_kl − δ_il δ_jk], as a [d², d²] matrix."""
    eye = np.eye(d)
    law = (d + 1) * np.einsum("ik,jl->ijkl", eye, eye)
    law -= np.einsum("ij,kl->ijkl", eye, eye) + np.einsum("il,jk->ijkl", eye, eye)
    return D * law.reshape(d * d, d * d)


@pytest.mark.parametrize("tau", [1.0, 0.01])
@pytest.mark.parametrize("dim", [2, 3])
def test_colored_bk_starts_from_the_stationary_law_of_its_filter(dim, tau):
    """The covariance of the initial σ over many envs is E[dΣ dΣ]/(dt(2τ − dt)), the
    stationary law of the discretised filter σ ← (1 − dt/τ)σ + dΣ/τ; each entry within
    4 SE, the SE of each sample covariance from the sample's fourth moments (the
    spread of the products σ_ij σ_kl; E σ = 0 by symmetry)."""
    n, D, dt = 20000, 0.3, 0.005
    flow = make_flow("bk_colored", dim=dim, D=D, tau=tau)
    sigma = flow.initial_state(n, torch.Generator().manual_seed(6), dtype=torch.float64)["gradient"]
    sigma = sigma.reshape(dim * dim, n).numpy()
    products = sigma[:, None, :] * sigma[None, :, :]
    covariance = products.mean(-1)
    se = products.std(-1, ddof=1) / math.sqrt(n)
    expected = _gradient_covariance(D, dim) / (2 * tau - dt)
    assert (np.abs(covariance - expected) < 4 * se).all(), (covariance - expected) / se
    if tau == 0.01:  # here the test resolves the discretisation: the continuous law D[…]/(2τ) is rejected
        continuous = _gradient_covariance(D, dim) / (2 * tau)
        assert (np.abs(np.diag(covariance - continuous)) > 4 * np.diag(se)).all()
