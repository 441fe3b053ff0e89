"""``agent=ap_paper`` with many learners in one process (pirl.agents.ap_paper): each
learner's update is the single-learner one, and the per-learner outputs are what
``pirl.evaluate`` reproduces."""

import json
import math

import pytest
import torch
from hydra import compose, initialize_config_module
from tensordict import TensorDict
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from pirl import PhysicistValue, SwimmerEnv, flow_config
from pirl.agents import make_agent
from pirl.agents.ap_paper import APPaper, PaperUpdate
from pirl.evaluate import run as evaluate
from pirl.modules.actor import LearnerPool, StackedMLP, learner_actor
from pirl.modules.paper_actor import ClippedNormal, paper_actor
from pirl.train import run as train

FLOW = flow_config("bk_colored")
TINY = ["agent=ap_paper", "baseline.dtilde=null", "flow.horizon=1.0", "eval.episodes=16", "logger=none"]


def _compose(*overrides, config="train"):
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        return compose(config_name=config, overrides=[*TINY, *overrides])


class TheirPolicyNet(nn.Module):
    """The authors' ``PolicyNet`` as published: Linear(2, 32), ReLU, ``num_layers`` ×
    (Linear(32, 32), ReLU), Linear(32, 2), both outputs through 5·tanh(·/5)."""

    def __init__(self, num_layers: int = 3):
        super().__init__()
        self.first = nn.Linear(2, 32)
        self.hidden = nn.ModuleList(nn.Linear(32, 32) for _ in range(num_layers))
        self.last = nn.Linear(32, 2)

    def forward(self, x):
        x = torch.relu(self.first(x))
        for layer in self.hidden:
            x = torch.relu(layer(x))
        return 5 * torch.tanh(self.last(x) / 5)


def their_update(net, optim, states, actions, advantages, diagonal=False):
    """Their ``RL_phi_agent.train`` on the episode so far: ``log_prob`` of the [k, 1]
    actions under the batch of k Normals (a [k, k] broadcast), the mean over all entries."""
    outputs = net(states)
    dist = torch.distributions.Normal(outputs[:, 0], torch.exp(outputs[:, 1]))
    if diagonal:
        loss = torch.mean(-dist.log_prob(actions[:, 0]) * advantages[:, 0])
    else:
        loss = torch.mean(-dist.log_prob(actions) * advantages)
    optim.zero_grad()
    loss.backward()
    optim.step()


def _their_nets(seeds):
    nets = []
    for seed in seeds:
        torch.manual_seed(seed)
        nets.append(TheirPolicyNet().double())
    return nets


def _episode(steps: int, learners: int, seed: int = 1) -> TensorDict:
    """States and times of an episode so far of ``learners`` envs."""
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(steps, learners, 2, generator=g, dtype=torch.float64),
            "time": (torch.arange(steps, dtype=torch.float64) * 0.05).expand(learners, steps).T.unsqueeze(-1),
        },
        batch_size=[steps, learners],
    )


# ---------------------------------------------------------------- the actor
def test_paper_actor_starts_as_their_net_and_its_learners_act_as_singles():
    seeds = [3, 4, 5]
    stacked = paper_actor(FLOW, learners=3, seeds=seeds)
    mlp = stacked.module[0].module.mlp
    assert isinstance(mlp, StackedMLP)
    for i, net in enumerate(_their_nets(seeds)):  # the same initial weights, layer by layer
        theirs = [net.first, *net.hidden, net.last]
        ours = [layer for layer in mlp if hasattr(layer, "weight")]
        for layer, their_layer in zip(ours, theirs, strict=True):
            assert torch.equal(layer.weight[i].double(), their_layer.weight)
            assert torch.equal(layer.bias[i].double(), their_layer.bias)
    td = TensorDict({"observation": 3 * torch.randn(7, 3, 2)}, [7, 3])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = stacked(td.clone())
        net = _their_nets([4])[0].float()
        torch.testing.assert_close(out["loc"][:, 1, 0], net(td["observation"][:, 1])[:, 0], rtol=1e-5, atol=1e-6)
        assert out["action"].abs().le(5).all() and torch.equal(out["action"], out["loc"].clamp(-5, 5))
        single = learner_actor(stacked, 2, paper_actor(FLOW))
        torch.testing.assert_close(single(td[:, 2].clone())["loc"], out["loc"][:, 2], rtol=1e-5, atol=1e-6)
        pooled = LearnerPool(stacked)(td.reshape(21).clone())
        torch.testing.assert_close(pooled["loc"], out["loc"].reshape(21, 1), rtol=0, atol=0)
    # the Normal's sample, clipped to the bound: P(|x| > 5) = 0.2113 at σ = 4, 10,000 draws (SE 0.0041)
    action = ClippedNormal(torch.zeros(10_000), torch.full((10_000,), 4.0)).sample()
    assert action.abs().max() == 5 and abs((action.abs() == 5).double().mean() - 0.2113) < 4 * 0.0041
    with pytest.raises(ValueError, match="multiple of 3 envs"):
        LearnerPool(stacked)(td.reshape(21)[:20])
    with pytest.raises(ValueError, match=r"learner must be an integer in \[0, 2\]"):
        learner_actor(stacked, 3, paper_actor(FLOW))
    with pytest.raises(ValueError, match=r"flow\.action_mode must be 'gain'"):
        paper_actor(flow_config("bk_colored", action_mode="vector"))


# ---------------------------------------------------------------- the update
@pytest.mark.parametrize("cross_terms", [True, False])
def test_each_learner_update_is_their_update(cross_terms):
    """The stacked update (the running sums of the cross-term loss, one fused Adam over
    the learners) against their literal ``train`` (the [k, k] broadcast, one Adam per
    learner) on the same initial weights and episode, five successive steps, in float64:
    the weights agree to float64 rounding. A learner past its episode's end (alive False
    from step 3) is not updated from then on, but by its Adam's momentum."""
    seeds, steps = [0, 1, 2], 5
    g = torch.Generator().manual_seed(1)
    states = torch.randn(3, steps, 2, generator=g, dtype=torch.float64)
    samples = 4 * torch.randn(3, steps, generator=g, dtype=torch.float64)  # beyond ±5 too: the score is the sample's
    advantages = torch.randn(3, steps, generator=g, dtype=torch.float64)
    actor = paper_actor(FLOW, learners=3, seeds=seeds).double()
    mlp = actor.module[0].module.mlp
    update = PaperUpdate(mlp, 1e-2, cross_terms, steps, 2, "cpu", torch.float64)
    update.start_episode()
    nets = _their_nets(seeds)
    optims = [torch.optim.Adam(net.parameters(), lr=1e-2) for net in nets]
    frozen = None
    for k in range(steps):
        alive = torch.tensor([True, k < 3, True])
        update.record(k, states[:, k], samples[:, k], advantages[:, k], alive)
        update.step(k + 1, alive, episode=1)
        for i in (0, 2):
            their_update(
                nets[i],
                optims[i],
                states[i, : k + 1],
                samples[i, : k + 1, None],
                advantages[i, : k + 1, None],
                diagonal=not cross_terms,
            )
        if k == 2:
            frozen = [p[1].clone() for p in mlp.parameters()]
        if k >= 3:
            assert all(p.grad[1].abs().max() == 0 for p in mlp.parameters())
    for i in (0, 2):
        theirs = [nets[i].first, *nets[i].hidden, nets[i].last]
        ours = [layer for layer in mlp if hasattr(layer, "weight")]
        for layer, their_layer in zip(ours, theirs, strict=True):
            torch.testing.assert_close(layer.weight[i], their_layer.weight, rtol=1e-10, atol=1e-12)
            torch.testing.assert_close(layer.bias[i], their_layer.bias, rtol=1e-10, atol=1e-12)
    assert frozen is not None and any(not torch.equal(f, p[1]) for f, p in zip(frozen, mlp.parameters(), strict=True))


class _Recorder:
    """A stand-in for :class:`PaperUpdate` in ``APPaper._episode``: fixed gains, and each
    step's advantages and alive mask recorded (no update)."""

    def __init__(self, gains: torch.Tensor):
        self.gains, self.advantages, self.alive = gains, [], []

    def start_episode(self) -> None:
        pass

    def act(self, observation, generator):
        return self.gains.clone(), self.gains.clone()

    def record(self, k, observation, sample, advantage, alive) -> None:
        self.advantages.append(advantage.clone())
        self.alive.append(alive.clone())

    def step(self, k, alive, episode) -> None:
        pass


def test_a_cut_learner_bootstraps_at_the_cut_then_sits_out_its_episode():
    """Learner 0 pushes its pair apart (φ = −5) past max_separation; the others hold it.
    The cut is a truncation: the cut step's advantage is r + V_φ(s_cut) − V_φ(s), the
    physicist's value of the cut state (not r − V_φ(s)), by hand from a twin env of the
    same seed; from the next step learner 0 is masked out, its return the rewards until
    the cut."""
    flow = flow_config("bk", horizon=1.0, max_separation=1.0)
    gains = torch.tensor([-5.0, 1.0, 1.0])
    value = PhysicistValue.from_config(flow, [1.0, 1.0, 1.0])
    env, twin = SwimmerEnv(flow, num_envs=3, seed=2), SwimmerEnv(flow, num_envs=3, seed=2)
    recorder = _Recorder(gains)
    returns, _ = APPaper._episode(env, value, recorder, torch.Generator().manual_seed(0), episode=1)
    td = twin.reset()
    state, rewards = (td["observation"], td["time"]), []
    for k in range(flow.n_steps):  # noqa: B007 (k is the step that was cut)
        step = twin.advance(gains.unsqueeze(-1))
        rewards.append(step.reward[0, 0].item())
        if step.cut[0]:
            break
        state = (step.observation, step.time)
    assert step.cut[0] and not step.terminated.any() and 0 < k < flow.n_steps - 1
    before = value.module(*state)[0, 0]
    after = value.module(step.observation, step.time)[0, 0]
    assert abs(after) > 0.1 * abs(before)  # the bootstrap matters
    assert recorder.advantages[k][0].item() == pytest.approx((step.reward[0, 0] + after - before).item(), rel=1e-6)
    assert all(alive[0] for alive in recorder.alive[: k + 1]) and not any(a[0] for a in recorder.alive[k + 1 :])
    assert all(alive[1:].all() for alive in recorder.alive) and len(recorder.alive) == flow.n_steps
    assert returns[0] == pytest.approx(sum(rewards), rel=1e-6)


def test_the_actions_are_the_normal_sample_clipped():
    actor = paper_actor(FLOW, learners=4, seeds=[0, 1, 2, 3])
    mlp = actor.module[0].module.mlp
    update = PaperUpdate(mlp, 1e-5, True, 3, 2, "cpu", torch.float32)
    observation = 50 * torch.randn(4, 2)
    sample, gain = update.act(observation, torch.Generator().manual_seed(7))
    with torch.no_grad():
        out = actor.module[0](TensorDict({"observation": observation}, [4]))
    noise = torch.randn(4, 1, generator=torch.Generator().manual_seed(7))
    torch.testing.assert_close(sample, (out["loc"] + out["scale"] * noise).flatten(), rtol=1e-5, atol=1e-6)
    assert torch.equal(gain, sample.clamp(-5, 5))


def test_a_non_finite_loss_names_the_learner():
    actor = paper_actor(FLOW, learners=2, seeds=[0, 1])
    update = PaperUpdate(actor.module[0].module.mlp, 1e-5, True, 2, 2, "cpu", torch.float32)
    update.start_episode()
    alive = torch.tensor([True, True])
    update.record(0, torch.randn(2, 2), torch.tensor([0.5, 0.5]), torch.tensor([1.0, math.inf]), alive)
    before = [p.clone() for p in actor.parameters()]
    with pytest.raises(FloatingPointError, match=r"episode 4, step 1: the loss of learners \[1\] is not finite"):
        update.step(1, alive, episode=4)
    assert all(torch.equal(p, q) for p, q in zip(before, actor.parameters(), strict=True))  # Adam never saw it


# ---------------------------------------------------------------- config and physicist
def test_learner_gains_and_their_physicists(tmp_path):
    agent = make_agent(_compose("agent.learners=2", "agent.phis=[0.574,0.9,1.2]"), FLOW)
    assert agent.gains() == [0.574, 0.574, 0.9, 0.9, 1.2, 1.2]
    assert make_agent(_compose("baseline.phi=0.7"), FLOW).gains() == [0.7]
    value = agent.baseline.value(FLOW.gamma, phi=agent.gains())
    torch.testing.assert_close(value.phi, torch.tensor([0.574, 0.574, 0.9, 0.9, 1.2, 1.2]))
    td = _episode(5, 6).float()
    out = value(td.clone())["state_value"]
    for j, phi in enumerate(agent.gains()):
        alone = PhysicistValue.from_config(FLOW, phi)(td[:, j].clone())["state_value"]
        torch.testing.assert_close(out[:, j], alone, rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"phi\[2\] must be in \[0, inf\), got -0\.15"):
        PhysicistValue.from_config(FLOW, [0.574, 0.9, -0.15])
    with pytest.raises(ValueError, match=r"agent.phis\[1\] must be in \[0, 5\], got 6.0"):
        train(_compose("agent.phis=[0.574,6.0]"), tmp_path, progress=False)
    with pytest.raises(ValueError, match=r"agent.learners must be an integer in \[1, 100000\], got 0"):
        train(_compose("agent.learners=0"), tmp_path, progress=False)


# ---------------------------------------------------------------- a run
def test_many_learners_write_their_own_checkpoints_and_evaluations(tmp_path):
    overrides = ["agent.learners=2", "agent.phis=[0.574,0.9]", "train.episodes=2", "seed=5"]
    result = train(_compose(*overrides), tmp_path, progress=False)
    assert json.loads((tmp_path / "eval.json").read_text()) == result
    assert result["learners"] == 4 and result["phi"] == [0.574, 0.9] and result["episodes"] == 4 * 16
    assert result["return_paper"]["mean"] < 0 and result["train_seconds"] > 0
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert state["learners"] == 4 and state["phis"] == [0.574, 0.574, 0.9, 0.9] and state["iteration"] == 2
    assert len(state["curve"]["returns"]) == 2 and all(len(r) == 4 for r in state["curve"]["returns"])
    assert (tmp_path / "learning_curve.png").stat().st_size > 1000
    learners = [json.loads((tmp_path / "learners" / str(i) / "eval.json").read_text()) for i in range(4)]
    assert [(r["learner"], r["phi"], r["seed"], r["learner_seed"]) for r in learners] == [
        (0, 0.574, 0, 5),
        (1, 0.574, 1, 6),
        (2, 0.9, 0, 7),
        (3, 0.9, 1, 8),
    ]
    assert len({r["return_paper"]["mean"] for r in learners}) == 4  # own weights, own noise
    # learner 1 alone, as pirl.evaluate loads and evaluates it: the same numbers
    checkpoint = tmp_path / "learners" / "1" / "checkpoint.pt"
    cfg = _compose(f"agent.checkpoint={checkpoint}", "seed=6", "baseline.phi=0.574", config="evaluate")
    again = evaluate(cfg, tmp_path / "again", progress=False)
    for key in ("return_paper", "return_discounted", "episodes", "cut_episodes", "phi"):
        assert again[key] == learners[1][key], key
    assert again["seed"] == learners[1]["learner_seed"]
    # the job's checkpoint holds all four: pirl.evaluate asks for one of them
    cfg = _compose(f"agent.checkpoint={tmp_path / 'checkpoint.pt'}", config="evaluate")
    with pytest.raises(ValueError, match="holds 4 ap_paper learners"):
        evaluate(cfg, tmp_path / "job", progress=False)


def test_one_learner_is_the_single_learner_run(tmp_path):
    """learners=1: the run's checkpoint.pt still loads in pirl.evaluate (as its one
    learner's does) and its eval.json is that learner's (to float32 rounding: the
    pooled policy computes through the stacked actor); cuts at max_separation end episodes."""
    result = train(_compose("train.episodes=2", "flow.max_separation=0.7"), tmp_path, progress=False)
    alone = json.loads((tmp_path / "learners" / "0" / "eval.json").read_text())
    assert result["learners"] == 1 and result["phi"] == alone["phi"] == pytest.approx(0.574, abs=5e-4)
    assert result["episodes"] == alone["episodes"] == 16 and alone["cut_episodes"] > 0
    for metric in ("return_paper", "return_discounted"):
        assert result[metric] == pytest.approx(alone[metric], rel=1e-5)
    cfg = _compose(f"agent.checkpoint={tmp_path / 'checkpoint.pt'}", "flow.max_separation=0.7", config="evaluate")
    again = evaluate(cfg, tmp_path / "again", progress=False)
    assert again["return_paper"] == alone["return_paper"] and again["return_discounted"] == alone["return_discounted"]
