"""Monte-Carlo checks of the simulated flows against BK theory.

Every tolerance is a multiple of the standard error the test computes from its own
sample; seeds are fixed.
"""

import math

import pytest
import torch

from pirl import SwimmerEnv
from pirl.modules.policies import prescribed_control
from pirl.physics import theory

PHI = 0.574


def _sem(x: torch.Tensor) -> float:
    return x.double().std().item() / math.sqrt(x.numel())


def _discrete_discounted_return(env: SwimmerEnv, phi: float) -> float:
    """E[Σ γ^k r_k] of the Euler–Maruyama scheme itself, from its exact moment
    recursion E|s_{j+1}|² = ((1 − φ dt)² + D̃ dt) E|s_j|² + dκ dt."""
    cfg = env.config
    dt_, n_sub = theory.dtilde(cfg.D, cfg.dim), cfg.n_substeps
    m, total = cfg.s0**2, 0.0
    for k in range(cfg.n_steps):
        for j in range(n_sub):
            m = ((1 - phi * cfg.dt) ** 2 + dt_ * cfg.dt) * m + cfg.dim * cfg.kappa * cfg.dt
            total -= cfg.gamma**k * cfg.dt * math.exp(-cfg.nu * (j + 1) * cfg.dt) * (phi**2 + cfg.beta) * m
    return total


@pytest.mark.parametrize(("dim", "num_envs"), [(2, 5000), (3, 20000)])
def test_white_bk_second_moment_and_value(dim, num_envs):
    # max_separation is raised so that no episode of the heavy 3-D tail is cut.
    env = SwimmerEnv("bk", num_envs=num_envs, dim=dim, seed=1, max_separation=1e5)
    cfg = env.config
    td = env.rollout(cfg.n_steps, prescribed_control(cfg, PHI))
    assert td.shape == (num_envs, cfg.n_steps) and not td["next", "cut"].any()
    dt_ = theory.dtilde(cfg.D, dim)
    s2 = td["next", "observation"].double().square().sum(-1)
    for k in (9, 39, 79, 119, 159, 199):
        t = (k + 1) * cfg.delta
        expected = theory.second_moment(t, cfg.s0**2, PHI, dt_, cfg.kappa, dim).item()
        assert abs(s2[:, k].mean().item() - expected) < 4 * _sem(s2[:, k]), t

    discounted = (td["next", "reward"][..., 0].double() * cfg.gamma ** torch.arange(cfg.n_steps)).sum(1)
    V = theory.value(cfg.horizon, cfg.s0**2, PHI, cfg.beta, cfg.kappa, cfg.nu, dt_, dim).item()
    sem = _sem(discounted)
    assert abs(discounted.mean().item() - V) < 4 * sem
    # The scheme's own O(dt) bias (right-endpoint sum, Euler–Maruyama) is below one SE,
    # so the comparison above resolves the continuous-time theory.
    assert abs(_discrete_discounted_return(env, PHI) - V) < sem


def _exponent_mle(s2: torch.Tensor, dim: int, c: float) -> tuple[float, float]:
    r"""MLE of p in P(s) ∝ (1 + c s²)^{−p} and its standard error.

    u = c|s|² is beta-prime(d/2, p − d/2) distributed, so
    E log(1 + u) = ψ(p) − ψ(p − d/2); solve for p (monotone) and propagate the SE of
    the sample mean through the derivative.
    """
    y = torch.log1p(c * s2.double())
    mean, sem = y.mean().item(), _sem(y)

    def f(p):
        return torch.special.digamma(torch.tensor(p)) - torch.special.digamma(torch.tensor(p - dim / 2))

    lo, hi = dim / 2 + 1e-9, 1e4
    for _ in range(200):  # bisection: f decreases from +inf to 0
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if f(mid).item() > mean else (lo, mid)
    p = (lo + hi) / 2
    slope = (torch.special.polygamma(1, torch.tensor(p)) - torch.special.polygamma(1, torch.tensor(p - dim / 2))).item()
    return p, sem / abs(slope)


@pytest.mark.parametrize("phi", [0.6, 1.1, 1.6])
def test_white_bk_stationary_tail_exponent(phi):
    """The tail exponent 2p of P(s|φ) (eq. P-sw), fitted by maximum likelihood of p in
    P ∝ (1 + (d−1)D s²/κ)^{−p} on the separations at t = 15, from s0 = s_d."""
    D, kappa, dim = 0.1, 0.001, 2
    s_d = math.sqrt(kappa / ((dim - 1) * D))
    env = SwimmerEnv("bk", num_envs=10000, seed=2, s0=s_d, horizon=15.0)
    td = env.rollout(env.config.n_steps, prescribed_control(env.config, phi))
    s2 = td["next", "observation"][:, -1].square().sum(-1)
    p, se = _exponent_mle(s2, dim, (dim - 1) * D / kappa)
    expected = theory.stationary_tail_exponent(phi, D, dim)
    assert abs(2 * p - expected) < 4 * 2 * se, (2 * p, expected, 2 * se)


def test_abc_uncontrolled_pairs_separate_exponentially_controlled_stay_bounded():
    env = SwimmerEnv("abc", num_envs=2000, seed=3, kappa=0.0, s0=1e-4)
    td = env.rollout(60, prescribed_control(env.config, 0.0))  # t ≤ 3: s stays ≪ 1
    log_s = td["next", "observation"].double().norm(dim=-1).log()
    t = td["next", "time"][0, :, 0].double()
    mean, err = log_s.mean(0), log_s.std(0) / math.sqrt(log_s.shape[0])
    # least-squares slope of the mean log-separation against time, with its SE
    tc = t - t.mean()
    slope = (tc * mean).sum() / tc.square().sum()
    slope_se = (tc.square() * err.square()).sum().sqrt() / tc.square().sum()
    assert slope > 4 * slope_se and slope > 0.05
    assert td["next", "observation"].norm(dim=-1)[:, -1].max() < 0.1

    env = SwimmerEnv("abc", num_envs=2000, seed=3)
    td = env.rollout(env.config.n_steps, prescribed_control(env.config, 1.1))
    sep = td["next", "observation"].norm(dim=-1)
    assert not td["next", "cut"].any()
    assert sep[:, 100:].max() < 1.0  # bounded: the controlled pair never drifts apart
