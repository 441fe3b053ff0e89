"""``python -m pirl.swarm``: the swarm's PC, optimum and multi-agent PPO through the entry,
its bad inputs, and λ = 0 against the single swimmer (short horizons: seconds each)."""

import json
import math

import pytest
import torch

import pirl.swarm
import pirl.train
from pirl.curve import read_curve
from pirl.schema import compose_config
from tests.sweeps import hydra_main, multirun

#: A short episode (T = 1, 20 steps) keeps each run to seconds.
SHORT = ("flow.horizon=1.0", "eval.episodes=64", "eval.num_envs=64", "logger=none")


def swarm_run(monkeypatch, tmp_path, *overrides: str) -> dict:
    assert hydra_main(monkeypatch, "swarm", f"hydra.run.dir={tmp_path}", *SHORT, *overrides) == 0
    return json.loads((tmp_path / "eval.json").read_text())


def test_pc_and_optimal(monkeypatch, tmp_path, capsys):
    """PC at the stationary gains and the optimum; on white BK the optimum beats PC on the
    discounted return (regret > 0 by more than 3 SE, paired episodes)."""
    pc = swarm_run(monkeypatch, tmp_path / "pc", "swarm.cohesion=0.1")
    assert pc["agent"] == "pc" and pc["swimmers"] == 4 and pc["cohesion"] == 0.1
    assert pc["phi"][0] < pc["phi"][1]  # φ*(β) < φ*(β + λ)
    assert pc["episodes"] == 64 and pc["return_paper_completed"] is None
    assert pc["regret"]["mean"] > 3 * pc["regret"]["sem"] > 0
    assert pc["optimum"]["return_discounted"]["mean"] > pc["return_discounted"]["mean"]
    optimal = swarm_run(monkeypatch, tmp_path / "optimal", "swarm.cohesion=0.1", "marl=optimal")
    assert optimal["phi"] is None and "regret" not in optimal
    # the optimum on the same evaluation episodes as PC's reference one
    assert optimal["return_discounted"] == pc["optimum"]["return_discounted"]
    assert "bk optimal M=4 lambda=0.1 seed=0" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("value", "centralised", "track"),
    [("physicist", "false", "false"), ("critic", "true", "false"), ("physicist", "false", "true")],
)
def test_ppo(monkeypatch, tmp_path, value, centralised, track):
    """A few episodes of PPO with the physicist (IPPO layout), a MAPPO critic and the tracking
    physicist write eval.json (the tracked gains as ``final_phi``) and curve.csv."""
    result = swarm_run(
        monkeypatch,
        tmp_path,
        "marl=ppo",
        f"marl.value={value}",
        f"marl.centralised={centralised}",
        "swarm.swimmers=3",
        "collector.num_envs=8",
        "collector.rollout_steps=10",
        "collector.desynchronize=false",
        "train.episodes=16",
        "marl.minibatches=2",
        f"marl.track={track}",
    )
    assert result["agent"] == "ppo" and result["baseline"] == value
    assert ("final_phi" in result) == (track == "true")
    if track == "true":
        assert len(result["final_phi"]) == 2 and result["final_phi"] != result["phi"]
    assert math.isfinite(result["return_paper"]["mean"]) and "regret" in result and result["train_seconds"] > 0
    curve = read_curve(tmp_path)
    # 16 episodes of 20 steps in batches of 8 envs × 10 steps; every episode whole
    assert curve.iteration == [1, 2, 3, 4] and curve.episodes == [0, 8, 8, 16]
    assert all(math.isfinite(curve.mean_return[i]) for i in (1, 3))


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["swarm.swimmers=0"], "swarm.swimmers"),
        (["marl=ppo", "marl.value=oracle"], "marl.value"),
        (["marl=ppo", "marl.centralised=true"], "marl.centralised=true"),
        (["marl.gains=[0.5]"], "marl.gains"),
        (["marl=optimal", "flow=abc"], "marl=optimal"),
        (["loss.lmbda=0.5"], "loss.lmbda"),
        (["marl=ppo", "train.resume=true"], "train.resume"),
        (["marl=ppo", "marl.value=critic", "marl.track=true"], "marl.track=true moves the physicist's gains"),
        (["marl=ppo", "marl.track=true", "flow.action_mode=vector"], "marl.track=true follows the actor's gains"),
    ],
)
def test_bad_config(monkeypatch, tmp_path, capsys, overrides, message):
    """A bad value is one line naming its key, before any compute (no eval.json)."""
    assert hydra_main(monkeypatch, "swarm", f"hydra.run.dir={tmp_path}", *overrides) == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "eval.json").exists()


def test_no_cohesion_is_the_single_swimmer(tmp_path):
    """λ = 0: each swimmer is the single-swimmer problem, so the swarm's per-swimmer PC
    return equals a single swimmer's PC run's within 2 SE (independent noise; bk, M = 4)."""
    common = ["flow=bk", "flow.horizon=2.0", "eval.episodes=1000", "logger=none"]
    swarm = pirl.swarm.run(
        compose_config("swarm", [*common, "swarm.swimmers=4", "swarm.cohesion=0.0"]), tmp_path / "s", False
    )
    single = pirl.train.run(
        compose_config("train", [*common, "agent=pc", "eval.reference=false"]), tmp_path / "p", False
    )
    assert swarm["phi"] == [single["phi"], single["phi"]]
    for key in ("return_paper", "return_discounted"):
        a, b = swarm[key], single[key]
        assert abs(a["mean"] - b["mean"]) <= 2 * math.hypot(a["sem"], b["sem"]), (key, a, b)


#: A few episodes of PPO on a small swarm (4 iterations of 8 swarms × 10 steps).
TINY_PPO = (
    "marl=ppo",
    "swarm.swimmers=2",
    "collector.num_envs=8",
    "collector.rollout_steps=10",
    "train.episodes=16",
    "marl.minibatches=2",
)


def test_multirun_with_the_population_launcher(monkeypatch, tmp_path):
    """The population launcher runs a pirl.swarm job that shares its population with no
    other alone, as Hydra's basic launcher would, and the learners that differ only in
    their seed as one population."""
    jobs = [["swarm.swimmers=1", "seed=0"], *([*TINY_PPO, f"seed={seed}"] for seed in (1, 2))]
    assert multirun(monkeypatch, "swarm", tmp_path, jobs, *SHORT, "eval.episodes=8") == 0
    results = [json.loads((tmp_path / str(i) / "eval.json").read_text()) for i in range(3)]
    assert [(r["swimmers"], r["seed"], r["episodes"], r.get("population")) for r in results] == [
        (1, 0, 8, None),
        (2, 1, 8, 2),
        (2, 2, 8, 2),
    ]
    assert all((tmp_path / str(i) / name).is_file() for i in (1, 2) for name in ("curve.csv", "learning_curve.png"))


def _alone_and_as_one_population(configs, tmp_path) -> tuple[list[dict], list[dict]]:
    """The ``eval.json`` of each of ``configs`` run on its own (under ``alone<i>``), and of
    the same runs as one swarm population (``member<i>``), after checking they form one."""
    from pirl.agents.population import populations
    from pirl.agents.swarm_population import swarm_member, swarm_population_key, train_swarm_population

    alone = [pirl.swarm.run(cfg, tmp_path / f"alone{i}", False) for i, cfg in enumerate(configs)]
    members = [swarm_member(cfg, tmp_path / f"member{i}") for i, cfg in enumerate(configs)]
    assert populations(members, True, swarm_population_key) == [[0, 1]]
    return alone, train_swarm_population(members, progress=False)


@pytest.mark.parametrize(("flow", "marl"), [("bk", "pc"), ("bk", "optimal"), ("abc", "pc")])
def test_a_population_of_fixed_controls_is_its_separate_runs_bit_for_bit(tmp_path, flow, marl):
    """PC at two seeds and two pairs of gains (or the optimum at two seeds) evaluated as one
    population: each member's eval.json is its separate run's, but for ``population``."""
    over = [f"flow={flow}", *SHORT, "eval.episodes=24", "eval.num_envs=16", "swarm.swimmers=3", f"marl={marl}"]
    gains = [[], ["marl.gains=[0.5,0.9]"]] if marl == "pc" else [[], []]
    configs = [compose_config("swarm", [*over, f"seed={i}", *g]) for i, g in enumerate(gains)]
    alone, together = _alone_and_as_one_population(configs, tmp_path)
    for own, result in zip(alone, together, strict=True):
        assert result.pop("population") == 2
        assert result == own
    assert alone[0]["return_paper"] != alone[1]["return_paper"]
    assert ("regret" in alone[0]) == (flow == "bk" and marl == "pc")


@pytest.mark.parametrize(
    "overrides",
    [["marl.track=true"], ["marl.value=critic", "marl.centralised=true", "loss.entropy_coeff=0.01"]],
)
def test_a_swarm_population_of_two_is_its_two_separate_runs(tmp_path, overrides):
    """In float64, each member of a population of two (other seeds and learning rates; the
    tracking physicist, or a MAPPO critic with an entropy bonus) has its separate run's
    learning curve, tracked gains and evaluation to 1e-9 (the stacked matmuls round in
    another order)."""
    over = [*SHORT, "eval.episodes=16", *TINY_PPO, "swarm.cohesion=0.1", "dtype=float64", *overrides]
    configs = [compose_config("swarm", [*over, "seed=0"]), compose_config("swarm", [*over, "seed=1", "optim.lr=0.01"])]
    alone, together = _alone_and_as_one_population(configs, tmp_path)
    for i, (own, result) in enumerate(zip(alone, together, strict=True)):
        assert result["population"] == 2 and "population" not in own
        assert result["return_paper"]["mean"] == pytest.approx(own["return_paper"]["mean"], rel=1e-9)
        assert result.get("final_phi", []) == pytest.approx(own.get("final_phi", []), rel=1e-9)
        curves = [read_curve(tmp_path / f"{name}{i}") for name in ("alone", "member")]
        assert curves[0].episodes == curves[1].episodes and curves[0].episodes[-1] > 0
        assert curves[1].mean_return == pytest.approx(curves[0].mean_return, rel=1e-9, nan_ok=True)
    assert alone[0]["return_paper"] != alone[1]["return_paper"]


def test_a_tracking_physicist_takes_the_actors_mean_gains_and_keeps_its_value_bounded():
    """marl.track: after an update the physicist's (φ_∥, φ_⊥) are the batch's mean
    deterministic gains of the actor (here the actor's initial ones, its last layer zero),
    each kept at least (D̃ − ν)/2 + 0.05 (white BK d = 2: D̃ = 0.4; ν = 0 at γ = 1: 0.25)."""
    from pirl.agents.swarm_ppo import track
    from pirl.envs.swarm import SwarmEnv
    from pirl.modules.swarm import SwarmPhysicistValue

    env = SwarmEnv("bk", swimmers=3, cohesion=0.1, num_envs=4, seed=0, horizon=1.0)
    for gains, nu, expected in (([0.3, 0.9], 0.99, [0.3, 0.9]), ([0.1, 0.4], 0.0, [0.25, 0.4])):
        over = ["marl=ppo", "swarm.swimmers=3", "swarm.cohesion=0.1", "marl.track=true", f"marl.gains={gains}"]
        over += ["collector.rollout_steps=10"]
        cfg = compose_config("swarm", ["flow=bk", "flow.horizon=1.0", *over])
        flow, swarm = pirl.swarm.validate_swarm_run(cfg)
        agent = pirl.swarm.check_swarm_run(cfg, flow, swarm)
        actor = agent.build_actor()
        value = SwarmPhysicistValue.from_env(env, [1.0, 1.5], nu=nu)
        data = env.rollout(5, actor)
        track(value, actor, data)
        assert value.module.phi.tolist() == pytest.approx(expected, abs=1e-6)


def test_a_team_advantage_is_the_swarms_mean_advantage_for_every_swimmer():
    """marl.team_advantage: every swimmer's advantage is the mean over its swarm of the
    per-swimmer advantages GAE gives (the same batch, the same physicist)."""
    from pirl.envs.swarm import SwarmEnv

    advantages = []
    for team in ("false", "true"):
        over = ["flow=bk", "flow.horizon=1.0", *TINY_PPO, "swarm.cohesion=1.0", f"marl.team_advantage={team}"]
        cfg = compose_config("swarm", over)
        agent = pirl.swarm.check_swarm_run(cfg, *pirl.swarm.validate_swarm_run(cfg))
        env = SwarmEnv("bk", swimmers=2, cohesion=1.0, num_envs=4, seed=0, horizon=1.0)
        torch.manual_seed(0)
        actor = agent.build_actor()
        data = env.rollout(10, actor)
        agent.estimate(agent.build_loss(actor, agent.build_value(env)), data, iteration=1)
        advantages.append(data["agents", "advantage"])
    own, team = advantages
    assert not torch.allclose(own[..., 0, :], own[..., 1, :])
    torch.testing.assert_close(team, own.mean(-2, keepdim=True).expand_as(own))
