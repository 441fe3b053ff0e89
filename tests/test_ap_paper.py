"""``agent=ap_paper`` with many learners in one process (pirl.agents.ap_paper): each
learner's update is the single-learner one, and the per-learner outputs are what
``pirl.evaluate`` reproduces."""

import json

import pytest
import torch
from hydra import compose, initialize_config_module
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from pirl import PhysicistValue, flow_config
from pirl.agents import make_agent
from pirl.agents.ap_paper import _learner_means
from pirl.evaluate import run as evaluate
from pirl.modules.actor import LearnerPool, StackedMLP, gain_actor, learner_actor
from pirl.objectives import ActorPhysicistLoss
from pirl.train import run as train

FLOW = flow_config("bk_colored")
PAPER_ACTOR = dict(hidden=[32, 32, 32], activation="relu", observe_time=False, raw_inputs=True)
TINY = ["agent=ap_paper", "baseline.dtilde=null", "flow.horizon=1.0", "eval.episodes=16", "logger=none"]


def _compose(*overrides, config="train"):
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        return compose(config_name=config, overrides=[*TINY, *overrides])


def _episode(steps: int, learners: int, seed: int = 1) -> TensorDict:
    """An episode so far of ``learners`` envs: what the loss reads of each step."""
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(steps, learners, 2, generator=g, dtype=torch.float64),
            "time": (torch.arange(steps, dtype=torch.float64) * 0.05).expand(learners, steps).T.unsqueeze(-1),
            "action": 4.9 * (2 * torch.rand(steps, learners, 1, generator=g, dtype=torch.float64) - 1),
            "advantage": torch.randn(steps, learners, 1, generator=g, dtype=torch.float64),
        },
        batch_size=[steps, learners],
    )


# ---------------------------------------------------------------- the stacked actor
def test_stacked_actor_starts_as_successive_single_actors_and_acts_as_them():
    torch.manual_seed(3)
    singles = [gain_actor(FLOW, **PAPER_ACTOR) for _ in range(3)]
    after_singles = torch.rand(4)
    torch.manual_seed(3)
    stacked = gain_actor(FLOW, learners=3, **PAPER_ACTOR)
    assert torch.equal(torch.rand(4), after_singles)  # the same draws from torch's generator
    assert isinstance(stacked.module[0].module.mlp, StackedMLP)
    with torch.no_grad():  # leave the zero-initialised last layer: the outputs then vary by state
        for p in stacked.parameters():
            p.add_(0.1 * torch.randn_like(p))
    td = TensorDict({"observation": torch.randn(7, 3, 2), "time": torch.zeros(7, 3, 1)}, [7, 3])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = stacked(td.clone())
        for i, single in enumerate(singles):
            before = {k: v.clone() for k, v in single.state_dict().items()}
            learner_actor(stacked, i, single)
            assert before.keys() == single.state_dict().keys()
            first = "module.0.module.mlp.0.weight"
            assert not torch.equal(before[first], single.state_dict()[first])
            # batched matmul against one matmul per learner: equal to float32 rounding
            torch.testing.assert_close(single(td[:, i].clone())["loc"], out["loc"][:, i], rtol=1e-5, atol=1e-6)
        pooled = LearnerPool(stacked)(td.reshape(21).clone())
        torch.testing.assert_close(pooled["loc"], out["loc"].reshape(21, 1), rtol=0, atol=0)
    with pytest.raises(ValueError, match="multiple of 3 envs"):
        LearnerPool(stacked)(td.reshape(21)[:20])
    with pytest.raises(ValueError, match=r"learner must be an integer in \[0, 2\]"):
        learner_actor(stacked, 3, singles[0])


# ---------------------------------------------------------------- the update
@pytest.mark.parametrize("alive", [[True, True, True], [True, False, True]])
def test_each_learner_update_is_its_single_learner_update(alive):
    """Two successive stacked updates (one Adam over the stacked parameters) against
    the single-learner algorithm (TorchRL's A2CLoss, mean over the episode so far, one
    Adam per learner) on the same initial weights and episodes, in float64: gradients
    and weights agree to float64 rounding, not bit for bit (the batched matmul sums in
    another order than one learner's). A learner whose env terminated (alive False)
    gets a zero gradient."""
    torch.manual_seed(0)
    gains = [0.574, 0.9, 1.2]
    stacked = gain_actor(FLOW, learners=3, **PAPER_ACTOR).double()
    with torch.no_grad():  # away from the zero-initialised last layer
        for p in stacked.parameters():
            p.add_(0.3 * torch.randn_like(p))
    singles = [learner_actor(stacked, i, gain_actor(FLOW, **PAPER_ACTOR).double()) for i in range(3)]
    physicists = PhysicistValue.from_config(FLOW, gains, dtype=torch.float64)
    loss = make_agent(_compose(), FLOW).build_loss(stacked, physicists)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-2, fused=True)
    episodes = [_episode(4, 3, seed=1), _episode(6, 3, seed=2)]
    for data in episodes:
        optim.zero_grad()
        _learner_means(loss(data), torch.tensor(alive), data.shape[0]).backward()
        optim.step()
    grads = [p.grad for p in loss.parameters()]
    for i, (single, phi) in enumerate(zip(singles, gains, strict=True)):
        if not alive[i]:
            assert all((g[i] == 0).all() for g in grads)
            continue
        physicist = PhysicistValue.from_config(FLOW, phi, dtype=torch.float64)
        reference = ActorPhysicistLoss(single, physicist, functional=False)
        reference_optim = torch.optim.Adam(reference.parameters(), lr=1e-2)
        for data in episodes:
            reference_optim.zero_grad()
            reference(data[:, i])["loss_objective"].backward()
            reference_optim.step()
        for g, p in zip(grads, reference.parameters(), strict=True):
            torch.testing.assert_close(g[i], p.grad, rtol=1e-10, atol=1e-13)
        updated = stacked.module[0].module.mlp.learner_state_dict(i)
        for key, value in single.module[0].module.mlp.state_dict().items():
            torch.testing.assert_close(updated[key], value, rtol=1e-10, atol=1e-13)


def test_a_non_finite_loss_names_the_learner():
    losses = TensorDict({"loss_objective": torch.tensor([[1.0, float("nan")], [2.0, 3.0]])}, [])
    with pytest.raises(FloatingPointError, match=r"loss_objective of learners \[1\] is not finite"):
        _learner_means(losses, torch.tensor([True, True]), 2)
    # a masked learner's loss does not count, finite or not
    assert _learner_means(losses, torch.tensor([True, False]), 2).item() == pytest.approx(1.5)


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
    for key in ("return_paper", "return_discounted", "episodes", "terminated_episodes", "phi"):
        assert again[key] == learners[1][key], key
    assert again["seed"] == learners[1]["learner_seed"]
    # the job's checkpoint holds all four: pirl.evaluate asks for one of them
    cfg = _compose(f"agent.checkpoint={tmp_path / 'checkpoint.pt'}", config="evaluate")
    with pytest.raises(ValueError, match="holds 4 ap_paper learners"):
        evaluate(cfg, tmp_path / "job", progress=False)


def test_one_learner_is_the_single_learner_run(tmp_path):
    """learners=1: the run's checkpoint.pt still loads in pirl.evaluate (as its one
    learner's does) and its eval.json is that learner's (to float32 rounding: the
    pooled policy computes through the stacked actor); early terminations end episodes."""
    result = train(_compose("train.episodes=2", "flow.max_separation=0.7"), tmp_path, progress=False)
    alone = json.loads((tmp_path / "learners" / "0" / "eval.json").read_text())
    assert result["learners"] == 1 and result["phi"] == alone["phi"] == pytest.approx(0.574, abs=5e-4)
    assert result["episodes"] == alone["episodes"] == 16 and alone["terminated_episodes"] > 0
    for metric in ("return_paper", "return_discounted"):
        assert result[metric] == pytest.approx(alone[metric], rel=1e-5)
    cfg = _compose(f"agent.checkpoint={tmp_path / 'checkpoint.pt'}", "flow.max_separation=0.7", config="evaluate")
    again = evaluate(cfg, tmp_path / "again", progress=False)
    assert again["return_paper"] == alone["return_paper"] and again["return_discounted"] == alone["return_discounted"]
