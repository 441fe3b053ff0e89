"""PhysicistValue inside TorchRL's estimators and losses, and the pirl.objectives presets."""

import copy
import math
import re
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.collectors import Collector
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import A2CLoss, ClipPPOLoss, ValueEstimators
from torchrl.objectives.value import GAE, TD0Estimator, TDLambdaEstimator

from pirl import PhysicistValue, SwimmerEnv, flow_config
from pirl.objectives import ActorPhysicistLoss, PhysicistPPOLoss

# A short horizon (20 steps) and a small max_separation so that a batch of 40 steps
# holds both truncations at T and cuts at max_separation (truncations too: both bootstrapped).
FLOW = flow_config("bk", horizon=1.0, max_separation=0.9)
NUM_ENVS, STEPS = 16, 40


def _actor(seed: int = 0) -> ProbabilisticActor:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(MLP(in_features=2, out_features=2, num_cells=[32, 32]), NormalParamExtractor())
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -5.0, "high": 5.0},
        return_log_prob=True,
    )


@pytest.fixture(scope="module")
def physicist():
    return PhysicistValue.from_config(FLOW)


@pytest.fixture(scope="module")
def batch():
    env = SwimmerEnv(FLOW, num_envs=NUM_ENVS, seed=1)
    collector = Collector(
        env,
        _actor(),
        frames_per_batch=NUM_ENVS * STEPS,
        total_frames=NUM_ENVS * STEPS,
        auto_register_policy_transforms=False,
    )
    data = next(iter(collector))
    collector.shutdown()
    assert data.shape == (NUM_ENVS, STEPS)
    cut, truncated = data["next", "cut"], data["next", "truncated"]
    assert cut.any() and (truncated & ~cut).any() and not data["next", "terminated"].any()
    return data


def _hand_td0(batch, physicist) -> torch.Tensor:
    """r + γ(1 − terminated)V(s') − V(s) with γ = e^{−νΔ}."""
    gamma = math.exp(-FLOW.nu * FLOW.delta)
    value = physicist(batch.select("observation", "time"))["state_value"]
    next_value = physicist(batch["next"].select("observation", "time"))["state_value"]
    alive = (~batch["next", "terminated"]).int()
    return batch["next", "reward"] + alive * gamma * next_value - value


@pytest.mark.device
def test_gae_lambda_zero_and_td0_equal_the_hand_computation_exactly(batch, physicist, device):
    """The physicist inside GAE and TD(0) on ``device`` against the hand computation on the
    CPU: equal exactly on the CPU, to float32 rounding on another device (its kernels may
    round apart)."""
    hand = _hand_td0(batch, physicist)
    assert physicist.gamma == math.exp(-FLOW.nu * FLOW.delta)
    value, data = copy.deepcopy(physicist).to(device), batch.to(device)
    gae = GAE(gamma=value.gamma, lmbda=0.0, value_network=value)(data.clone())["advantage"]
    td0 = TD0Estimator(gamma=value.gamma, value_network=value)(data.clone())["advantage"]
    for advantage in (gae, td0):
        assert advantage.device == device
        if device.type == "cpu":
            assert torch.equal(advantage, hand)
        else:
            torch.testing.assert_close(advantage.cpu(), hand)


@pytest.mark.parametrize("lmbda", [0.5, 0.95, 1.0])
def test_gae_and_td_lambda_agree_for_any_lambda(batch, physicist, lmbda):
    """GAE's value target A + V is the TD(λ) return."""
    gae = GAE(gamma=physicist.gamma, lmbda=lmbda, value_network=physicist)(batch.clone())
    tdl = TDLambdaEstimator(gamma=physicist.gamma, lmbda=lmbda, value_network=physicist)(batch.clone())
    assert torch.isfinite(gae["advantage"]).all()
    torch.testing.assert_close(gae["value_target"], tdl["value_target"], rtol=1e-5, atol=1e-7)


def _assert_actor_only_gradients(loss, actor, batch) -> None:
    for p in actor.parameters():
        p.grad = None
    out = loss(batch.clone())
    assert "loss_critic" not in out
    sum(value for key, value in out.items() if key.startswith("loss_")).backward()
    assert {id(p) for p in loss.parameters()} == {id(p) for p in actor.parameters()}
    for name, p in actor.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("functional", [True, False])
def test_torchrl_losses_take_the_physicist_as_critic(batch, physicist, functional):
    for build in (
        lambda actor: A2CLoss(actor, physicist, critic_coeff=None, functional=functional),
        lambda actor: ClipPPOLoss(actor, physicist, critic_coeff=0.0, functional=functional),
    ):
        actor = _actor()
        loss = build(actor)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=physicist.gamma)
        _assert_actor_only_gradients(loss, actor, batch)


@pytest.mark.parametrize("cls, base", [(ActorPhysicistLoss, A2CLoss), (PhysicistPPOLoss, ClipPPOLoss)])
def test_presets_are_torchrl_losses_with_td0_and_the_physicist_gamma(batch, physicist, cls, base):
    actor = _actor()
    loss = cls(actor, physicist)
    assert isinstance(loss, base)
    assert isinstance(loss.value_estimator, TD0Estimator)
    assert loss.value_estimator.gamma.item() == pytest.approx(physicist.gamma, rel=1e-7)
    td = batch.clone()
    loss.value_estimator(td)
    assert torch.equal(td["advantage"], _hand_td0(batch, physicist))
    _assert_actor_only_gradients(loss, actor, batch)
    # a later make_value_estimator keeps the physicist's discount, not TorchRL's 0.99
    loss.make_value_estimator(ValueEstimators.GAE)
    assert loss.value_estimator.gamma.item() == pytest.approx(physicist.gamma, rel=1e-7)


def test_actor_physicist_objective_is_the_td0_policy_gradient(batch, physicist):
    actor = _actor()
    loss = ActorPhysicistLoss(actor, physicist, entropy_bonus=False)
    out = loss(batch.clone())
    with torch.no_grad():
        log_prob = actor.get_dist(batch.clone()).log_prob(batch["action"]).unsqueeze(-1)
        expected = -(log_prob * _hand_td0(batch, physicist)).mean()
    torch.testing.assert_close(out["loss_objective"].detach(), expected)


@pytest.mark.parametrize("cls", [ActorPhysicistLoss, PhysicistPPOLoss])
def test_gae_by_argument(batch, physicist, cls):
    loss = cls(_actor(), physicist, value_estimator="gae", lmbda=0.9)
    assert isinstance(loss.value_estimator, GAE)
    assert loss.value_estimator.lmbda.item() == pytest.approx(0.9)
    expected = GAE(gamma=physicist.gamma, lmbda=0.9, value_network=physicist)(batch.clone())["advantage"]
    td = batch.clone()
    loss.value_estimator(td)
    torch.testing.assert_close(td["advantage"], expected)


def _cut_batch(terminated_at_cut: bool = False) -> TensorDict:
    """One env, three steps of FLOW (Δ = 0.05): from s_0 at t = 0; from s_1 at Δ to
    s_cut at 2Δ, |s_cut| = 1 > max_separation = 0.9 (the env's cut: truncated and done);
    then the next episode's first step from t = 0. Known rewards. With
    ``terminated_at_cut`` the cut step is marked terminated, as the env once marked it."""
    delta = FLOW.delta
    observation = torch.tensor([[[0.3, 0.1], [0.5, 0.2], [0.2, 0.0]]])
    next_observation = torch.tensor([[[0.5, 0.2], [0.8, 0.6], [0.25, 0.1]]])
    time = torch.tensor([[[0.0], [delta], [0.0]]])
    flag = torch.tensor([[[False], [True], [False]]])
    assert (next_observation.norm(dim=-1) > FLOW.max_separation).tolist() == flag.squeeze(-1).tolist()
    return TensorDict(
        {
            "observation": observation,
            "time": time,
            "next": {
                "observation": next_observation,
                "time": time + delta,
                "reward": torch.tensor([[[-0.1], [-0.2], [-0.05]]]),
                "truncated": flag,
                "cut": flag,
                "terminated": flag if terminated_at_cut else torch.zeros_like(flag),
                "done": flag,
            },
        },
        batch_size=[1, 3],
    )


@pytest.mark.parametrize("lmbda", [None, 0.0, 0.9])
def test_the_advantage_at_a_cut_bootstraps_on_the_physicist_value_of_the_cut_state(physicist, lmbda):
    """The cut at max_separation is a truncation: through the physicist loss's estimator
    (TD(0) by default; the GAE(λ) the physicist agents build otherwise) the cut step's
    advantage is r + γV(2Δ, s_cut) − V(Δ, s_1), by hand; marked terminated, it would be
    r − V(Δ, s_1), short of γV(s_cut), the value of losing the target. The steps around
    it: A_0 = δ_0 + γλ A_1 (the cut is in the same episode), A_2 = δ_2 (the next one)."""
    estimator = {} if lmbda is None else {"value_estimator": "gae", "lmbda": lmbda}
    loss = ActorPhysicistLoss(_actor(), physicist, **estimator)
    batch = _cut_batch()
    value = physicist(batch.select("observation", "time"))["state_value"][0, :, 0]
    next_value = physicist(batch["next"].select("observation", "time"))["state_value"][0, :, 0]
    reward, gamma = batch["next", "reward"][0, :, 0], physicist.gamma
    delta = reward + gamma * next_value - value  # every step bootstraps: none is terminal
    by_hand = torch.stack([delta[0] + gamma * (lmbda or 0.0) * delta[1], delta[1], delta[2]])
    assert abs(gamma * next_value[1]) > 0.1  # the bootstrap at the cut is not negligible

    advantage = loss.value_estimator(batch.clone())["advantage"][0, :, 0]
    torch.testing.assert_close(advantage, by_hand, rtol=1e-6, atol=1e-7)
    assert advantage[1] == pytest.approx(reward[1] + gamma * next_value[1] - value[1], rel=1e-6)

    terminal = loss.value_estimator(_cut_batch(terminated_at_cut=True))["advantage"][0, :, 0]
    assert terminal[1] == pytest.approx(reward[1] - value[1], rel=1e-6)
    torch.testing.assert_close(advantage[1] - terminal[1], gamma * next_value[1], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"critic_coeff": 1.0}, "critic_coeff"),
        ({"value_estimator": "td0", "lmbda": 0.5}, "lmbda"),
        ({"value_estimator": "vtrace"}, "value_estimator"),
        ({"value_estimator": "gae", "lmbda": 1.5}, "lmbda"),
    ],
)
def test_preset_arguments_are_checked(physicist, kwargs, match):
    for cls in (ActorPhysicistLoss, PhysicistPPOLoss):
        with pytest.raises(ValueError, match=match):
            cls(_actor(), physicist, **kwargs)


def test_preset_needs_a_physicist():
    with pytest.raises(ValueError, match="physicist"):
        ActorPhysicistLoss(_actor(), torch.nn.Identity())


def test_readme_example_runs():
    readme = Path(__file__).resolve().parents[1] / "README.md"
    section = readme.read_text().split("## Use the physicist in your own TorchRL code", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert blocks and len(blocks[0].strip().splitlines()) <= 40
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(readme), "exec"), namespace)
    assert isinstance(namespace["loss"], A2CLoss) and namespace["advantage"].shape == (*namespace["batch"].shape, 1)


def _gain_rollout(s0: float) -> TensorDict:
    """One 20-step episode of white BK without noise (κ = 0), float64, at the gain 0.5."""
    flow = flow_config("bk", horizon=1.0, kappa=0.0, s0=s0)
    env = SwimmerEnv(flow, num_envs=NUM_ENVS, seed=3, dtype=torch.float64)

    def policy(td):
        return td.set("action", torch.full((NUM_ENVS, 1), 0.5, dtype=torch.float64))

    return env.rollout(flow.n_steps, policy, break_when_any_done=False)


def test_the_relative_advantage_is_the_advantage_over_the_squared_separation_and_scale_free():
    """``loss.relative_advantage``: A/|s|². White BK without noise is linear in s, so an
    episode from c·s0 (the same draws) is c times the one from s0, its advantage c² times
    (V_φ = −B|s|² at κ = 0), and the relative advantage the same."""
    from types import SimpleNamespace

    from pirl.agents.actor_critic import estimate_advantage

    scale = 3.0
    physicist = PhysicistValue.from_config(flow_config("bk", kappa=0.0), dtype=torch.float64)
    loss = SimpleNamespace(value_estimator=TD0Estimator(gamma=physicist.gamma, value_network=physicist))
    separation = FLOW.separation_slice
    runs = {}
    for s0 in (FLOW.s0, scale * FLOW.s0):
        data = _gain_rollout(s0)
        plain, relative = data.clone(), data.clone()
        estimate_advantage(loss, plain, None, 0)
        estimate_advantage(loss, relative, separation, 0)
        s2 = data["observation"][..., separation].square().sum(-1, keepdim=True)
        torch.testing.assert_close(relative["advantage"], plain["advantage"] / s2, rtol=0, atol=0)
        runs[s0] = data, plain["advantage"], relative["advantage"]
    (small, a_small, r_small), (large, a_large, r_large) = runs.values()
    torch.testing.assert_close(large["observation"], scale * small["observation"])
    torch.testing.assert_close(a_large, scale**2 * a_small)
    torch.testing.assert_close(r_large, r_small)
    assert r_small.abs().max() > 0
