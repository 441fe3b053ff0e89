"""SwimmerEnv: specs, TorchRL integration, resets, seeding, dtypes, numerical guards."""

import math

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from pirl import SwimmerEnv
from pirl.evaluation import episode_returns
from pirl.modules.actor import gain_actor
from pirl.modules.policies import prescribed_control
from pirl.physics.flows import FLOWS, advected
from pirl.physics.flows.advected import AdvectedPair
from pirl.stats import mean_se

ADVECTED = [name for name, flow in FLOWS.items() if issubclass(flow, AdvectedPair)]


@pytest.mark.parametrize("flow", FLOWS)
@pytest.mark.parametrize("observe", [["separation"], ["separation", "relative_velocity"]])
@pytest.mark.parametrize("action_mode", ["gain", "vector"])
def test_check_env_specs(flow, observe, action_mode):
    env = SwimmerEnv(flow, num_envs=5, seed=0, observe=observe, action_mode=action_mode)
    check_env_specs(env)
    td = env.rollout(3)
    d = env.config.dim
    assert td["observation"].shape == (5, 3, d * len(observe))
    assert td["action"].shape == (5, 3, 1 if action_mode == "gain" else d)
    assert td["next", "reward"].shape == (5, 3, 1)


@pytest.mark.parametrize("flow", FLOWS)
def test_transforms_and_collector(flow):
    env = TransformedEnv(SwimmerEnv(flow, num_envs=4, seed=0), StepCounter())
    env.append_transform(RewardSum())
    policy = prescribed_control(env.base_env.config, 1.0)
    td = env.rollout(250, policy, break_when_any_done=False)
    # StepCounter counts to the horizon (200 steps), then the env auto-resets.
    assert td["next", "step_count"][:, 199].eq(200).all()
    assert td["next", "truncated"][:, 199].all()
    assert td["next", "time"][:, 199].allclose(torch.tensor(10.0))
    assert td["next", "step_count"][:, 200].eq(1).all()
    episode = td["next", "reward"][:, :200].sum(1)
    assert torch.allclose(td["next", "episode_reward"][:, 199], episode, rtol=1e-5)

    collector = Collector(
        SwimmerEnv(flow, num_envs=8, seed=1),
        policy,
        frames_per_batch=8 * 50,
        total_frames=8 * 250,
        auto_register_policy_transforms=False,
    )
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 5
    assert all(b.shape == (8, 50) for b in batches)
    assert sum(int(b["next", "truncated"].sum()) for b in batches) == 8


def test_a_state_past_max_separation_is_cut_a_truncation_and_the_env_restarts():
    """The cut at max_separation is a truncation (the problem has no terminal state):
    truncated, cut and done, not terminated; only there. step_and_maybe_reset restarts
    that env alone (time 0, |s| = s0) and RewardSum's episode return starts again."""
    env = TransformedEnv(SwimmerEnv("bk", num_envs=3, seed=0), RewardSum())
    base = env.base_env
    td = env.reset()
    base._state["separation"][:, 1] = torch.tensor([150.0, 0.0])  # env 1 beyond max_separation = 100
    td, after = env.step_and_maybe_reset(prescribed_control(base.config, 1.0)(td))
    flags = {key: td["next", key].squeeze(-1).tolist() for key in ("truncated", "terminated", "cut", "done")}
    assert flags == {
        "truncated": [False, True, False],
        "terminated": [False, False, False],
        "cut": [False, True, False],
        "done": [False, True, False],
    }
    assert after["time"].squeeze(-1).tolist() == [pytest.approx(0.05), 0.0, pytest.approx(0.05)]
    assert after["observation"][1].norm().item() == pytest.approx(base.config.s0, rel=1e-6)
    assert after["episode_reward"][1].item() == 0.0 and after["episode_reward"][0].item() < 0.0
    assert not after["cut"].any()


@pytest.mark.parametrize("flow", FLOWS)
def test_time_and_horizon(flow):
    env = SwimmerEnv(flow, num_envs=3, seed=0)
    td = env.rollout(200, prescribed_control(env.config, 1.0))
    k = torch.arange(1, 201, dtype=torch.float32) * 0.05
    assert torch.equal(td["next", "time"][0, :, 0], k)  # k Δ from an integer counter: no drift
    assert not td["next", "truncated"][:, :199].any()
    assert td["next", "truncated"][:, 199].all()
    assert (td["observation"][:, 0].norm(dim=-1) - env.config.s0).abs().max() < 1e-6


@pytest.mark.device
@pytest.mark.parametrize("flow", FLOWS)
def test_partial_reset_honours_mask(flow, device):
    env = SwimmerEnv(flow, num_envs=6, seed=0, device=device)
    policy = prescribed_control(env.config, 0.5)
    td = env.rollout(10, policy.to(device))
    last = td[:, -1]["next"]
    state_before = {k: v.clone() for k, v in env._state.items()}
    mask = torch.tensor([True, False, True, False, False, True], device=device).unsqueeze(-1)
    out = env.reset(last.clone().set("_reset", mask))
    m = mask.squeeze(-1)
    assert torch.equal(out["time"][m], torch.zeros(3, 1, device=device))
    assert torch.equal(out["time"][~m], last["time"][~m])
    assert torch.equal(out["observation"][~m], last["observation"][~m])
    assert torch.allclose(out["observation"][m].norm(dim=-1), torch.full((3,), env.config.s0, device=device))
    for key, value in env._state.items():  # the internal state, not only the returned tensordict
        assert torch.equal(value[..., ~m], state_before[key][..., ~m])
        assert not torch.equal(value[..., m], state_before[key][..., m])


@pytest.mark.device
@pytest.mark.parametrize("flow", FLOWS)
def test_prescribed_control_returns_on_the_device_are_the_cpu_s(flow, device):
    """Prescribed control at φ = 1 over 1,000 episodes of T = 1 on the device and on the
    CPU (seeds 0 and 1: independent noise on either device): the mean returns agree
    within 4 SE of their difference."""
    episodes = 1000

    def mean_and_se(where: torch.device, seed: int) -> tuple[float, float]:
        env = SwimmerEnv(flow, num_envs=episodes, seed=seed, device=where, horizon=1.0)
        returns = episode_returns(env, prescribed_control(env.config, 1.0), episodes, progress=False)
        return mean_se(returns.paper)

    (on_device, se_device), (on_cpu, se_cpu) = mean_and_se(device, 0), mean_and_se(torch.device("cpu"), 1)
    assert abs(on_device - on_cpu) < 4 * math.hypot(se_device, se_cpu), (on_device, on_cpu, se_device, se_cpu)


@pytest.mark.parametrize("flow", FLOWS)
def test_seed_gives_bitwise_identical_rollouts(flow):
    def rollout(seed):
        env = SwimmerEnv(flow, num_envs=4, seed=seed, observe=["separation", "relative_velocity"])
        torch.manual_seed(123)  # the random policy draws from the global generator
        return env.rollout(50)

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert torch.equal(a["next", "reward"], b["next", "reward"])
    assert not torch.equal(a["next", "observation"], c["next", "observation"])
    env = SwimmerEnv(flow, num_envs=4, seed=0)
    env.set_seed(7)
    torch.manual_seed(123)
    assert torch.equal(env.rollout(50)["next", "reward"], a["next", "reward"])


@pytest.mark.parametrize("flow", FLOWS)
@pytest.mark.parametrize("action_mode", ["gain", "vector"])
def test_nothing_kept_is_a_view_of_the_reused_noise_buffer(flow, action_mode):
    """The step's normals are drawn into one buffer that the next step overwrites."""
    env = SwimmerEnv(flow, num_envs=6, seed=0, action_mode=action_mode, observe=["separation", "relative_velocity"])
    td = env.rollout(3)
    buffer = env.flow._noise.untyped_storage().data_ptr()
    kept = [*env._state.values(), *td.values(include_nested=True, leaves_only=True)]
    assert all(t.untyped_storage().data_ptr() != buffer for t in kept)


@pytest.mark.parametrize("flow", FLOWS)
def test_float64_and_device_move(flow):
    env = SwimmerEnv(flow, num_envs=3, seed=0, dtype="float64").to("cpu")
    td = env.rollout(5, prescribed_control(env.config, 1.0).double())
    assert td["next", "observation"].dtype == torch.float64
    assert td["next", "reward"].dtype == torch.float64
    check_env_specs(env)


@pytest.mark.parametrize("flow", FLOWS)
@pytest.mark.parametrize("action_mode", ["gain", "vector"])
@pytest.mark.parametrize("action", [-5.0, 0.0, 5.0, "random"])
def test_no_nan_over_full_horizon(flow, action_mode, action):
    env = SwimmerEnv(flow, num_envs=64, seed=0, action_mode=action_mode, observe=["separation", "relative_velocity"])
    if action == "random":
        policy = None
    else:
        shape = (64, env.flow.action_dim)
        policy = lambda td: td.set("action", torch.full(shape, action))  # noqa: E731
    td = env.rollout(200, policy, break_when_any_done=False)
    for key in ["observation", "reward", "time"]:
        assert torch.isfinite(td["next", key]).all(), key
    assert (td["next", "reward"] <= 0).all()
    if action == -5.0 and action_mode == "gain":
        # |s| grows like e^{5t}: every episode hits max_separation and is cut, not clipped.
        assert td["next", "cut"].any(1).all()
        hit = td["next", "observation"][..., : env.config.dim].norm(dim=-1)[td["next", "cut"].squeeze(-1)]
        assert (hit > env.config.max_separation).all()


@pytest.mark.parametrize("flow", ADVECTED)
def test_relative_velocity_of_an_advected_pair_is_the_velocity_difference(flow):
    env = SwimmerEnv(flow, num_envs=5, seed=0, observe=["separation", "relative_velocity"])
    td = env.reset()
    d = env.config.dim
    s, u = td["observation"][:, :d], td["observation"][:, d:]
    xp = env._state["passive"].T
    v = env.flow.velocity
    expected = (v(xp.T) - v((xp - s).T)).T
    assert torch.allclose(u, expected, atol=1e-6)


def test_relative_velocity_of_colored_bk_is_sigma_s():
    env = SwimmerEnv("bk_colored", num_envs=5, seed=0, observe=["separation", "relative_velocity"])
    td = env.reset()
    sigma = env._state["gradient"].permute(2, 0, 1)
    assert torch.allclose(td["observation"][:, 2:], (sigma @ td["observation"][:, :2, None]).squeeze(-1))


@pytest.mark.parametrize("flow", ADVECTED)
def test_pair_velocity_is_the_same_in_all_of_its_forms(monkeypatch, flow):
    """A large eager batch of advected pairs writes (x_p, x_a) and the velocity in place;
    a small batch (up to STACKED_BATCH envs) and torch.compile stack them: the same
    numbers, bit for bit."""

    def rollout():
        env = SwimmerEnv(flow, num_envs=7, seed=2, observe=["separation", "relative_velocity"])
        return env.rollout(20, prescribed_control(env.config, 1.1))

    stacked = rollout()
    monkeypatch.setattr(advected, "STACKED_BATCH", 0)
    in_place = rollout()
    monkeypatch.setattr(torch.compiler, "is_compiling", lambda: True)
    compiling = rollout()
    for key in ("observation", "reward"):
        assert torch.equal(in_place["next", key], stacked["next", key])
        assert torch.equal(in_place["next", key], compiling["next", key])


def test_compiled_substeps_match_eager():
    eager = SwimmerEnv("bk_colored", num_envs=8, seed=5)
    compiled = SwimmerEnv("bk_colored", num_envs=8, seed=5, compile_flow=True)
    # the flow's own loop is compiled (TorchRL's ``compile=`` would compile the env step)
    assert hasattr(compiled.flow._advance, "_torchdynamo_orig_callable")
    assert not hasattr(eager.flow._advance, "_torchdynamo_orig_callable")
    policy = prescribed_control(eager.config, 0.8)
    a, b = eager.rollout(20, policy), compiled.rollout(20, policy)
    assert torch.allclose(a["next", "observation"], b["next", "observation"], rtol=1e-5, atol=1e-7)
    assert torch.allclose(a["next", "reward"], b["next", "reward"], rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("flow", FLOWS)
def test_a_trainable_policy_builds_no_graph_through_the_state(flow):
    """A rollout outside ``torch.no_grad()`` with an actor whose parameters require grad
    (the usual TorchRL call): it runs on every flow, and what the env returns and keeps
    carries no autograd graph."""
    env = SwimmerEnv(flow, num_envs=4, seed=0, observe=["separation", "relative_velocity"])
    actor = gain_actor(env.config, init_gain=1.0)
    assert any(p.requires_grad for p in actor.parameters())
    td = env.rollout(3, actor)
    assert td["action"].requires_grad  # the actor's output, as TorchRL keeps it
    for key in (("next", "observation"), ("next", "reward"), ("next", "time")):
        assert not td[key].requires_grad, key
    assert not any(value.requires_grad for value in env._state.values())
