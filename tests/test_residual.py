"""The physicist with a learned residual (PhysicistResidualValue, baseline=physicist_residual):
the physicist to the bit before training, a TorchRL critic whose residual alone learns,
its config refused before compute, resume-exact, and a population of its singles."""

import copy

import pytest
import test_objectives
import torch
from test_objectives import FLOW, _actor
from torchrl.objectives import A2CLoss, ClipPPOLoss, ValueEstimators
from torchrl.objectives.value import GAE, TD0Estimator

import pirl.agents.actor_critic
from pirl import PhysicistResidualValue, PhysicistValue, SwimmerEnv, flow_config
from pirl.agents.population import member, populations, train_population
from pirl.io import load_checkpoint
from pirl.objectives import ResidualA2CLoss, ResidualPPOLoss
from pirl.schema import compose_config
from pirl.train import run as train

#: test_objectives' fixture: a collected bk batch with terminations (cuts) and truncations
batch = test_objectives.batch


@pytest.mark.parametrize("flow", ["bk", "abc"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_an_untrained_residual_is_the_physicist_to_the_bit(flow, dtype):
    """f_θ ≡ 0 at initialisation: V = V_φ bit for bit, at random states, s = 0 and t = T."""
    value = PhysicistResidualValue.from_config(flow, phi=1.1, dtilde=1.0, dtype=dtype)
    physicist = PhysicistValue.from_config(flow, phi=1.1, dtilde=1.0, dtype=dtype)
    td = SwimmerEnv(flow, num_envs=64, seed=3, dtype=dtype).reset()
    td["observation"][:4] = 0.0
    td["time"][4:8] = flow_config(flow).horizon
    td["time"][8:] = torch.rand(56, 1, dtype=dtype) * flow_config(flow).horizon
    assert value.residual.module.mlp[0].weight.abs().sum() > 0  # only the last layer is zeroed
    expected = physicist(td.clone())["state_value"]
    assert torch.equal(value(td.clone())["state_value"], expected) and expected.dtype == dtype
    assert torch.isfinite(expected).all()
    assert value.physicist.phi == physicist.phi and value.physicist.dtilde == physicist.dtilde
    assert value.gamma == physicist.gamma


def test_from_env_checks_the_env_as_the_physicist_does():
    from torchrl.envs import ObservationNorm, TransformedEnv

    env = SwimmerEnv(FLOW, num_envs=4)
    value = PhysicistResidualValue.from_env(env, phi=0.9)
    assert value.physicist.phi == pytest.approx(0.9) and value(env.reset())["state_value"].shape == (4, 1)
    normed = TransformedEnv(env, ObservationNorm(loc=0.0, scale=2.0, in_keys=["observation"]))
    with pytest.raises(ValueError, match="rewrites 'observation' in place"):
        PhysicistResidualValue.from_env(normed)


def test_the_estimators_see_the_physicist_until_the_residual_moves(batch):
    value = PhysicistResidualValue.from_config(FLOW)
    physicist = PhysicistValue.from_config(FLOW)
    for estimator in (
        lambda v: GAE(gamma=v.gamma, lmbda=0.95, value_network=v),
        lambda v: TD0Estimator(gamma=v.gamma, value_network=v),
    ):
        ours, theirs = (estimator(v)(batch.clone()) for v in (value, physicist))
        for key in ("advantage", "value_target"):
            assert torch.equal(ours[key], theirs[key]), key
    with torch.no_grad():
        value.residual.module.mlp[-2].bias.fill_(1.0)  # f = σ: the residual's scale
    moved = TD0Estimator(gamma=value.gamma, value_network=value)(batch.clone())["advantage"]
    fixed = TD0Estimator(gamma=value.gamma, value_network=physicist)(batch.clone())["advantage"]
    # A = r + γ(1 − term)(V' + σ) − (V + σ): the constant shifts it by σ(γ(1 − term) − 1)
    alive = (~batch["next", "terminated"]).to(moved.dtype)
    assert value.residual.module.mlp[-1].scale == 0.01
    torch.testing.assert_close(moved - fixed, 0.01 * (value.gamma * alive - 1))


@pytest.mark.parametrize(
    "build",
    [
        lambda actor, value: A2CLoss(actor, value, critic_coeff=1.0),
        lambda actor, value: ClipPPOLoss(actor, value, critic_coeff=1.0),
        lambda actor, value: ResidualA2CLoss(actor, value),
        lambda actor, value: ResidualPPOLoss(actor, value, critic_coeff=0.5, functional=False),
    ],
    ids=["A2CLoss", "ClipPPOLoss", "ResidualA2CLoss", "ResidualPPOLoss"],
)
def test_the_losses_train_the_residual_and_never_the_physicist(batch, build):
    """The critic term's gradient reaches every residual weight after one step (the last
    layer's at once), none of the physicist's buffers; Adam on it lowers the critic loss."""
    torch.manual_seed(0)
    actor, value = _actor(), PhysicistResidualValue.from_config(FLOW)
    loss = build(actor, value)
    if not isinstance(loss, (ResidualA2CLoss, ResidualPPOLoss)):
        loss.make_value_estimator(ValueEstimators.TD0, gamma=value.gamma)
    buffers = {name: b.clone() for name, b in value.named_buffers()}
    optim = torch.optim.Adam(value.parameters(), lr=1e-2)
    critic = []
    for _ in range(20):
        td = batch.clone()
        loss.value_estimator(td)
        out = loss(td)
        critic.append(out["loss_critic"].item())
        optim.zero_grad()
        out["loss_critic"].backward()
        if len(critic) == 1:
            last = value.residual.module.mlp[-2]
            assert last.weight.grad.abs().sum() > 0 and last.bias.grad.abs() > 0
        optim.step()
    for name, p in value.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    for name, b in value.named_buffers():
        assert not b.requires_grad and b.grad is None and torch.equal(b, buffers[name]), name
    assert critic[-1] < critic[0]


def test_the_presets_are_torchrl_losses_at_the_physicist_gamma_with_td0():
    value = PhysicistResidualValue.from_config(FLOW)
    loss = ResidualPPOLoss(_actor(), value)
    assert isinstance(loss, ClipPPOLoss) and isinstance(loss.value_estimator, TD0Estimator)
    assert loss.value_estimator.gamma.item() == pytest.approx(value.gamma, rel=1e-7)
    assert loss.critic_coeff.item() == 1.0
    with pytest.raises(ValueError, match="critic must be a pirl PhysicistResidualValue, got PhysicistValue"):
        ResidualA2CLoss(_actor(), PhysicistValue.from_config(FLOW))
    with pytest.raises(ValueError, match=r"critic_coeff must be in \(0"):
        ResidualA2CLoss(_actor(), value, critic_coeff=0.0)


TINY = ["collector.num_envs=4", "train.episodes=6", "flow.horizon=1.0", "eval.episodes=12", "eval.num_envs=6"]
TINY += ["logger=none", "baseline=physicist_residual", "baseline.dtilde=null", "eval.reference=false"]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("baseline.hidden=[0]", "baseline.hidden must be a non-empty list of integers in [1, 4096], got [0]"),
        ("baseline.coeff=0.0", "baseline.coeff must be in (0"),
        ("baseline.activation=sigmoid", "baseline.activation must be one of ['tanh', 'relu', 'elu'], got 'sigmoid'"),
        ("baseline.track=true", "baseline.track must be false with baseline.name=physicist_residual"),
        ("agent=hybrid", "agent=hybrid needs the physicist's advantage: use baseline=physicist"),
    ],
)
def test_a_bad_config_is_named_before_any_compute(tmp_path, monkeypatch, override, message):
    def compute(*args, **kwargs):
        raise AssertionError("compute started")

    monkeypatch.setattr(pirl.agents.actor_critic, "SwimmerEnv", compute)
    with pytest.raises(ValueError) as err:
        train(compose_config("train", [*TINY, override]), tmp_path / "run", progress=False)
    assert message in str(err.value)


def test_a_crashed_run_resumes_bit_identical(tmp_path, monkeypatch):
    """A run dies right after its 2nd of 3 checkpoints; train.resume=true ends it as the
    uninterrupted run: the same actor, residual, Adam moments, curve and evaluation."""
    cfg = compose_config("train", [*TINY, "train.checkpoint_every=1", "loss.lmbda=0.0"])
    full = train(copy.deepcopy(cfg), tmp_path / "full", progress=False)
    saves, save = [], pirl.agents.actor_critic.save_checkpoint

    def crash_after_two(path, *args, **kwargs):
        save(path, *args, **kwargs)
        saves.append(path)
        if len(saves) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(pirl.agents.actor_critic, "save_checkpoint", crash_after_two)
    with pytest.raises(KeyboardInterrupt):
        train(copy.deepcopy(cfg), tmp_path / "run", progress=False)
    monkeypatch.setattr(pirl.agents.actor_critic, "save_checkpoint", save)
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["iteration"] == 2
    cfg.train.resume = True
    resumed = train(cfg, tmp_path / "run", progress=False)
    states = [load_checkpoint(tmp_path / d / "checkpoint.pt") for d in ("full", "run")]
    residual = [k for k in states[0]["loss"] if "residual" in k]
    assert residual and states[0]["iteration"] == states[1]["iteration"] == 3
    for part in ("actor", "loss"):
        for key, tensor in states[0][part].items():
            assert torch.equal(tensor, states[1][part][key]), key
    assert not torch.equal(states[0]["loss"][residual[-1]], torch.zeros_like(states[0]["loss"][residual[-1]]))
    assert (tmp_path / "full" / "curve.csv").read_text() == (tmp_path / "run" / "curve.csv").read_text()
    for result in (full, resumed):
        result.pop("train_seconds")
    assert full == resumed


@pytest.mark.parametrize("agent", ["a2c", "ppo"])
def test_a_population_of_two_is_its_two_separate_runs(tmp_path, agent):
    """In float64, each member's actor and residual after 3 updates equal its separate
    run's to 1e-10 (the stacked matmuls round in another order), at its own seed and φ."""
    over = [*TINY, f"agent={agent}", "dtype=float64"]
    configs = [compose_config("train", [*over, f"seed={i}", f"baseline.phi={phi}"]) for i, phi in enumerate((0.6, 1.1))]
    alone = []
    for i, cfg in enumerate(configs):
        result = train(cfg, tmp_path / f"alone{i}", progress=False)
        alone.append((result, load_checkpoint(tmp_path / f"alone{i}" / "checkpoint.pt")))
    members = [member(cfg, tmp_path / f"member{i}", training=True) for i, cfg in enumerate(configs)]
    assert populations(members, training=True) == [[0, 1]]
    results = train_population(members, progress=False)
    stacked = load_checkpoint(tmp_path / "member0" / "population.pt")["value"]
    for i, (own, state) in enumerate(alone):
        actor = load_checkpoint(tmp_path / f"member{i}" / "checkpoint.pt")["actor"]
        for name, value in state["actor"].items():
            torch.testing.assert_close(actor[name], value, rtol=1e-10, atol=1e-12)
        weights = {
            k.split("residual.module.mlp.")[1]: v for k, v in state["loss"].items() if "residual.module.mlp." in k
        }
        member_weights = {k.split("stacked.")[1]: v[i] for k, v in stacked.items() if "stacked." in k}
        assert weights.keys() == member_weights.keys() and weights["4.bias"].abs() > 0
        for name, value in weights.items():
            torch.testing.assert_close(member_weights[name], value, rtol=1e-10, atol=1e-12)
        assert results[i]["return_paper"]["mean"] == pytest.approx(own["return_paper"]["mean"], rel=1e-9)


def test_a_stacked_value_holds_one_gain_per_member():
    from pirl.modules.residual import residual_mlp

    physicist = PhysicistValue.from_config(FLOW, [0.6, 1.1], [0.4, 0.4])
    with pytest.raises(
        ValueError, match=r"with members=2 its phi must hold one gain per member, of shape \[2, 1\], got \[2\]"
    ):
        PhysicistResidualValue(physicist, residual_mlp(FLOW), members=2)
    with pytest.raises(ValueError, match="residual must read the physicist's in_keys"):
        PhysicistResidualValue(PhysicistValue.from_config(FLOW, in_keys=["obs", "time"]), residual_mlp(FLOW))
