"""The swarm as a PettingZoo ParallelEnv: PettingZoo's own API and seed tests, and its
episodes against SwarmEnv(num_envs=1)'s.

Equality checks are exact: the adaptor steps its SwarmEnv through ``advance``, the step
``SwarmEnv.step`` runs, with the same torch generator, so every float is bit-identical.
"""

import re
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils.conversions import parallel_to_aec
from torchrl.envs.libs.pettingzoo import PettingZooWrapper

from pirl.envs.pettingzoo import SwarmParallelEnv, parallel_env
from pirl.envs.swarm import SwarmEnv
from pirl.physics.swarm import SwarmConfig

FLOWS = ["bk", "bk_colored", "abc", "taylor_green"]
#: Episodes of 20 steps (T = 1, Δ = 0.05): an API test of 30 cycles ends one.
SHORT = {"horizon": 1.0}


@pytest.mark.parametrize(
    ("flow", "kwargs"),
    [(flow, {"swimmers": 3}) for flow in FLOWS]
    + [
        ("bk", {"swimmers": 1}),
        ("abc", {"swimmers": 4, "action_mode": "vector", "observe_mean": True, "neighbours": 2, "dtype": "float64"}),
        ("bk_colored", {"swimmers": 2, "observe": ["separation", "relative_velocity"], "cohesion": 1.0}),
    ],
)
def test_parallel_api_test_passes_and_the_episode_ends(flow, kwargs):
    env = parallel_env(flow, **SHORT, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # PettingZoo reports what its test finds wrong as warnings
        parallel_api_test(env, num_cycles=30)
    assert env.agents == []  # the last episode ended (at T or at the cut) within the test's cycles
    assert env.metadata["name"] == "pirl_swarm_v0"


def test_aec_api_test_passes_through_parallel_to_aec():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        api_test(parallel_to_aec(parallel_env("abc", swimmers=2, **SHORT)), num_cycles=50)
    # only its advice on an unbounded observation Box (the separation is unbounded), for each agent
    assert {re.sub(r"\s+", " ", str(w.message)) for w in caught} == {
        "Agent's maximum observation space value is infinity. This is probably too high",
        "Agent's minimum observation space value is -infinity. This is probably too low.",
    }


@pytest.mark.parametrize("flow", ["bk", "abc"])
def test_parallel_seed_test_passes(flow):
    parallel_seed_test(lambda: parallel_env(flow, swimmers=3, **SHORT))


def test_spaces_from_the_swarm_env_specs():
    env = parallel_env("abc", swimmers=5, observe_mean=True, neighbours=2, dtype="float64")
    assert env.possible_agents == [f"swimmer_{i}" for i in range(5)] and env.agents == []
    for agent in env.possible_agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        # s_i, s̄ and two neighbours' positions, in R^3 each
        assert env.observation_space(agent) == gymnasium.spaces.Box(-np.inf, np.inf, (12,), np.float64)
        assert env.action_space(agent) == gymnasium.spaces.Box(-5.0, 5.0, (2,), np.float64)
    vector = parallel_env("bk", swimmers=2, dim=3, action_mode="vector", observe=["separation", "relative_velocity"])
    assert vector.action_space("swimmer_1") == gymnasium.spaces.Box(-5.0, 5.0, (3,), np.float32)
    assert vector.observation_space("swimmer_1") == gymnasium.spaces.Box(-np.inf, np.inf, (6,), np.float32)

    obs, infos = env.reset(seed=0)
    assert env.agents == env.possible_agents
    assert set(obs) == set(infos) == set(env.possible_agents)
    separations = np.stack([obs[a][:3] for a in env.possible_agents])
    np.testing.assert_allclose(np.linalg.norm(separations, axis=-1), 2 * np.pi / 10, rtol=1e-12)
    for agent in env.possible_agents:  # s̄ is every agent's, after its own s_i
        assert obs[agent].dtype == np.float64 and obs[agent] in env.observation_space(agent)
        np.testing.assert_allclose(obs[agent][3:6], separations.mean(0), rtol=1e-12)
        assert infos[agent] == {"time": 0.0, "cut": False}


def _steer(obs, mode, outward, jitter, dim):
    """An action from an agent's observation (its s_i first): gains (φ_∥, φ_⊥), or a force;
    toward the target, or away from it (``outward``) so that the swarm is cut."""
    if mode == "gain":
        return np.array([-5.0, -5.0] if outward else [2.0 + jitter, 1.0], np.float32)
    s = obs[:dim]
    return np.clip(s * (-20.0 if outward else 3.0 + jitter), -5.0, 5.0).astype(np.float32)


@pytest.mark.parametrize("flow", FLOWS)
@pytest.mark.parametrize("mode", ["gain", "vector"])
def test_episodes_equal_swarm_env_through_a_cut_a_truncation_and_resets(flow, mode):
    """Episode after episode (truncated at T, cut past max_separation, then reset) the
    observations, rewards, flags, time and cut equal SwarmEnv(num_envs=1, seed)'s, bit for bit."""
    m, seed = 3, 17
    jitter = np.random.default_rng(seed).uniform(0.0, 1.0, (3 * 20, m))
    kwargs = {"swimmers": m, "cohesion": 0.5, "action_mode": mode, "max_separation": 1.0, **SHORT}
    env = SwarmParallelEnv(flow, **kwargs)
    ref = SwarmEnv(flow, num_envs=1, seed=seed, **kwargs)
    ends, k = [], 0
    for episode, outward in enumerate((False, True, False)):
        obs, infos = env.reset(seed=seed if episode == 0 else None)
        td = ref.reset()
        np.testing.assert_array_equal(np.stack([obs[a] for a in env.agents]), td["agents", "observation"][0].numpy())
        while env.agents:
            agents = env.agents
            actions = {a: _steer(obs[a], mode, outward, jitter[k, i], ref.config.dim) for i, a in enumerate(agents)}
            obs, rewards, terminations, truncations, infos = env.step(actions)
            action = torch.from_numpy(np.stack([actions[a] for a in agents]))[None]
            td = ref.step(td.set(("agents", "action"), action))["next"]
            np.testing.assert_array_equal(np.stack([obs[a] for a in agents]), td["agents", "observation"][0].numpy())
            assert [rewards[a] for a in agents] == td["agents", "reward"][0, :, 0].tolist()
            assert all(isinstance(r, float) for r in rewards.values())
            assert terminations == dict.fromkeys(agents, False)
            assert truncations == dict.fromkeys(agents, bool(td["truncated"]))
            assert infos == {a: {"time": float(td["time"]), "cut": bool(td["cut"])} for a in agents}
            assert bool(td["done"]) == (env.agents == [])
            k += 1
        ends.append("cut" if infos["swimmer_0"]["cut"] else "truncated")
    assert ends == ["truncated", "cut", "truncated"]


def test_seeding():
    """A seed gives the same episode in any env; ``reset()`` without one goes on with the
    generator (a new episode); another seed another start."""

    def episode(env, seed=None, steps=10):
        obs, _ = env.reset(seed=seed)
        observed, rewards = [np.stack(list(obs.values()))], []
        for _ in range(steps):
            obs, reward, *_ = env.step({a: np.array([1.0, 0.5], np.float32) for a in env.agents})
            observed.append(np.stack(list(obs.values())))
            rewards.append(list(reward.values()))
        return np.stack(observed), np.array(rewards)

    first, second = parallel_env("bk_colored", swimmers=4), parallel_env("bk_colored", swimmers=4)
    a = episode(first, seed=5)
    b = episode(second, seed=5)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(episode(first, seed=5)[1], a[1])
    assert not np.array_equal(episode(first)[0][0], a[0][0])  # the generator went on
    assert not np.array_equal(episode(second, seed=6)[0][0], a[0][0])


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested using version:UserWarning")
def test_torchrl_pettingzoo_wrapper_runs_the_adaptor_as_the_swarm_env():
    """TorchRL's PettingZooWrapper over the adaptor (its group "swimmer", from the agents'
    names) gives SwarmEnv's rollout under the same seed and actions."""
    m, seed, steps = 3, 2, 25
    gains = torch.tensor([[1.5, 0.5], [1.0, 2.0], [2.5, 1.0]])
    wrapped = PettingZooWrapper(env=parallel_env("abc", swimmers=m), use_mask=False)
    rollout = wrapped.rollout(
        steps, lambda td: td.set(("swimmer", "action"), gains), auto_reset=False, tensordict=wrapped.reset(seed=seed)
    )
    ref = SwarmEnv("abc", swimmers=m, seed=seed).rollout(steps, lambda td: td.set(("agents", "action"), gains[None]))
    assert rollout.shape == (steps,)
    torch.testing.assert_close(rollout["swimmer", "observation"], ref["agents", "observation"][0], rtol=0, atol=0)
    torch.testing.assert_close(rollout["next", "swimmer", "reward"], ref["next", "agents", "reward"][0], rtol=0, atol=0)


def test_bad_actions_get_the_envs_errors():
    env = parallel_env("bk", swimmers=2)
    good = {"swimmer_0": np.ones(2, np.float32), "swimmer_1": np.ones(2, np.float32)}
    with pytest.raises(gymnasium.error.ResetNeeded, match=r"call reset\(\) before step\(\)"):
        env.step(good)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must be a dict with one action per agent of \['swimmer_0', 'swim"):
        env.step({"swimmer_0": np.ones(2, np.float32)})
    with pytest.raises(ValueError, match=r"got \['swimmer_0', 'swimmer_1', 'swimmer_2'\]"):
        env.step({**good, "swimmer_2": np.ones(2, np.float32)})
    with pytest.raises(ValueError, match=r"actions must be a dict .*, got a ndarray"):
        env.step(np.ones((2, 2), np.float32))
    with pytest.raises(ValueError, match=r"actions\['swimmer_1'\] must have shape \(2,\), got \(1,\)"):
        env.step({**good, "swimmer_1": np.ones(1, np.float32)})
    with pytest.raises(ValueError, match=r"action must be finite and within \[-5, 5\]"):
        env.step({**good, "swimmer_1": np.array([5.5, 0.0], np.float32)})
    with pytest.raises(ValueError, match=r"action must be finite and within \[-5, 5\]"):
        env.step({**good, "swimmer_0": np.array([np.nan, 0.0], np.float32)})
    env.step(good)  # the env is unharmed by the rejected calls
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, "):
        env.reset(seed=-1)
    with pytest.raises(ValueError, match=r"options must be a dict or None, got 'fast'"):
        env.reset(options="fast")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"swimmers": 0}, r"swarm\.swimmers must be an integer in \[1, 1024\], got 0"),
        ({"cohesion": -1.0}, r"swarm\.cohesion must be in \[0, "),
        ({"swimmers": 3, "neighbours": 3}, r"swarm\.neighbours must be an integer in \[0, 2\], got 3"),
        ({"target_noise": 1.5}, r"swarm\.target_noise must be in \[0, 1\]"),
        ({"kappa": -1.0}, r"^flow\.kappa"),
        ({"dtype": "float16"}, r"dtype must be one of \['float32', 'float64'\]"),
    ],
)
def test_bad_constructor_kwargs_get_the_envs_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        parallel_env("bk", **kwargs)
    with pytest.raises(ValueError, match=match):  # the same error as the env's own
        SwarmEnv("bk", **kwargs)


def test_swarm_config_num_envs_and_seed_kwargs():
    env = parallel_env("bk", swarm=SwarmConfig(swimmers=3, observe_mean=True))
    assert env.possible_agents == ["swimmer_0", "swimmer_1", "swimmer_2"]
    assert env.observation_space("swimmer_0").shape == (4,)
    assert parallel_env().swarm_env.swarm == SwarmConfig()  # the config's defaults
    with pytest.raises(ValueError, match=r"give the swarm as swarm= or as its fields, not both"):
        parallel_env("bk", swarm=SwarmConfig(), swimmers=3)
    with pytest.raises(ValueError, match=r"num_envs: SwarmParallelEnv takes no num_envs \(it is one swarm\)"):
        parallel_env("bk", num_envs=4)
    with pytest.raises(ValueError, match=r"seed: SwarmParallelEnv takes no seed \(seed it with reset\(seed=...\)\)"):
        parallel_env("bk", seed=0)


def test_step_after_the_episode_needs_a_reset():
    env = parallel_env("bk", swimmers=2, horizon=0.1)  # two steps
    env.reset(seed=0)
    actions = dict.fromkeys(env.possible_agents, np.ones(2, np.float32))
    assert env.step(actions)[3] == dict.fromkeys(env.possible_agents, False)
    assert env.step(actions)[3] == dict.fromkeys(env.possible_agents, True) and env.agents == []
    with pytest.raises(gymnasium.error.ResetNeeded, match=r"the episode has ended"):
        env.step(actions)
    env.reset()
    assert env.agents == env.possible_agents
