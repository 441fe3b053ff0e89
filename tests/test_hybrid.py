"""The hybrid switches to prescribed control when the actor's advantage is poor."""

import math

import torch
from torchrl.envs import TransformedEnv

from pirl import SwimmerEnv
from pirl.envs.transforms import PreviousReward
from pirl.evaluation import episode_returns
from pirl.modules.hybrid import HybridPolicy
from pirl.modules.physicist import PhysicistValue
from pirl.modules.policies import prescribed_control


def _env(seed):
    return TransformedEnv(SwimmerEnv("abc", num_envs=500, seed=seed), PreviousReward())


def test_previous_reward_transform():
    env = _env(0)
    td = env.reset()
    assert torch.equal(td["previous_reward"], torch.zeros(500, 1))
    td = env.rollout(3, prescribed_control(env.base_env.config, 1.0))
    assert torch.equal(td["next", "previous_reward"], td["next", "reward"])


def test_hybrid_takes_over_from_a_bad_actor_and_improves_the_return():
    config = SwimmerEnv("abc").config
    bad = prescribed_control(config, -0.5)  # swims away: the physicist's advantage is negative
    fallback = prescribed_control(config, 1.1)
    physicist = PhysicistValue.from_config(config, phi=1.1)
    hybrid = HybridPolicy(bad, fallback, physicist, window=5, threshold=0.0)

    env = _env(1)
    td = env.rollout(config.n_steps, hybrid, break_when_any_done=False)
    used = td["fallback"].squeeze(-1).float()
    assert used[:, :5].sum() == 0  # nothing is known before the window fills
    assert used[:, 5:].mean() > 0.5  # then the fallback acts most of the time

    returns_bad = episode_returns(_env(2), bad, 500, progress=False).paper
    returns_hybrid = episode_returns(_env(2), HybridPolicy(bad, fallback, physicist, window=5), 500, progress=False)
    diff = returns_hybrid.paper.mean() - returns_bad.mean()
    se = math.hypot(returns_hybrid.paper.std() / math.sqrt(500), returns_bad.std() / math.sqrt(500))
    assert diff > 4 * se


def test_hybrid_keeps_a_good_actor():
    config = SwimmerEnv("abc").config
    good = prescribed_control(config, 1.1)
    physicist = PhysicistValue.from_config(config, phi=1.1)
    hybrid = HybridPolicy(good, prescribed_control(config, 3.0), physicist, window=10, threshold=-1e9)
    td = _env(3).rollout(50, hybrid, break_when_any_done=False)
    assert not td["fallback"].any()
