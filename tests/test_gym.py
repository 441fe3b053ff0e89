"""Gymnasium ids, the native vector env, and use from TorchRL's GymEnv and stable-baselines3.

Equality checks are exact: the gymnasium envs drive a SwimmerEnv through the same
code path with the same torch generator, so every float is bit-identical.
"""

import importlib
import re
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from hydra import compose, initialize_config_module
from tensordict import TensorDict
from torchrl.envs import GymEnv

import pirl
from pirl import SwimmerEnv, flow_config
from pirl.bench import bench_gym
from pirl.envs.gym import SwimmerGymEnv, SwimmerVectorEnv, gym_ids, register_gym_envs
from pirl.physics.flows import FLOWS
from pirl.schema import flow_from, register_configs

GYM_IDS = gym_ids()
IDS = list(GYM_IDS)
#: Warnings check_env gives for any env with an unbounded observation and a [-5, 5]
#: action Box (it recommends [-1, 1] for every 1-D action Box wider than that).
CHECK_ENV_WARNINGS = [
    "A Box observation space maximum value is infinity",
    "A Box observation space minimum value is -infinity",
    "For Box action spaces, we recommend using a symmetric and normalized space",
]


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Every tensor here is tiny: a second intra-op thread only adds contention on shared cores
    (stable-baselines3's 2,000 steps took 17–35 s with 2 threads on a loaded 2-core machine, 7 s with 1)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _gains(n, steps, seed=0, dim=1):
    """A seeded action sequence [steps, n, dim] in [0.5, 3]: contracting, so no episode terminates."""
    return np.random.default_rng(seed).uniform(0.5, 3.0, (steps, n, dim)).astype(np.float32)


def _swimmer_episodes(flow, n, seed, actions, episodes=1, **overrides):
    """Observations [episodes·(steps+1), n, ·] and rewards [episodes·steps, n] of a SwimmerEnv."""
    env = SwimmerEnv(flow, num_envs=n, seed=seed, **overrides)
    obs, rewards = [], []
    for _ in range(episodes):
        obs.append(env.reset()["observation"].numpy())
        for a in actions:
            out = env.step(TensorDict(action=torch.from_numpy(a), batch_size=[n]))["next"]
            obs.append(out["observation"].numpy())
            rewards.append(out["reward"].squeeze(-1).numpy())
    return np.stack(obs), np.stack(rewards)


def test_ids_registered_on_import_and_idempotently():
    for env_id, flow in GYM_IDS.items():
        spec = gymnasium.spec(env_id)
        assert spec.entry_point == "pirl.envs.gym:SwimmerGymEnv"
        assert spec.vector_entry_point == "pirl.envs.gym:SwimmerVectorEnv"
        assert spec.kwargs == {"flow": flow}
        assert spec.max_episode_steps is None  # the env truncates at its own horizon
    before = {env_id: gymnasium.spec(env_id) for env_id in IDS}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is registered twice
        register_gym_envs()
        importlib.reload(pirl)
    assert {env_id: gymnasium.spec(env_id) for env_id in IDS} == before


def test_module_prefixed_ids_in_a_fresh_interpreter():
    code = (
        "import sys, gymnasium\n"
        "assert 'pirl' not in sys.modules\n"
        "env = gymnasium.make('pirl:pirl/ABC-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "envs = gymnasium.make_vec('pirl:pirl/BKColored-v0', num_envs=3)\n"
        "print(type(env.unwrapped).__name__, obs.shape, type(envs).__name__, envs.observation_space.shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["SwimmerGymEnv", "(3,)", "SwimmerVectorEnv", "(3,", "2)"]


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [(env_id, {}) for env_id in IDS]
    + [
        ("pirl/BK-v0", {"dim": 3, "action_mode": "vector", "observe_time": True}),
        ("pirl/ABC-v0", {"observe": ["separation", "relative_velocity"], "dtype": "float64"}),
    ],
)
def test_check_env(env_id, kwargs):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gymnasium.make(env_id, **kwargs).unwrapped)
    messages = sorted(re.sub(r"\x1b\[\d+m", "", str(w.message)) for w in caught)
    assert len(messages) == len(CHECK_ENV_WARNINGS)
    for message, expected in zip(messages, CHECK_ENV_WARNINGS, strict=True):
        assert expected in message


@pytest.mark.parametrize("env_id", IDS)
def test_make_and_make_vec_step_without_warnings(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gymnasium.make(env_id)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        envs = gymnasium.make_vec(env_id, num_envs=4)
        envs.reset(seed=0)
        envs.step(envs.action_space.sample())
    assert isinstance(envs, SwimmerVectorEnv)


def test_spaces_and_info():
    env = gymnasium.make("pirl/BK-v0", dim=3, action_mode="vector", observe_time=True)
    assert env.action_space == gymnasium.spaces.Box(-5.0, 5.0, (3,), np.float32)
    box = env.observation_space
    assert box.shape == (4,) and box.dtype == np.float32
    np.testing.assert_array_equal(box.low, [-np.inf] * 3 + [0.0])
    np.testing.assert_array_equal(box.high, [np.inf] * 3 + [10.0])
    obs, info = env.reset(seed=1)
    assert obs[-1] == 0.0 and info["time"] == 0.0
    np.testing.assert_allclose(np.linalg.norm(info["separation"]), 2 * np.pi / 10, rtol=1e-6)
    for k in range(1, 4):
        obs, reward, terminated, truncated, info = env.step(np.array([0.5, -0.5, 1.0], np.float32))
        assert isinstance(reward, float) and reward < 0
        assert terminated is False and truncated is False and info["cut"] is False
        assert info["time"] == pytest.approx(0.05 * k) and obs[-1] == np.float32(info["time"])
        np.testing.assert_array_equal(info["separation"], obs[:3])

    gain = gymnasium.make("pirl/ABC-v0", observe=["relative_velocity"], dtype="float64")
    assert gain.action_space == gymnasium.spaces.Box(-5.0, 5.0, (1,), np.float64)
    obs, info = gain.reset(seed=0)
    assert obs.dtype == np.float64 and obs.shape == (3,) and info["separation"].shape == (3,)
    assert not np.allclose(obs, info["separation"])  # the relative velocity is observed, the separation is in info


@pytest.mark.parametrize("env_id", IDS)
def test_single_env_episode_equals_swimmer_env(env_id):
    flow, seed = GYM_IDS[env_id], 11
    actions = _gains(1, 200, seed=seed)
    env = gymnasium.make(env_id)
    obs, _ = env.reset(seed=seed)
    observed, rewards = [obs], []
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a[0])
        observed.append(obs)
        rewards.append(reward)
    assert not terminated and truncated
    ref_obs, ref_rewards = _swimmer_episodes(flow, 1, seed, actions)
    np.testing.assert_array_equal(np.stack(observed), ref_obs[:, 0])
    np.testing.assert_array_equal(np.array(rewards), ref_rewards[:, 0])


def _steer(obs, mode, outward, jitter):
    """A gain or force from the separation (the observation's first d entries): toward the
    passive particle, or away from it (``outward``) so that the episode is cut."""
    if mode == "gain":
        return np.array([-5.0 if outward else 2.0 + jitter], np.float32)
    s = obs[: obs.shape[0] // 2]
    return np.clip(s * (-20.0 if outward else 3.0 + jitter), -5.0, 5.0).astype(np.float32)


@pytest.mark.parametrize("flow", FLOWS)
@pytest.mark.parametrize("mode", ["gain", "vector"])
def test_single_env_equals_swimmer_env_through_a_cut_a_truncation_and_resets(flow, mode):
    """The gymnasium env steps its SwimmerEnv through ``advance``, not TorchRL's ``step``:
    episode after episode (truncated at T, cut past max_separation, then reset) its
    observations, rewards, flags and info equal SwimmerEnv(num_envs=1)'s, bit for bit."""
    seed, jitter = 13, np.random.default_rng(13).uniform(0.0, 1.0, 3 * 20)
    kwargs = {"action_mode": mode, "horizon": 1.0, "max_separation": 1.0}
    kwargs["observe"] = ["separation", "relative_velocity"]
    env = SwimmerGymEnv(flow, **kwargs)
    ref = SwimmerEnv(flow, num_envs=1, seed=seed, **kwargs)
    ends, k = [], 0
    for episode, outward in enumerate((False, True, False)):
        obs, info = env.reset(seed=seed if episode == 0 else None)
        td = ref.reset()
        np.testing.assert_array_equal(obs, td["observation"][0].numpy())
        assert info["time"] == 0.0
        np.testing.assert_array_equal(info["separation"], ref.flow.separation(ref._state)[0].numpy())
        done = False
        while not done:
            action = _steer(obs, mode, outward, jitter[k])
            obs, reward, terminated, truncated, info = env.step(action)
            td = ref.step(td.set("action", torch.from_numpy(action)[None]))["next"]
            np.testing.assert_array_equal(obs, td["observation"][0].numpy())
            assert reward == float(td["reward"]) and isinstance(reward, float)
            assert (terminated, truncated) == (bool(td["terminated"]), bool(td["truncated"]))
            assert terminated is False and info["cut"] is bool(td["cut"])
            assert info["time"] == float(td["time"])
            np.testing.assert_array_equal(info["separation"], ref.flow.separation(ref._state)[0].numpy())
            done, k = truncated, k + 1
        ends.append("cut" if info["cut"] else "truncated")
    assert ends == ["truncated", "cut", "truncated"]


def test_gym_envs_pass_compile_flow_to_the_swimmer_env():
    """``compile_flow=True`` (opt-in: equal to the eager flow to float rounding, see
    test_env.test_compiled_substeps_match_eager) compiles the flow the gymnasium env steps."""
    for env in (
        gymnasium.make("pirl/ABC-v0", compile_flow=True),
        gymnasium.make_vec("pirl/ABC-v0", 2, compile_flow=True),
    ):
        assert hasattr(env.unwrapped.swimmer.flow._advance, "_torchdynamo_orig_callable")
    assert not hasattr(SwimmerGymEnv("abc").swimmer.flow._advance, "_torchdynamo_orig_callable")


def test_vector_env_equals_swimmer_env_over_consecutive_episodes():
    """Seed s: the batch is SwimmerEnv(num_envs=n, seed=s); the call after the horizon is its reset."""
    n, seed = 8, 3
    actions = _gains(n, 200, seed=seed)
    envs = gymnasium.make_vec("pirl/ABC-v0", num_envs=n)
    obs, info = envs.reset(seed=seed)
    observed, rewards = [obs], []
    for episode in range(2):
        for a in actions:
            obs, reward, terminated, truncated, info = envs.step(a)
            observed.append(obs)
            rewards.append(reward)
            assert info["_time"].all() and info["_separation"].all()
        assert truncated.all() and not terminated.any()
        np.testing.assert_allclose(info["time"], 10.0)
        if episode == 0:  # next-step autoreset: this call resets, ignores its action, rewards 0
            obs, reward, terminated, truncated, info = envs.step(actions[0])
            assert not (terminated.any() or truncated.any()) and (reward == 0).all() and (info["time"] == 0).all()
            observed.append(obs)
    ref_obs, ref_rewards = _swimmer_episodes("abc", n, seed, actions, episodes=2)
    np.testing.assert_array_equal(np.stack(observed), ref_obs)
    np.testing.assert_array_equal(np.stack(rewards), ref_rewards)
    assert np.stack(rewards).dtype == np.float64


def test_vector_env_of_one_equals_the_single_env():
    seed, actions = 5, _gains(1, 50, seed=5)
    env, envs = gymnasium.make("pirl/BKColored-v0"), gymnasium.make_vec("pirl/BKColored-v0", num_envs=1)
    np.testing.assert_array_equal(envs.reset(seed=seed)[0][0], env.reset(seed=seed)[0])
    for a in actions:
        obs, reward, *_ = env.step(a[0])
        vobs, vreward, *_ = envs.step(a)
        np.testing.assert_array_equal(vobs[0], obs)
        assert vreward[0] == reward


def test_sync_mode_seeds_sub_env_i_with_seed_plus_i():
    n, seed, actions = 3, 7, _gains(3, 20, seed=7)
    envs = gymnasium.make_vec("pirl/BK-v0", num_envs=n, vectorization_mode="sync")
    first, _ = envs.reset(seed=seed)
    observed = [first] + [envs.step(a)[0] for a in actions]
    for i in range(n):
        ref_obs, _ = _swimmer_episodes("bk", 1, seed + i, actions[:, i : i + 1])
        np.testing.assert_array_equal(np.stack(observed)[:, i], ref_obs[:, 0])


def test_vector_env_autoresets_a_cut_sub_env_on_the_next_step():
    """Sub-env 0 is pushed apart (φ = −5) past max_separation; the others contract."""
    envs = gymnasium.make_vec("pirl/BK-v0", num_envs=4, max_separation=1.0)
    actions = np.array([[-5.0], [1.0], [1.0], [1.0]], np.float32)
    envs.reset(seed=0)
    for k in range(1, 50):  # noqa: B007 (k is the step that was cut)
        obs, reward, terminated, truncated, info = envs.step(actions)
        if info["cut"][0]:
            break
    assert info["cut"][0] and truncated[0] and not info["cut"][1:].any() and not truncated[1:].any()
    assert not terminated.any() and info["_cut"].all()
    assert np.linalg.norm(info["separation"][0]) > 1.0 and info["time"][0] == pytest.approx(0.05 * k)
    obs, reward, terminated, truncated, info = envs.step(actions)
    np.testing.assert_allclose(np.linalg.norm(obs[0]), 2 * np.pi / 10, rtol=1e-6)
    assert info["time"][0] == 0.0 and reward[0] == 0.0 and not terminated[0] and not truncated[0]
    assert not info["cut"].any()
    np.testing.assert_allclose(info["time"][1:], 0.05 * (k + 1), rtol=1e-6)
    assert (reward[1:] < 0).all()
    obs, reward, *_, info = envs.step(actions)
    assert info["time"][0] == pytest.approx(0.05) and reward[0] < 0


def _override(key, value):
    return f"flow.{key}=[{','.join(value)}]" if isinstance(value, list) else f"flow.{key}={value}"


BAD_FLOW_KWARGS = [
    ("pirl/ABC-v0", {"kappa": -1.0}),
    ("pirl/ABC-v0", {"dim": 2}),
    ("pirl/ABC-v0", {"horizon": 0.01}),
    ("pirl/BK-v0", {"dim": 4}),
    ("pirl/BK-v0", {"dt": 0.003}),
    ("pirl/BK-v0", {"action_mode": "force"}),
    ("pirl/BK-v0", {"observe": ["position"]}),
    ("pirl/BKColored-v0", {"tau": 0.0}),
]


@pytest.mark.parametrize(("env_id", "kwargs"), BAD_FLOW_KWARGS)
def test_bad_flow_kwargs_fail_at_make_with_the_hydra_config_error(env_id, kwargs):
    flow = GYM_IDS[env_id]
    register_configs()
    overrides = [f"flow={flow}"] + [_override(k, v) for k, v in kwargs.items()]
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        cfg = compose(config_name="evaluate", overrides=overrides)
    with pytest.raises(ValueError, match=r"^flow\.") as hydra_error:
        flow_from(cfg)
    with pytest.raises(ValueError) as api_error:
        flow_config(flow, **kwargs)
    assert str(api_error.value) == str(hydra_error.value)
    for make in (lambda: gymnasium.make(env_id, **kwargs), lambda: gymnasium.make_vec(env_id, num_envs=2, **kwargs)):
        with pytest.raises(ValueError) as gym_error:
            make()
        assert str(gym_error.value) == str(hydra_error.value)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"observe_time": "yes"}, ValueError, r"observe_time must be True or False"),
        ({"dtype": "float16"}, ValueError, r"dtype must be one of \['float32', 'float64'\]"),
        ({"flow": "turbulent"}, ValueError, re.escape(f"flow.name must be one of {list(FLOWS)}")),
        ({"kapa": 0.1}, TypeError, r"unexpected keyword argument 'kapa'; the 'abc' flow takes \['A', 'B'"),
    ],
)
def test_bad_gym_kwargs(kwargs, error, match):
    with pytest.raises(error, match=match):
        gymnasium.make("pirl/ABC-v0", **kwargs)
    with pytest.raises(error, match=match):
        gymnasium.make_vec("pirl/ABC-v0", num_envs=2, **kwargs)


def test_bad_calls():
    with pytest.raises(ValueError, match=r"num_envs must be an integer in \[1, inf\], got 0"):
        gymnasium.make_vec("pirl/ABC-v0", num_envs=0)
    env, envs = SwimmerGymEnv("abc"), SwimmerVectorEnv("abc", num_envs=2)
    with pytest.raises(gymnasium.error.ResetNeeded):
        envs.step(np.ones((2, 1), np.float32))
    env.reset(seed=0)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(1,\), got \(\)"):
        env.step(1.0)
    with pytest.raises(ValueError, match=r"action must have shape \(2, 1\), got \(2,\)"):
        envs.step(np.ones(2, np.float32))
    with pytest.raises(ValueError, match=r"action must be finite and within \[-5, 5\]"):
        env.step(np.array([5.5], np.float32))
    with pytest.raises(ValueError, match=r"action must be finite and within \[-5, 5\]"):
        envs.step(np.array([[1.0], [np.nan]], np.float32))
    with pytest.raises(ValueError, match=r"options: reset takes no options, got \['reset_mask'\]"):
        envs.reset(options={"reset_mask": np.ones(2, bool)})
    with pytest.raises(ValueError, match=r"seed must be one int for all 2 sub-envs"):
        envs.reset(seed=[0, 1])
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, "):
        env.reset(seed=-1)


def test_torchrl_gymenv_runs_the_swimmer_env_episode():
    env = GymEnv("pirl/ABC-v0")
    rollout = env.rollout(
        300, lambda td: td.set("action", torch.full((1,), 1.1)), auto_reset=False, tensordict=env.reset(seed=5)
    )
    ref = SwimmerEnv("abc", num_envs=1, seed=5).rollout(300, lambda td: td.set("action", torch.full((1, 1), 1.1)))[0]
    assert rollout.shape == ref.shape == (200,)  # both stop at truncation, T / Δ steps
    assert rollout["next", "truncated"][-1].item() and not rollout["next", "done"][:-1].any()
    torch.testing.assert_close(rollout["observation"], ref["observation"], rtol=0, atol=0)
    torch.testing.assert_close(rollout["next", "observation"], ref["next", "observation"], rtol=0, atol=0)
    torch.testing.assert_close(rollout["next", "reward"], ref["next", "reward"], rtol=0, atol=0)


@pytest.mark.parametrize("algorithm", ["A2C", "PPO"])
def test_stable_baselines3_trains_on_gymnasium_make(algorithm):
    import stable_baselines3

    env = gymnasium.make("pirl/ABC-v0")
    # two episodes; PPO updating after each (its default waits for 2048 steps)
    rollout = {"n_steps": 200, "batch_size": 50} if algorithm == "PPO" else {}
    model = getattr(stable_baselines3, algorithm)("MlpPolicy", env, seed=0, device="cpu", **rollout)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=400)
    assert model.num_timesteps >= 400
    episodes = list(model.ep_info_buffer)  # SB3's Monitor: every episode runs to T = 200 steps
    assert len(episodes) == 2 and all(e["l"] == 200 and -np.inf < e["r"] < 0 for e in episodes)
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert action.shape == (1,) and -5.0 <= action[0] <= 5.0


def test_bench_gym_reports_both_rates_and_their_ratio():
    result = bench_gym("pirl/ABC-v0", num_envs=64, min_time=0.1, repeats=2)
    assert set(result) == {"single_env_steps_per_s", "vector_64_steps_per_s", "speedup"}
    assert result["speedup"] == pytest.approx(result["vector_64_steps_per_s"] / result["single_env_steps_per_s"])
