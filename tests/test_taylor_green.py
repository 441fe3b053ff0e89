"""The Taylor–Green flow: its velocity field, its hyperbolic stretching, and the numbers
prescribed control gives on it (the generic flow tests cover it through the registry)."""

import math

import pytest
import torch

from pirl import SwimmerEnv
from pirl.evaluation import episode_returns
from pirl.modules.policies import prescribed_control
from pirl.physics.flows import make_flow


def test_velocity_is_the_cellular_field_at_any_point():
    flow = make_flow("taylor_green", U=1.7)
    x = (torch.rand(2, 50, dtype=torch.float64) * 2 - 1) * 3 * math.pi
    u = flow.velocity(x, scale=0.5)
    torch.testing.assert_close(u[0], 0.85 * torch.sin(x[0]) * torch.cos(x[1]), rtol=1e-15, atol=1e-15)
    torch.testing.assert_close(u[1], -0.85 * torch.cos(x[0]) * torch.sin(x[1]), rtol=1e-15, atol=1e-15)
    assert flow.velocity_gradient(x).diagonal(dim1=0, dim2=1).sum(-1).abs().max() < 1e-15  # incompressible
    stagnation = torch.tensor([[0.0, math.pi, math.pi / 2], [0.0, 0.0, math.pi / 2]], dtype=torch.float64)
    assert flow.velocity(stagnation).abs().max() < 1e-15  # hyperbolic (0,0), (π,0); elliptic (π/2, π/2)


def test_a_pair_at_a_hyperbolic_point_separates_at_rate_u():
    """Without noise or control, a pair straddling the hyperbolic point (0, 0) along its
    unstable direction x separates as e^{U t} while |s| ≪ 1."""
    U, s0, t = 2.0, 1e-4, 1.0
    flow = make_flow("taylor_green", U=U, kappa=0.0, s0=s0)
    state = {
        "separation": torch.tensor([[s0], [0.0]], dtype=torch.float64),
        "passive": torch.tensor([[s0 / 2], [0.0]], dtype=torch.float64),
    }
    zero = torch.zeros(1, 1, dtype=torch.float64)
    for _ in range(round(t / flow.config.delta)):
        state, _ = flow.step(state, zero, torch.Generator())
    growth = state["separation"][0, 0].item() / s0
    assert growth == pytest.approx(math.exp(U * t), rel=2 * U * flow.config.dt)  # Euler's O(dt) error


def test_below_phi_u_the_return_has_a_heavy_tail():
    """Prescribed control on 400 episodes of T = 5: at φ = 0.5 < U a share of the pairs
    that the hyperbolic points pull apart costs over 3 times the median (a share p̂ more
    than 4 of its standard errors √(p̂(1 − p̂)/n) above zero); at φ = 2 > U none does."""
    flow = make_flow("taylor_green", horizon=5.0).config
    shares = {}
    for phi in (0.5, 2.0):
        env = SwimmerEnv(flow, num_envs=400, seed=0)
        cost = -episode_returns(env, prescribed_control(flow, phi), 400, progress=False).paper
        shares[phi] = (cost > 3 * cost.median()).double().mean().item()
    assert shares[0.5] > 4 * math.sqrt(shares[0.5] * (1 - shares[0.5]) / 400)
    assert shares[2.0] == 0.0
