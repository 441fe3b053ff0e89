"""A population (pirl.agents.population, hydra/launcher=population): each member is its
own run, computed beside the others — the same noise, the same draws, the same result."""

import json
import math
import random
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
import torch
from sweeps import hydra_main
from tensordict import TensorDict

from pirl import SwimmerEnv
from pirl.agents.population import evaluate_population, member, populations, train_population
from pirl.curve import read_curve
from pirl.evaluate import run as evaluate
from pirl.io import load_checkpoint
from pirl.schema import compose_config
from pirl.summarize import summarize
from pirl.train import run as train

#: Three iterations of 4 envs × 10 steps on episodes of 20 steps.
TINY = ["collector.num_envs=4", "train.episodes=6", "flow.horizon=1.0", "eval.episodes=12", "eval.num_envs=6"]
TINY += ["logger=none", "dtype=float64", "eval.reference=false"]


@pytest.mark.parametrize("flow", [pytest.param("bk_colored", marks=pytest.mark.device), "abc", "taylor_green"])
def test_env_blocks_are_the_separate_envs(flow, device):
    """Blocks of a seed list draw starts, noise, truncation limits and partial resets as
    their own envs would: 120 steps through auto-resets, bit for bit (on ``device``, each
    block's generator there)."""
    seeds, n = [3, 11, 5], 4
    population = SwimmerEnv(flow, num_envs=n * len(seeds), seed=seeds, horizon=1.0, device=device)
    alone = [SwimmerEnv(flow, num_envs=n, seed=s, horizon=1.0, device=device) for s in seeds]
    population.desynchronize()
    for env in alone:
        env.desynchronize()
    g = torch.Generator().manual_seed(0)
    td, tds = population.reset(), [env.reset() for env in alone]
    for _ in range(120):
        action = (torch.rand(n * len(seeds), 1, generator=g) * 4 - 1).to(device)
        td, next_td = population.step_and_maybe_reset(td.set("action", action))
        for i, env in enumerate(alone):
            own, tds[i] = env.step_and_maybe_reset(tds[i].set("action", action[i * n : (i + 1) * n]))
            for key in ("observation", "reward", "done"):
                assert torch.equal(td["next", key][i * n : (i + 1) * n], own["next", key])
        td = next_td


def test_a_partial_reset_draws_the_starts_of_its_resetting_envs_only():
    """Block b with k_b envs resetting draws [k_b, normals_per_start] normals from its own
    generator in one call, none where k_b = 0: each generator ends where such a draw ends."""
    env = SwimmerEnv("bk_colored", num_envs=12, seed=[3, 11, 5])
    env.reset()
    mask = torch.zeros(12, 1, dtype=torch.bool)
    mask[[1, 2, 9]] = True  # two resets in block 0, none in block 1, one in block 2
    before = [g.get_state() for g in env.rng]
    env.reset(TensorDict({"_reset": mask}, [12]))
    for g, state, resets in zip(env.rng, before, [2, 0, 1], strict=True):
        replay = torch.Generator()
        replay.set_state(state)
        if resets:
            torch.randn((resets, env.flow.normals_per_start), generator=replay)
        assert torch.equal(g.get_state(), replay.get_state())


MEMBERS = [["seed=0", "{key}=0.6"], ["seed=1", "{key}=0.9"], ["seed=2", "{key}=1.2", "optim.lr=0.01"]]


@pytest.mark.parametrize(
    ("agent", "key"),
    [
        (["agent=a2c", "baseline=physicist", "baseline.dtilde=null", "baseline.track=true"], "baseline.phi"),
        (["agent=a2c", "baseline=tracking", "baseline.dtilde=null", "baseline.calibrate_kappa=true"], "baseline.phi"),
        (["agent=ppo", "baseline=critic", "loss.entropy_coeff=0.01"], "agent.actor.init_gain"),
        (["agent=ppo", "baseline=physicist", "loss.normalize_advantage=true", "baseline.dtilde=null"], "baseline.phi"),
    ],
    ids=[
        "a2c-physicist-tracking",
        "a2c-physicist-calibrated-annealed",
        "ppo-critic-entropy",
        "ppo-physicist-normalised",
    ],
)
def test_members_after_three_updates_are_their_separate_runs(tmp_path, agent, key):
    """In float64, each member's actor after its 3 updates equals its separate run's to
    1e-10 (the stacked matmuls round in another order), at its own seed, gain and lr (and
    with ``baseline=tracking``, its lr annealed as the separate run's);
    so do a tracking physicist's gain and a calibrated one's D̃ and κ (each member fits its
    own), at every iteration and at the end."""
    configs = [compose_config("train", [*TINY, *agent, *(o.format(key=key) for o in over)]) for over in MEMBERS]
    separate = []
    for i, cfg in enumerate(configs):
        train(cfg, tmp_path / f"alone{i}", progress=False)
        state = load_checkpoint(tmp_path / f"alone{i}" / "checkpoint.pt")
        assert state["iteration"] == 3
        separate.append(state["actor"])
    members = [member(cfg, tmp_path / f"member{i}", training=True) for i, cfg in enumerate(configs)]
    assert populations(members, training=True) == [[0, 1, 2]]
    results = train_population(members, progress=False)
    for i, own in enumerate(separate):
        actor = load_checkpoint(tmp_path / f"member{i}" / "checkpoint.pt")["actor"]
        for name, value in own.items():
            torch.testing.assert_close(actor[name], value, rtol=1e-10, atol=1e-12)
        alone = json.loads((tmp_path / f"alone{i}" / "eval.json").read_text())
        assert results[i]["return_paper"]["mean"] == pytest.approx(alone["return_paper"]["mean"], rel=1e-9)
        curves = [read_curve(tmp_path / d) for d in (f"member{i}", f"alone{i}")]
        own = configs[i].baseline
        calibrated = own.name == "physicist" and own.calibrate
        tracked = [n for n, on in (("phi", own.get("track")), ("dtilde", calibrated), ("kappa", calibrated)) if on]
        assert [n for n in ("phi", "dtilde", "kappa") if f"final_{n}" in alone] == tracked
        for name in tracked:
            assert results[i][f"final_{name}"] == pytest.approx(alone[f"final_{name}"], rel=1e-9)
            column = [getattr(c, f"physicist_{name}") for c in curves]
            assert column[0] == pytest.approx(column[1], rel=1e-9) and len(set(column[0])) == 3
        assert results[i]["population"] == 3 and results[i]["seed"] == i


@pytest.mark.device
def test_prescribed_control_members_are_their_separate_evaluations_bit_for_bit(tmp_path, device):
    over = [["agent.phi=0.3", "seed=0"], ["agent.phi=0.9", "seed=1"], ["agent.phi=1.6", "seed=2"]]
    sizes = ["agent=pc", "eval.episodes=30", "eval.num_envs=8", "flow.horizon=2.0", f"device={device}"]
    configs = [compose_config("evaluate", [*sizes, *o]) for o in over]
    members = [member(cfg, tmp_path / f"m{i}", training=False) for i, cfg in enumerate(configs)]
    for cfg, result, i in zip(configs, evaluate_population(members, progress=False), range(3), strict=True):
        alone = evaluate(cfg, tmp_path / f"alone{i}", progress=False, overrides=[])
        assert {k: v for k, v in result.items() if k != "population"} == alone
    # a pirl.train multirun of them (nothing to learn: evaluated, as each pirl.train run is)
    trained = [
        member(compose_config("train", [*sizes, *o]), tmp_path / f"t{i}", training=True) for i, o in enumerate(over)
    ]
    for result, again in zip(
        train_population(trained, progress=False), evaluate_population(members, progress=False), strict=True
    ):
        assert result == again


def test_an_annealed_learning_rate_falls_linearly_over_the_run(tmp_path):
    """``optim.anneal_lr``: the update after batch k of K is at lr (1 − (k − 1)/K); the last
    of the 3 here at lr/3, where the run without it stays at lr."""
    for anneal, last in ((True, 0.006 / 3), (False, 0.006)):
        over = [*TINY, "agent=a2c", "baseline.dtilde=null", "optim.lr=0.006", f"optim.anneal_lr={anneal}"]
        train(compose_config("train", over), tmp_path / str(anneal), progress=False)
        state = load_checkpoint(tmp_path / str(anneal) / "checkpoint.pt")
        assert state["iteration"] == 3
        assert state["optim"]["param_groups"][0]["lr"] == pytest.approx(last, rel=1e-12)


@pytest.mark.device
def test_a_learning_population_trains_on_the_device(tmp_path, device):
    """Two PPO members with a critic and an entropy bonus (each member's Adam, entropy
    weight and generator in use) trained on ``device``: every member's actor is finite
    and its own, and evaluates on the CPU from its checkpoint as it did on the device,
    within 4 SE of the difference (to float32 rounding where the device is the CPU: the
    stacked and the single matmuls may sum in another order)."""
    agent = ["agent=ppo", "baseline=critic", "loss.entropy_coeff=0.01", f"device={device}"]
    configs = [compose_config("train", [*TINY, *agent, *over]) for over in (["seed=0"], ["seed=1", "optim.lr=0.01"])]
    members = [member(cfg, tmp_path / f"member{i}", training=True) for i, cfg in enumerate(configs)]
    results = train_population(members, progress=False)
    actors = [load_checkpoint(tmp_path / f"member{i}" / "checkpoint.pt")["actor"] for i in range(2)]
    assert all(torch.isfinite(value).all() for actor in actors for value in actor.values())
    assert any(not torch.equal(actors[0][name], actors[1][name]) for name in actors[0])
    for i, (cfg, result) in enumerate(zip(configs, results, strict=True)):
        assert result["population"] == 2
        checkpoint = f"agent.checkpoint={tmp_path / f'member{i}' / 'checkpoint.pt'}"
        evaluation = compose_config("evaluate", [*TINY, *agent[:2], "device=cpu", f"seed={cfg.seed}", checkpoint])
        a, b = result["return_paper"], evaluate(evaluation, tmp_path / f"cpu{i}", progress=False)["return_paper"]
        if device.type == "cpu":
            assert a == pytest.approx(b, rel=1e-6)
        else:
            assert abs(a["mean"] - b["mean"]) < 4 * math.hypot(a["sem"], b["sem"]), (a, b)


def test_what_cannot_share_a_population_is_grouped_apart(tmp_path):
    overrides = [
        ["seed=0"],
        ["seed=1", "baseline.phi=0.9"],
        ["flow=abc"],  # another flow
        ["agent=ap_paper"],  # trains its own way
        ["seed=2", "loss.entropy_coeff=0.01"],  # an entropy bonus, where the others have none
        ["seed=3", "collector.num_envs=32"],  # another budget
    ]
    members = [member(compose_config("train", ["baseline.dtilde=null", *o]), tmp_path, True) for o in overrides]
    assert populations(members, training=True) == [[0, 1], [2], [3], [4], [5]]


def test_the_launcher_writes_every_job_as_the_basic_launcher_and_fails_a_bad_member_alone(
    tmp_path, monkeypatch, capsys
):
    sweep = ["-m", "agent=pc", "agent.phi=0.5,9,1.1", "eval.episodes=8", f"hydra.sweep.dir={tmp_path}"]
    assert hydra_main(monkeypatch, "evaluate", *sweep, "hydra/launcher=population") == 1
    assert "error: agent.phi must be in [-5, 5], got 9.0" in capsys.readouterr().err
    for job in ("0", "2"):
        assert {p.name for p in (tmp_path / job / ".hydra").iterdir()} == {
            "config.yaml",
            "hydra.yaml",
            "overrides.yaml",
        }
        assert json.loads((tmp_path / job / "eval.json").read_text())["population"] == 2
    assert not (tmp_path / "1" / "eval.json").exists()
    table = summarize(tmp_path)
    assert "Failed jobs" in table and "agent.phi must be in [-5, 5], got 9.0" in table
    assert "| 0.5 | 1 |" in table and "| 1.1 | 1 |" in table


def test_a_killed_population_resumes_to_the_uninterrupted_results(tmp_path, monkeypatch):
    """SIGKILL mid-training, the same command with train.resume=true: every member's eval.json
    is the uninterrupted population's (trained in this process, in a thread, meanwhile)."""
    options = [
        "collector.num_envs=8", "train.episodes=24", "flow.horizon=2.0", "train.checkpoint_every=1",
        "eval.episodes=16", "logger=none", "baseline.dtilde=null",
    ]  # fmt: skip
    jobs = [[f"baseline.phi={phi}", f"seed={seed}"] for phi in (0.6, 1.1) for seed in (0, 1)]
    sweep = ["pirl.train", "-m", "baseline.phi=0.6,1.1", "seed=0,1", *options]
    killed = subprocess.Popen(
        [sys.executable, "-m", *sweep, f"hydra.sweep.dir={tmp_path / 'run'}", "hydra/launcher=population"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    members = [
        member(compose_config("train", [*options, *job]), tmp_path / "full" / str(i), True)
        for i, job in enumerate(jobs)
    ]
    with ThreadPoolExecutor(1) as pool:
        uninterrupted = pool.submit(train_population, members, progress=False)
        state_path, kill_at = tmp_path / "run" / "0" / "population.pt", random.Random(3).randint(3, 10)
        deadline = time.monotonic() + 300  # a safety net only: the loop ends when the run does
        while killed.poll() is None and time.monotonic() < deadline:
            try:
                if load_checkpoint(state_path)["iteration"] >= kill_at:
                    break
            except ValueError:  # not written yet
                pass
            time.sleep(0.05)
        killed.send_signal(signal.SIGKILL)
        assert killed.wait() == -signal.SIGKILL
        full = uninterrupted.result()
    assert not load_checkpoint(state_path)["finished"] and not (tmp_path / "run" / "0" / "eval.json").exists()
    resumed = [*sweep[1:], f"hydra.sweep.dir={tmp_path / 'run'}", "hydra/launcher=population", "train.resume=true"]
    assert hydra_main(monkeypatch, "train", *resumed) == 0
    for job in range(4):
        results = [full[job], json.loads((tmp_path / "run" / str(job) / "eval.json").read_text())]
        for result in results:
            result.pop("train_seconds")
        assert results[0] == results[1]
