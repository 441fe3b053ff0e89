"""SwarmEnv: the multi-agent layout, the swarm's dynamics and cost, resets, seeding."""

import math

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from pirl import SwarmEnv, SwimmerEnv
from pirl.envs.swarm import neighbour_positions
from pirl.physics.flows import FLOWS
from pirl.physics.swarm import SwarmConfig, mode_diffusivities
from pirl.stats import mean_se


def constant_gains(env, phi_par: float, phi_perp: float):
    """The action [N, M, 2] of prescribed control with the two gains."""
    return torch.tensor([phi_par, phi_perp]).expand(env.num_envs, env.swimmers, 2)


def prescribed(phi_par: float = 1.0, phi_perp: float = 1.0):
    """A rollout policy of constant gains (rollout's default acts at random, from torch's
    global generator, not the env's)."""

    def policy(td):
        shape = td.get(("agents", "observation")).shape[:-1]
        return td.set(("agents", "action"), torch.tensor([phi_par, phi_perp], device=td.device).expand(*shape, 2))

    return policy


def per_swimmer_returns(env, action, steps: int) -> torch.Tensor:
    """Each env's return per swimmer [N, M] over ``steps`` steps of a constant ``action``."""
    env.reset()
    total = 0.0
    for _ in range(steps):
        total = total + env.advance(action).reward[..., 0]
    return total


@pytest.mark.parametrize("flow", FLOWS)
@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {
            "action_mode": "vector",
            "observe": ["separation", "relative_velocity"],
            "observe_mean": True,
            "neighbours": 2,
        },
    ],
)
def test_check_env_specs_and_the_multi_agent_layout(flow, kwargs):
    env = SwarmEnv(flow, swimmers=3, num_envs=4, seed=0, **kwargs)
    check_env_specs(env)
    td = env.rollout(3)
    d = env.config.dim
    width = d * (1 if not kwargs else 5)
    assert td["agents", "observation"].shape == (4, 3, 3, width)
    assert td["agents", "action"].shape == (4, 3, 3, 2 if not kwargs else d)
    assert td["next", "agents", "reward"].shape == (4, 3, 3, 1)
    assert td["next", "time"].shape == (4, 3, 1)
    assert td["next", "agents", "truncated"].shape == (4, 3, 3, 1)
    assert env.action_key == ("agents", "action") and env.reward_key == ("agents", "reward")


def test_gain_force_and_cost_by_hand():
    """Without flow or noise (D = κ = 0) the separations move by the force alone:
    s_i ← s_i − dt (φ_∥ s̄ + φ_⊥ (s_i − s̄)) per substep, and the cost sums
    w_j (|a|² + β|s|² + λ|s − s̄|²) at each substep's end."""
    env = SwarmEnv("bk", swimmers=3, cohesion=0.7, num_envs=2, seed=0, D=0.0, kappa=0.0, dtype="float64")
    env.reset()
    s = env._state["separation"].clone()  # [d, M, N]
    cfg, (phi_par, phi_perp) = env.config, (1.3, 0.4)
    cost = torch.zeros(3, 2, dtype=torch.float64)
    for j in range(cfg.n_substeps):
        mean = s.mean(1, keepdim=True)
        s = s - cfg.dt * (phi_par * mean + phi_perp * (s - mean))
        mean = s.mean(1, keepdim=True)
        force = phi_par * mean + phi_perp * (s - mean)
        rate = (force.square() + cfg.beta * s.square() + 0.7 * (s - mean).square()).sum(0)
        cost += cfg.dt * math.exp(-cfg.nu * (j + 1) * cfg.dt) * rate
    step = env.advance(constant_gains(env, phi_par, phi_perp).double())
    torch.testing.assert_close(env._state["separation"], s)
    torch.testing.assert_close(step.reward[..., 0], -cost.T)
    torch.testing.assert_close(step.observation, s.permute(2, 1, 0))


def test_neighbours_are_the_nearest_relative_positions():
    separation = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [0.0, -1.5]]])
    out = neighbour_positions(separation, 2).view(1, 4, 2, 2)
    # swimmer 0's nearest: 1 (distance 1), then 3 (1.5); x_j − x_i = s_i − s_j
    assert out[0, 0].tolist() == [[-1.0, 0.0], [0.0, 1.5]]
    assert out[0, 2].tolist() == [[2.0, 0.0], [3.0, 0.0]]


def test_the_modes_diffusivities_split_the_pair_s():
    """κ_∥ + κ_⊥ = κ_s (each s_i keeps the pair's law); M = 1 has no relative mode."""
    par, perp = mode_diffusivities(0.002, SwarmConfig(swimmers=4, target_noise=0.25))
    assert par == pytest.approx(0.25 * 0.002 + 0.75 * 0.002 / 4)
    assert par + perp == pytest.approx(0.002)
    assert mode_diffusivities(0.002, SwarmConfig(swimmers=1)) == (0.002, 0.0)


@pytest.mark.parametrize("flow", FLOWS)
def test_each_swimmer_has_the_single_swimmer_s_law_at_no_cohesion(flow):
    """λ = 0, prescribed control φ = 1: the per-swimmer mean return of a swarm of 4 equals
    a SwimmerEnv's within 3 combined SE (independent seeds; T = 1, 1,000 episodes)."""
    steps, n = 20, 1000
    pair = SwimmerEnv(flow, num_envs=n, seed=1, horizon=1.0)
    pair.reset()
    single = sum(pair.advance(torch.ones(n, 1)).reward[:, 0] for _ in range(steps))
    swarm = SwarmEnv(flow, swimmers=4, num_envs=n, seed=2, horizon=1.0)
    per_env = per_swimmer_returns(swarm, constant_gains(swarm, 1.0, 1.0), steps).mean(1)
    (a, se_a), (b, se_b) = mean_se(single), mean_se(per_env)
    assert abs(a - b) < 3 * math.hypot(se_a, se_b), (a, se_a, b, se_b)


def test_the_target_s_noise_is_common_to_every_separation():
    """No flow, no force: s_i(t) − s_i(0) = η_0 − η_i, so the separations' increments
    correlate through the target's share f of the noise: Cov(Δs_1, Δs_2) / Var(Δs_1) = f."""
    env = SwarmEnv("bk", swimmers=2, target_noise=0.3, num_envs=20000, seed=3, D=0.0, kappa=0.01, dtype="float64")
    env.reset()
    start = env._state["separation"].clone()
    env.advance(torch.zeros(env.num_envs, 2, 2, dtype=torch.float64))
    moved = (env._state["separation"] - start)[0]  # one component, [M, N]
    ratio = (moved[0] * moved[1]).mean() / moved[0].square().mean()
    se = 1 / math.sqrt(env.num_envs)  # of a correlation coefficient near f, to leading order
    assert abs(ratio.item() - 0.3) < 3 * se


@pytest.mark.device
@pytest.mark.parametrize("flow", ["bk_colored", "abc"])
def test_partial_reset_and_blocks(flow, device):
    """A partial reset restarts the masked swarms alone; a list of seeds is blocks each
    drawing as its own run."""
    env = SwarmEnv(flow, swimmers=3, num_envs=4, seed=[5, 6], device=device)
    alone = SwarmEnv(flow, swimmers=3, num_envs=2, seed=6, device=device)
    for e in (env, alone):
        e.rollout(5, prescribed())
    torch.testing.assert_close(env._state["separation"][..., 2:], alone._state["separation"])
    last = env.rollout(4, prescribed())[:, -1]["next"]
    before = {key: value.clone() for key, value in env._state.items()}
    mask = torch.tensor([True, False, False, True], device=device).unsqueeze(-1)
    out = env.reset(last.clone().set("_reset", mask))
    m = mask.squeeze(-1)
    assert torch.equal(out["time"][m], torch.zeros(2, 1, device=device))
    assert torch.equal(out["agents", "observation"][~m], last["agents", "observation"][~m])
    norms = out["agents", "observation"][m].norm(dim=-1)
    torch.testing.assert_close(norms, torch.full_like(norms, env.config.s0))
    for key, value in env._state.items():
        assert torch.equal(value[..., ~m], before[key][..., ~m])


def test_collector_cut_seeding_and_state_dict():
    """A collector runs it; a swimmer past max_separation cuts its swarm's episode (a
    truncation); the same seed gives the same rollout, and a saved state continues bit for bit."""
    env = SwarmEnv("bk", swimmers=2, num_envs=3, seed=0)
    collector = Collector(env, None, frames_per_batch=30, total_frames=60)
    assert [batch.shape for batch in collector] == [torch.Size([3, 10])] * 2
    collector.shutdown()

    env = SwarmEnv("bk", swimmers=2, num_envs=3, seed=0)
    td = env.reset()
    env._state["separation"][0, 1, 2] = 150.0  # swimmer 1 of swarm 2 beyond max_separation = 100
    td = env.step(td.set(("agents", "action"), torch.ones(3, 2, 2)))["next"]
    assert td["cut"].squeeze(-1).tolist() == [False, False, True]
    assert td["truncated"].squeeze(-1).tolist() == [False, False, True] and not td["terminated"].any()
    assert td["agents", "done"][2].all() and not td["agents", "done"][:2].any()

    a, b = (SwarmEnv("abc", swimmers=3, num_envs=2, seed=9) for _ in range(2))
    a.rollout(3, prescribed())
    b.load_state_dict(a.state_dict())
    action = constant_gains(a, 1.2, 0.3)
    rewards = [torch.stack([e.advance(action).reward for _ in range(4)]) for e in (a, b)]
    assert torch.equal(*rewards)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"swimmers": 0}, "swarm.swimmers must be an integer in \\[1, 1024\\]"),
        ({"swimmers": 3, "neighbours": 3}, "swarm.neighbours must be an integer in \\[0, 2\\]"),
        ({"cohesion": -0.1}, "swarm.cohesion must be in \\[0, 100\\]"),
        ({"target_noise": 1.5}, "swarm.target_noise must be in \\[0, 1\\]"),
    ],
)
def test_bad_swarms_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SwarmEnv("bk", **kwargs)


def test_bad_actions_are_refused():
    env = SwarmEnv("bk", swimmers=2, num_envs=3, seed=0)
    env.reset()
    with pytest.raises(ValueError, match="action must have shape \\(3, 2, 2\\)"):
        env.advance(torch.ones(3, 2))
    with pytest.raises(ValueError, match="action must be finite and within"):
        env.advance(torch.full((3, 2, 2), float("nan")))
