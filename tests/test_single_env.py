"""One environment on the CPU steps through the flow's scalar step (Flow.scalar_step) instead
of the batched torch loop: the same SDE on the same normals, computed in float64 and rounded
to the env's dtype once a step. Against the torch loop: exact to float64 rounding on the same
normals, and the same return statistics in float32."""

import math

import gymnasium
import numpy as np
import pytest
import torch

from pirl import SwimmerEnv
from pirl.modules.policies import prescribed_control
from pirl.physics.flows import FLOWS, make_flow


@pytest.fixture(autouse=True)
def _one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("name", FLOWS)
@pytest.mark.parametrize("action_mode", ["gain", "vector"])
def test_one_env_takes_the_scalar_step_and_agrees_with_the_torch_loop(name, action_mode):
    """Twelve float64 steps of one env from one start, each step's normals drawn from two
    generators seeded alike: Flow.step (the scalar step at N = 1) against the torch loop
    (Flow._advance) on the same normals, the states (the relative velocity's running mean
    included) and the costs equal to float64 rounding."""
    flow = make_flow(name, action_mode=action_mode, kappa=0.01, observe=["separation", "relative_velocity"])
    g = torch.Generator().manual_seed(3)
    scalar = flow.initial_state(1, g, dtype=torch.float64)
    batched = dict(scalar)
    for step in range(12):
        action = torch.rand((1, flow.action_dim), generator=g, dtype=torch.float64) * 4 - 1
        scalar, cost = flow.step(scalar, action, torch.Generator().manual_seed(50 + step))
        shape = (flow.config.n_substeps, flow.normals_per_substep, 1)
        noise = torch.empty(shape, dtype=torch.float64).normal_(
            0.0, flow.noise_std, generator=torch.Generator().manual_seed(50 + step)
        )
        batched, expected = flow._advance(batched, action, noise)
        torch.testing.assert_close(cost, expected, rtol=1e-12, atol=0.0)
        assert cost.shape == (1,) and cost.dtype == torch.float64
    assert set(scalar) == set(batched)
    for key, value in batched.items():
        assert scalar[key].shape == value.shape and scalar[key].dtype == value.dtype, key
        torch.testing.assert_close(scalar[key], value, rtol=1e-12, atol=1e-15)


def test_only_a_batch_of_one_on_an_eager_flow_takes_the_scalar_step(monkeypatch):
    flow = make_flow("bk_colored")
    g = torch.Generator().manual_seed(0)
    calls = []
    monkeypatch.setattr(flow, "_advance", lambda state, action, noise: calls.append(state["separation"].shape[-1]))
    for n in (1, 2):
        flow.step(flow.initial_state(n, g), torch.ones(n, 1), g)
    assert calls == [2]
    compiled = make_flow("bk_colored").compile()
    compiled._advance = lambda state, action, noise: calls.append("compiled")
    compiled.step(compiled.initial_state(1, g), torch.ones(1, 1), g)
    assert calls == [2, "compiled"]


def test_the_single_gym_env_and_a_torch_batch_have_the_same_prescribed_return():
    """Colored BK at the prescribed gain φ* = 0.574 over T = 2: the mean undiscounted
    return of 300 episodes of the single gymnasium env (the scalar step, float32) against
    300 envs of one SwimmerEnv batch (the torch loop, float32), independent draws: within 3
    combined standard errors."""
    phi, episodes, horizon = 0.574, 300, 2.0
    env = gymnasium.make("pirl/BKColored-v0", horizon=horizon)
    action = np.array([phi], np.float32)
    env.reset(seed=0)
    single = []
    for _ in range(episodes):
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(action)
            total, done = total + reward, terminated or truncated
        single.append(total)
        env.reset()
    batch = SwimmerEnv("bk_colored", num_envs=episodes, seed=1, horizon=horizon)
    td = batch.rollout(batch.config.n_steps, prescribed_control(batch.config, phi))
    batched = td["next", "reward"].double().sum((1, 2))
    single = torch.tensor(single, dtype=torch.float64)
    assert single.shape == batched.shape == (episodes,)
    se = math.hypot(single.std().item() / math.sqrt(episodes), batched.std().item() / math.sqrt(episodes))
    assert abs(single.mean().item() - batched.mean().item()) < 3 * se, (single.mean(), batched.mean(), se)
