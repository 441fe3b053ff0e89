"""PhysicistValue inside TorchRL's estimators and losses, and the pirl.objectives presets."""

import copy
import math
import re
from pathlib import Path

import pytest
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.collectors import Collector
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import A2CLoss, ClipPPOLoss, ValueEstimators
from torchrl.objectives.value import GAE, TD0Estimator, TDLambdaEstimator

from pirl import PhysicistValue, SwimmerEnv, flow_config
from pirl.objectives import ActorPhysicistLoss, PhysicistPPOLoss

# A short horizon (20 steps) and a small max_separation so that a batch of 40 steps
# holds both truncations (bootstrapped) and terminations (not bootstrapped).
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
    assert data["next", "terminated"].any() and data["next", "truncated"].any()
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
