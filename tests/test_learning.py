"""Every learning agent learns: from a deliberately bad start on the colored BK flow, a
short training improves the deterministic policy's return, and moves its gain the right way.

The return is compared on one shared evaluation seed: the trained and the untrained
deterministic policies are evaluated on the same episodes (the same initial separations
and the same flow noise), and the paired difference per episode is held to more than
4 of its standard errors, std(differences)/√n. An optimiser that does nothing leaves
the two policies identical: every difference is 0 and the test fails.

Budgets (seconds each on one core). The actor-critic agents (``agent.actor.init_gain=2.0``,
far above the best constant gain ≈ 0.5) train on T = 2 (40 steps) with batches of whole
episodes (``collector.rollout_steps=40``, ``collector.desynchronize=false``), 10
collector iterations: 512 envs for A2C and the hybrid, 128 for PPO (16 gradient steps
a batch); the physicist is at the start's gain, φ = 2.0 (the hybrid's fallback too, so
that only its actor can improve it). Measured over the seeds 0–7 (PPO with 256 envs;
with 128, over the seeds 0–3, paired z ≥ 200), every case improves (smallest paired
z ≈ 70) and lowers its gain; at 256 envs A2C with a learned critic did not lower it for
every seed. ``ap_paper`` is not here: it is the authors' update as published, which
random-walks rather than improves (docs/ap_paper.md); ``tests/test_ap_paper.py`` holds
it to their code step for step instead.
"""

import math

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from pirl.agents import check_run
from pirl.agents.evaluation import evaluation_env
from pirl.evaluation import episode_returns
from pirl.schema import compose_config, validate_run

#: Evaluation episodes of each policy (one batch of envs).
EPISODES = 200
#: The actor-critic agents' common setting: T = 2, batches of whole episodes.
WHOLE_EPISODES = ["flow.horizon=2.0", "collector.rollout_steps=40", "collector.desynchronize=false"]
START = ["agent.actor.init_gain=2.0"]
#: The physicist valuing the start's gain (D̃ = D(d+2)(d−1): no Lyapunov estimate).
PHYSICIST = ["baseline=physicist", "baseline.dtilde=null", "baseline.phi=2.0"]
#: 10 iterations of 512 envs × 40 steps, and of 128 for PPO.
A2C = [*WHOLE_EPISODES, *START, "collector.num_envs=512", "train.episodes=5120"]
PPO = [*WHOLE_EPISODES, *START, "collector.num_envs=128", "train.episodes=1280"]

#: case: (overrides, the untrained deterministic gain, the sign its change must have)
CASES = {
    "a2c-physicist": (["agent=a2c", *PHYSICIST, *A2C], 2.0, -1),
    "a2c-critic": (["agent=a2c", "baseline=critic", *A2C], 2.0, -1),
    "a2c-none": (["agent=a2c", "baseline=none", *A2C], 2.0, -1),
    "ppo-physicist": (["agent=ppo", *PHYSICIST, *PPO], 2.0, -1),
    "ppo-critic": (["agent=ppo", "baseline=critic", *PPO], 2.0, -1),
    "ppo-none": (["agent=ppo", "baseline=none", *PPO], 2.0, -1),
    "hybrid": (["agent=hybrid", *PHYSICIST, *A2C], 2.0, -1),
}


def _evaluate(cfg, flow, policy) -> tuple[torch.Tensor, float]:
    """The per-episode returns (the paper's metric) of the deterministic ``policy`` on the
    run's evaluation seed, and the mean gain it takes over one such episode per env."""
    returns = episode_returns(evaluation_env(cfg, flow, policy, EPISODES), policy, EPISODES, progress=False).paper
    env = evaluation_env(cfg, flow, policy, EPISODES)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        gain = env.rollout(flow.n_steps, policy, break_when_any_done=False)["action"].mean().item()
    return returns, gain


@pytest.mark.parametrize("case", list(CASES))
def test_training_improves_the_deterministic_policy(tmp_path, case):
    overrides, start, direction = CASES[case]
    cfg = compose_config("train", [*overrides, "logger=none", f"eval.episodes={EPISODES}"])
    flow = validate_run(cfg)
    agent = check_run(cfg, flow)
    torch.manual_seed(int(cfg.seed))  # as pirl.train.run does
    trained = agent.policy(agent.train(tmp_path, progress=False).actor)
    # built after training (the draws of its initial weights leave training's alone); the
    # last layer starts at zero, so the untrained policy is the constant gain `start`
    untrained = agent.policy(agent.build_actor())

    before, gain_before = _evaluate(cfg, flow, untrained)
    after, gain_after = _evaluate(cfg, flow, trained)
    assert gain_before == pytest.approx(start, abs=1e-5)
    assert before.shape == after.shape == (EPISODES,)
    diff = after - before
    mean, se = diff.mean().item(), diff.std().item() / math.sqrt(EPISODES)
    assert mean > 4 * se, (
        f"training changed the deterministic return by {mean:.6f} ± {se:.6f} (paired SE over {EPISODES} "
        f"episodes; untrained {before.mean():.5f}, trained {after.mean():.5f}): not more than 4 SE"
    )
    assert direction * (gain_after - gain_before) > 0, (
        f"the deterministic gain went from {gain_before:.5f} to {gain_after:.5f}: it must "
        f"{'fall' if direction < 0 else 'rise'}"
    )
