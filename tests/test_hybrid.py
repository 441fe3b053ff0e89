"""The hybrid switches to prescribed control when the actor's advantage is poor."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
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


#: The fallback rule by hand: window n = 3, threshold −0.5. Call k of each env sees the
#: advantage A_{k−1} of the step just taken (none at an episode's first call, time 0);
#: the fallback acts at call k iff the episode has n advantages and the mean of the
#: last n is below the threshold.
WINDOW, THRESHOLD = 3, -0.5
#: A margin far above the float64 rounding of the advantages and far below any error
#: in them (a γ left out shifts an advantage by (1 − γ)V ≈ 1e-2 here).
EPS = 1e-9
#: Per call: (time step of env 0, A of env 0, fallback of env 0, time step of env 1,
#: A of env 1, fallback of env 1). A is None at an episode's first call (its
#: previous_reward is then set to −100: were that step's advantage kept, the window
#: after the reset would be poor and known).
CALLS = [
    (0, None, False, 0, None, False),
    (1, -3.0, False, 1, -1.0, False),  # one advantage known: nothing falls back
    (2, -3.0, False, 2, -0.5, False),  # two: still nothing (a window of 2 would: means −3, −0.75)
    # full: mean(−3, −3, 2.5) = −1.17 < −0.5 (a window of 2: −0.25); env 1: −0.5 − ε
    (3, 2.5, True, 3, -3 * EPS, True),
    # env 0 off: mean(−3, 2.5, 0.5) = 0 (a window of 4: −0.75); env 1 off: −0.5 + ε
    (4, 0.5, False, 4, -1 + 6 * EPS, False),
    (5, -2.2, False, 0, None, False),  # mean(2.5, 0.5, −2.2) = 0.27; env 1 starts a new episode
    (6, -0.1, True, 1, -1.0, False),  # env 0 on again: mean(0.5, −2.2, −0.1) = −0.6 (a window of 4: 0.175)
    (7, 0.6, True, 2, -1.0, False),  # mean(−2.2, −0.1, 0.6) = −0.57 (a window of 2: 0.25)
    (8, 0.9, False, 3, -1.0, True),  # mean(−0.1, 0.6, 0.9) = 0.47; env 1's new window is full
    (0, None, False, 4, -1.0, True),  # env 0 starts a new episode
    (1, -4.0, False, 5, -1.0, True),
    (2, -4.0, False, 6, -1.0, True),
    (3, -4.0, True, 7, -1.0, True),
]


def _hand_value(time: np.ndarray, s2: np.ndarray, phi: float, config) -> np.ndarray:
    """V_φ(t, s) = −(B|s|² + C), τ = T − t (DESIGN.md, "The physicist"), in float64 numpy."""
    dtilde = config.D * (config.dim + 2) * (config.dim - 1)
    beta, kappa, nu, d = config.beta, config.kappa, config.nu, config.dim
    g, tau = 2 * phi - dtilde, config.horizon - time
    B = (beta + phi**2) * (1 - np.exp(-(nu + g) * tau)) / (nu + g)
    C = d * kappa * (beta + phi**2) * (1 - np.exp(-nu * tau)) / (nu * g) - d * kappa * B / g
    return -(B * s2 + C)


def test_hybrid_fallback_rule_by_hand():
    """A hand-made sequence of observations, times and previous rewards whose
    physicist advantages r_{k−1} + γV(s_k) − V(s_{k−1}) are the chosen values of
    CALLS: the fallback acts exactly where the rule by hand says."""
    config = SwimmerEnv("bk").config
    phi = 0.574
    physicist = PhysicistValue.from_config(config, phi=phi, dtype=torch.float64)
    actor, fallback = prescribed_control(config, 1.0), prescribed_control(config, 3.0)
    hybrid = HybridPolicy(actor, fallback, physicist, window=WINDOW, threshold=THRESHOLD)
    gamma = math.exp(-config.nu * config.delta)
    rng = np.random.default_rng(5)
    separations = rng.uniform(-0.8, 0.8, size=(len(CALLS), 2, 2))  # [call, env, d]
    values = _hand_value(
        np.array([[c[0], c[3]] for c in CALLS]) * config.delta, (separations**2).sum(-1), phi, config
    )  # [call, env]
    for k, call in enumerate(CALLS):
        steps, advantages, expected = call[0::3], call[1::3], call[2::3]
        # r_{k−1} = A_{k−1} − γ V(s_k) + V(s_{k−1}), so that the advantage is A_{k−1}
        reward = [
            -100.0 if a is None else a - gamma * values[k, e] + values[k - 1, e] for e, a in enumerate(advantages)
        ]
        td = TensorDict(
            {
                "observation": torch.tensor(separations[k]),
                "time": torch.tensor(steps, dtype=torch.float64).unsqueeze(-1) * config.delta,
                "previous_reward": torch.tensor(reward).unsqueeze(-1),
            },
            batch_size=[2],
        )
        out = hybrid(td)
        assert out["fallback"].squeeze(-1).tolist() == list(expected), f"call {k}: {call}"
        assert out["action"].squeeze(-1).tolist() == [3.0 if f else 1.0 for f in expected], f"call {k}"


def test_a_hybrid_started_mid_episode_does_not_count_the_unknown_step():
    """Called first at t > 0, the step before is unknown: its advantage r + γV(s) − V(?)
    is not counted, so a window of one knows nothing yet and keeps the actor."""
    config = SwimmerEnv("bk").config
    physicist = PhysicistValue.from_config(config, phi=0.574, dtype=torch.float64)
    hybrid = HybridPolicy(prescribed_control(config, 1.0), prescribed_control(config, 3.0), physicist, window=1)
    td = TensorDict(
        {
            "observation": torch.tensor([[0.5, 0.0]], dtype=torch.float64),
            "time": torch.tensor([[1.0]], dtype=torch.float64),
            "previous_reward": torch.zeros(1, 1, dtype=torch.float64),
        },
        batch_size=[1],
    )
    assert not hybrid(td)["fallback"].any()


def test_per_env_windows_and_thresholds_are_each_envs_own_hybrid():
    """One policy with a window and a threshold per env acts, env by env, as the scalar
    hybrid of that env's setting on the same inputs (a bad actor, so that both rules bite)."""
    env = TransformedEnv(SwimmerEnv("abc", num_envs=4, seed=2, horizon=2.0), PreviousReward())
    config = env.base_env.config
    physicist = PhysicistValue.from_config(config, phi=1.1, dtilde=0.45)
    bad, fallback = prescribed_control(config, 0.1), prescribed_control(config, 1.1)
    settings = [(2, 0.0), (5, 0.0), (2, -0.002), (7, 0.001)]
    hybrid = HybridPolicy(bad, fallback, physicist, window=[w for w, _ in settings], threshold=[t for _, t in settings])
    steps = env.rollout(config.n_steps, hybrid, break_when_any_done=False)
    assert steps["fallback"].any() and not steps["fallback"].all()
    for i, (window, threshold) in enumerate(settings):
        alone = HybridPolicy(bad, fallback, physicist, window=window, threshold=threshold)
        for k in range(config.n_steps):
            out = alone(steps[:, k].select("observation", "time", "previous_reward").clone())
            assert out["fallback"][i].item() == steps["fallback"][i, k].item(), (i, k)
            torch.testing.assert_close(out["advantage_mean"][i], steps["advantage_mean"][i, k], equal_nan=True)


def test_the_auto_threshold_statistics_by_hand():
    """μ_n and σ_n of pc_advantage_statistics are the mean and standard deviation, over the
    calls of every episode once n advantages are known, of the window means of
    A_k = r_k + γ V(s_{k+1}) − V(s_k) under prescribed control, computed here from a plain rollout."""
    from pirl.agents.hybrid import THRESHOLD_EPISODES, THRESHOLD_SEED, pc_advantage_statistics

    env = SwimmerEnv("bk", num_envs=THRESHOLD_EPISODES, seed=THRESHOLD_SEED, horizon=1.0)
    config, window, phi = env.config, 3, 0.574
    physicist = PhysicistValue.from_config(config, phi=phi, dtype=torch.float64)
    steps = env.rollout(config.n_steps, prescribed_control(config, phi), break_when_any_done=False)
    value = physicist(steps.select("observation", "time").clone())["state_value"].squeeze(-1).double()
    after = physicist(steps["next"].select("observation", "time").clone())["state_value"].squeeze(-1).double()
    advantage = steps["next", "reward"].squeeze(-1).double() + physicist.gamma * after - value  # [env, k]
    means = torch.stack([advantage[:, k - window : k].mean(-1) for k in range(window, config.n_steps)], -1)
    mu, sigma = pc_advantage_statistics(config, phi, physicist, window)
    assert mu == pytest.approx(means.mean().item(), rel=1e-9, abs=1e-15)
    assert sigma == pytest.approx(means.std().item(), rel=1e-9)


def test_an_auto_threshold_is_mu_minus_z_sigma():
    from pirl.agents import make_agent
    from pirl.agents.hybrid import pc_advantage_statistics
    from pirl.schema import compose_config, flow_from

    cfg = compose_config("evaluate", ["agent=hybrid", "agent.threshold=auto", "agent.z=1.5", "baseline.dtilde=null"])
    agent = make_agent(cfg, flow_from(cfg))
    physicist = agent.baseline.value(agent.gamma)
    mu, sigma = pc_advantage_statistics(agent.flow, agent.fallback_gain(), physicist, cfg.agent.window)
    assert agent.threshold(physicist) == mu - 1.5 * sigma and sigma > 0


def test_the_default_auto_threshold_makes_an_actor_as_good_as_pc_fall_back_in_alpha_of_episodes():
    """With agent.z null, prescribed control as its own actor (each fallback a false alarm)
    falls back in a share α of its episodes, within 2 binomial SE, on episodes other than the
    ones that set the threshold; μ_n − z σ_n at the Bonferroni z of α over an episode's
    windows, a normal-theory rule, falls back in far more (the window means' tails are heavy)."""
    from statistics import NormalDist

    from pirl.agents.hybrid import pc_advantage_statistics, pc_episode_quantile

    episodes = 1024
    env = TransformedEnv(SwimmerEnv("bk", num_envs=episodes, seed=5, horizon=1.0), PreviousReward())
    config, window, phi, alpha = env.base_env.config, 2, 0.574, 0.05
    physicist = PhysicistValue.from_config(config, phi=phi, dtype=torch.float64)
    mu, sigma = pc_advantage_statistics(config, phi, physicist, window)
    bonferroni = mu - NormalDist().inv_cdf(1 - alpha * window / config.n_steps) * sigma
    control = prescribed_control(config, phi)
    shares = []
    for threshold in (pc_episode_quantile(config, phi, physicist, window, alpha), bonferroni):
        policy = HybridPolicy(control, control, physicist, window=window, threshold=threshold)
        with torch.no_grad():
            steps = env.rollout(config.n_steps, policy, break_when_any_done=False)
        shares.append(steps["fallback"].any(-2).double().mean().item())
    se = math.sqrt(alpha * (1 - alpha) / episodes)
    assert abs(shares[0] - alpha) <= 2 * se and shares[1] > alpha + 4 * se, shares


def test_the_auto_threshold_statistics_follow_the_physicists_own_gain():
    """The same fallback gain valued by physicists of two gains (agent.phi apart from
    baseline.phi): two settings, two statistics, none served from the other's."""
    from pirl.agents.hybrid import pc_advantage_statistics

    config = SwimmerEnv("bk", horizon=1.0).config
    at = {phi: PhysicistValue.from_config(config, phi=phi, dtype=torch.float64) for phi in (0.574, 1.5)}
    first, second = (pc_advantage_statistics(config, 0.574, at[phi], 3) for phi in (0.574, 1.5))
    assert first != second
