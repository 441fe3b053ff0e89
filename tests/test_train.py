"""Training end to end through Hydra's compose API, sweeps through the launchers."""

import json
import math
import re

import pytest
import torch
from hydra import compose, initialize_config_module
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from pirl.agents import make_agent
from pirl.agents.actor_critic import _total_loss, whole_episodes
from pirl.agents.baselines import PhysicistBaseline
from pirl.envs.swimmer import SwimmerEnv
from pirl.evaluate import run as evaluate
from pirl.io import save_checkpoint
from pirl.physics.flows import FLOWS, flow_config
from pirl.schema import flow_from
from pirl.train import run as train

TINY = [
    "train.episodes=4",
    "collector.num_envs=4",
    "collector.rollout_steps=20",
    "eval.episodes=8",
    "train.checkpoint_every=1",
    "flow.horizon=2.0",
]


def _compose(*overrides, config="train"):
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        return compose(config_name=config, overrides=[*TINY, *overrides])


VALID = [
    (flow, agent, baseline)
    for flow in FLOWS
    for agent, baselines in {
        "a2c": ("physicist", "critic", "none"),
        "ppo": ("physicist", "critic", "none"),
        "pc": ("physicist",),
        "optimal": ("physicist",),
        "hybrid": ("physicist",),
        "ap_paper": ("physicist",),
    }.items()
    for baseline in baselines
    if not (agent == "optimal" and flow != "bk")
]


#: The runs of the device subset: every agent once, on colored BK (white BK for the optimum).
ON_DEVICE = {("bk_colored", agent, "physicist") for agent in ("a2c", "ppo", "pc", "hybrid", "ap_paper")}
ON_DEVICE |= {("bk_colored", "a2c", "critic"), ("bk", "optimal", "physicist")}


@pytest.mark.parametrize(
    ("flow", "agent", "baseline"),
    [pytest.param(*run, marks=pytest.mark.device) if run in ON_DEVICE else run for run in VALID],
)
def test_every_valid_combination_trains_and_evaluates(tmp_path, flow, agent, baseline, device):
    fixed = ["baseline.dtilde=null"] if baseline == "physicist" else []  # no Lyapunov estimate per test
    cfg = _compose(f"flow={flow}", f"agent={agent}", f"baseline={baseline}", f"device={device}", *fixed)
    result = train(cfg, tmp_path, progress=False)
    assert result["episodes"] == 8 and result["flow"] == flow and result["agent"] == agent
    assert json.loads((tmp_path / "eval.json").read_text()) == result
    for metric in ("return_paper", "return_discounted"):
        assert result[metric]["mean"] < 0 and result[metric]["sem"] > 0
    if agent in ("a2c", "ppo", "hybrid", "ap_paper"):
        assert (tmp_path / "learning_curve.png").stat().st_size > 1000
        state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
        rng = "generator" if agent == "ap_paper" else "torch_rng"  # ap_paper draws its actions from its own
        assert {"actor", "optim", "iteration", rng} <= set(state)


def test_the_learning_curve_leaves_out_the_desynchronized_first_episodes():
    """A first episode truncated before T by ``collector.desynchronize`` has a partial
    return: the curve counts and averages the episodes that ran to T or were cut at
    max_separation (truncated too, short of T)."""
    flow = flow_config("bk_colored", horizon=1.0)
    truncated = torch.tensor([[True], [True], [True], [False]])
    cut = torch.tensor([[False], [False], [True], [False]])
    data = TensorDict(
        {
            "next": {
                "time": torch.tensor([[0.5], [1.0], [0.3], [0.7]]),
                "truncated": truncated,
                "terminated": torch.zeros_like(cut),
                "cut": cut,
                "done": truncated,
            }
        },
        batch_size=[4],
    )
    assert whole_episodes(data, flow).tolist() == [False, True, True, False]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            ["flow=abc", "agent=optimal"],
            "agent=optimal needs a flow whose optimal control is known, flow=bk; got flow='abc'",
        ),
        (["agent=pc", "baseline=critic"], "agent=pc learns nothing, so baseline=critic has nothing to train"),
        (["agent=optimal", "flow=bk", "baseline=none"], "agent=optimal learns nothing, so baseline=none"),
        (["agent=hybrid", "baseline=critic"], "agent=hybrid needs the physicist's advantage"),
        (["agent=ap_paper", "baseline=none"], "agent=ap_paper needs the physicist's advantage"),
        (["agent=ap_paper", "flow.action_mode=vector"], "agent=ap_paper acts with the scalar gain"),
        (["baseline.phi=-0.1"], r"baseline.phi must be in \[0, 5\], got -0.1"),
        (["agent=pc", "baseline.track=true"], r"baseline.track=true moves the physicist.s gain with a learned actor.s"),
        (["collector.num_envs=0"], r"collector.num_envs must be an integer in \[1, 1000000\], got 0"),
        (["optim.lr=-1"], r"optim.lr must be in \(0, 1\], got -1.0"),
        (["loss.lmbda=1.5"], r"loss.lmbda must be in \[0, 1\], got 1.5"),
        (["loss.gamma=0"], r"loss.gamma must be in \(0, 1\], got 0.0"),
        (["agent=ppo", "agent.clip_epsilon=0"], r"agent.clip_epsilon must be in \(0, 1\], got 0.0"),
        (["train.episodes=0"], r"train.episodes must be an integer in \[1, 10000000\], got 0"),
        (
            ["loss.normalize_advantage=true"],
            r"loss.normalize_advantage is not read by agent=a2c \(TorchRL's A2CLoss has no such option\), got True",
        ),
        (["agent=ap_paper", "loss.relative_advantage=true"], "loss.relative_advantage is not read by agent=ap_paper"),
        (["baseline=none", "loss.lmbda=0.8"], r"loss.lmbda is not read with baseline=none \(baseline=none learns"),
        (
            ["agent=ap_paper", "loss.lmbda=0.8"],
            r"loss.lmbda is not read by agent=ap_paper \(its loss and advantage are the authors' .*\), got 0.8",
        ),
        (["agent=ap_paper", "loss.gamma=null"], r"loss.gamma is not read by agent=ap_paper .*, got None"),
        (["agent=pc", "loss.gamma=0.9"], r"loss.gamma is not read by agent=pc \(it learns nothing\), got 0.9"),
    ],
)
def test_invalid_configurations_fail_at_start(tmp_path, overrides, message):
    with pytest.raises(ValueError, match=message):
        train(_compose(*overrides), tmp_path, progress=False)
    assert not (tmp_path / "checkpoint.pt").exists()


@pytest.mark.device
def test_a_checkpoint_is_evaluated_on_the_cpu_and_on_the_device(tmp_path, device):
    """A run trained on each of the CPU and ``device``, its checkpoint evaluated on each:
    the same actor, so the run's own evaluation return exactly on the device it trained
    on (the same evaluation seed), within 4 SE of the difference on the other (the
    devices draw other noise from one seed)."""
    devices = ["cpu"] if device.type == "cpu" else ["cpu", str(device)]
    run = ["agent=a2c", "seed=3", "baseline.dtilde=0.4", "eval.episodes=64"]
    for train_on in devices:
        trained = train(_compose(*run, f"device={train_on}"), tmp_path / train_on, progress=False)["return_paper"]
        checkpoint = f"agent.checkpoint={tmp_path / train_on / 'checkpoint.pt'}"
        for evaluate_on in devices:
            cfg = _compose(*run, checkpoint, f"device={evaluate_on}", config="evaluate")
            again = evaluate(cfg, tmp_path / f"{train_on}-{evaluate_on}", progress=False)["return_paper"]
            if evaluate_on == train_on:
                assert again == trained
            else:
                assert abs(again["mean"] - trained["mean"]) < 4 * math.hypot(again["sem"], trained["sem"])


#: ABC's D̃ = 2λ̄₁(1 + 2/d) from 50,000 paths at t = T = 10, and its standard error
#: (docs/physics-checks.md, README.md).
ABC_DTILDE, ABC_DTILDE_SE = 0.450, 0.002


def test_physicist_dtilde_auto_is_estimated_and_cached(tmp_path, monkeypatch):
    """The run estimates D̃ from ABC's finite-time Lyapunov exponent at its horizon (10,000
    paths at the run's seed), caches it in its directory with its standard error, and
    trains with the physicist of that D̃: within 4 combined SE of the published 0.450
    (10,000 paths against 50,000: independent paths), far from D(d+2)(d−1) = 1.0."""
    used = []
    dtilde = PhysicistBaseline.dtilde

    def recorded(self, *args, **kwargs):
        used.append(dtilde(self, *args, **kwargs))
        return used[-1]

    monkeypatch.setattr(PhysicistBaseline, "dtilde", recorded)
    overrides = ["flow=abc", "flow.horizon=10.0", "train.episodes=1", "eval.episodes=2", "eval.reference=false"]
    train(_compose(*overrides, "baseline.dtilde=auto", "baseline.phi=1.1"), tmp_path, progress=False)
    cached = list(tmp_path.glob("dtilde-*.json"))
    assert len(cached) == 1
    estimate = json.loads(cached[0].read_text())
    assert (estimate["key"]["seed"], estimate["samples"], estimate["time"]) == (0, 10_000, 10.0)
    se = math.hypot(estimate["dtilde_se"], ABC_DTILDE_SE)
    assert 0 < estimate["dtilde_se"] < 0.01
    assert abs(estimate["dtilde"] - ABC_DTILDE) < 4 * se, (estimate["dtilde"], se)
    assert used and all(d == pytest.approx(estimate["dtilde"], rel=1e-12) for d in used)


def _batch_and_loss(agent: str):
    """One collected batch [4 envs, 20 steps] and the agent's loss and optimiser."""
    cfg = _compose(f"agent={agent}", "baseline.dtilde=null")
    flow = flow_from(cfg)
    model = make_agent(cfg, flow)
    actor = model.build_actor()
    loss_module = model.build_loss(actor, model.baseline.value(model.gamma), model.gamma)
    env = SwimmerEnv(flow, num_envs=4, seed=0)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        data = env.rollout(20, actor, break_when_any_done=False)
    return model, data, loss_module, torch.optim.Adam(loss_module.parameters())


@pytest.mark.parametrize(
    ("agent", "key", "name"),
    [
        ("a2c", ("next", "reward"), "next/reward"),
        ("a2c", "observation", "observation"),
        ("ppo", "action_log_prob", "action_log_prob"),
    ],
)
def test_a_nan_in_the_batch_stops_training_naming_it(agent, key, name):
    model, data, loss_module, optim = _batch_and_loss(agent)
    before = [p.detach().clone() for p in loss_module.parameters()]
    data[key][1, 7] = float("nan")
    with pytest.raises(FloatingPointError, match=rf"^iteration 5: the batch's '{name}' is not finite"):
        model.optimise(loss_module, optim, data, iteration=5)
    assert all(torch.equal(a, b) for a, b in zip(before, loss_module.parameters(), strict=True))


def test_a_nan_loss_on_a_finite_batch_is_named():
    losses = TensorDict({"loss_objective": torch.tensor(float("nan")), "loss_entropy": torch.tensor(0.1)}, [])
    with pytest.raises(FloatingPointError, match=r"^iteration 3: loss_objective is nan on a finite batch"):
        _total_loss(losses, iteration=3)


def test_a_non_finite_gradient_stops_before_the_parameters_change():
    model, data, loss_module, optim = _batch_and_loss("a2c")
    name, param = next(iter(loss_module.named_parameters()))
    param.register_hook(lambda grad: grad * float("inf"))
    before = [p.detach().clone() for p in loss_module.parameters()]
    with pytest.raises(FloatingPointError, match=rf"^iteration 2: the gradient of {re.escape(name)} is not finite"):
        model.optimise(loss_module, optim, data, iteration=2)
    assert all(torch.equal(a, b) for a, b in zip(before, loss_module.parameters(), strict=True))


def test_the_action_log_prob_is_written_only_where_the_loss_reads_it(tmp_path):
    for agent, written in (("a2c", False), ("hybrid", False), ("ap_paper", False), ("ppo", True)):
        cfg = _compose(f"agent={agent}", "baseline.dtilde=null")
        flow = flow_from(cfg)
        td = make_agent(cfg, flow).build_actor()(SwimmerEnv(flow, num_envs=4, seed=0).reset())
        assert ("action_log_prob" in td) == written, agent
    # a PPO checkpoint is evaluated without it
    checkpoint = tmp_path / "checkpoint.pt"
    save_checkpoint(checkpoint, actor=make_agent(_compose("agent=ppo"), flow).build_actor().state_dict())
    ppo = make_agent(_compose("agent=ppo", "baseline.dtilde=null", f"agent.checkpoint={checkpoint}"), flow)
    assert "action_log_prob" not in ppo.policy()(SwimmerEnv(flow, num_envs=4, seed=0).reset())
    # and so is the PPO actor trained in the same run: a copy without it, acting the same
    trained = ppo.build_actor()
    with torch.no_grad():
        for p in trained.parameters():
            p.add_(0.1)  # away from the initial weights
    td = SwimmerEnv(flow, num_envs=4, seed=0).reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        evaluated, own = ppo.policy(trained)(td.clone()), trained(td.clone())
    assert "action_log_prob" not in evaluated and "action_log_prob" in own
    assert torch.equal(evaluated["action"], own["action"])
    # A2C recomputes the log-probability of the batch's actions: what is stored is not read
    _, data, loss_module, _ = _batch_and_loss("a2c")
    with torch.no_grad():
        loss_module.value_estimator(data)
        stored = data.clone().set("action_log_prob", torch.full_like(data["action"], float("nan")))
        assert torch.equal(loss_module(data)["loss_objective"], loss_module(stored)["loss_objective"])
