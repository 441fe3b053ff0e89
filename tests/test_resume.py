"""Resumable training: a run killed with SIGKILL and resumed with ``train.resume=true``
ends bit-identical to an uninterrupted run of the same seed (CPU)."""

import json
import logging
import random
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
import torch
from hydra import compose, initialize_config_module

from pirl.agents.actor_critic import ActorCriticAgent
from pirl.io import load_checkpoint
from pirl.train import run as train

# 40 episodes of 40 steps in batches of 8 envs × 10 steps: 20 iterations.
TINY = [
    "collector.num_envs=8",
    "train.episodes=40",
    "train.checkpoint_every=1",
    "flow.horizon=2.0",
    "eval.episodes=50",
    "baseline.dtilde=null",
    "logger=none",
    "seed=7",
]
#: (agent overrides, iterations) of the killed run: A2C's 10 collector iterations
#: (20 episodes), its physicist tracking the actor's gain (a buffer of the loss's
#: state); the same with its D̃ and κ calibrated (buffers too); ap_paper's 6 episodes (an
#: iteration each) of two learners
#: a2c with the tracking and calibrated physicist: its φ, D̃ and κ are state the resume
#: restores, beside the actor, the optimiser, the collector and the env.
AGENTS = {
    "a2c": (["train.episodes=20", "baseline=tracking", "baseline.calibrate_kappa=true"], 10),
    "ap_paper": (["agent=ap_paper", "agent.learners=2", "agent.phis=[0.574,0.9]", "train.episodes=6"], 6),
}


def _command(run_dir, *extra):
    return [sys.executable, "-m", "pirl.train", *TINY, f"hydra.run.dir={run_dir}", *extra]


def _checkpoint_iteration(path) -> int:
    try:
        return load_checkpoint(path)["iteration"]
    except ValueError:  # not there yet
        return 0


def _compose(*overrides):
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        return compose(config_name="train", overrides=[*TINY, *overrides])


def _without_time(result: dict) -> dict:
    return {k: v for k, v in result.items() if k != "train_seconds"}


@pytest.fixture
def spawn():
    """Start a subprocess; whatever still runs at the end of the test is killed."""
    started = []

    def start(command, stderr):
        started.append(subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=stderr))
        return started[-1]

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("agent", list(AGENTS))
def test_sigkilled_run_resumes_bit_identical(tmp_path, spawn, agent):
    """The run, in a process of its own, is killed with SIGKILL and resumed in this one;
    the uninterrupted reference is trained in this process, in a thread, meanwhile."""
    overrides, iterations = AGENTS[agent]
    kill_at = random.Random(5).randint(2, iterations // 2)
    checkpoint = tmp_path / "run" / "checkpoint.pt"
    with ThreadPoolExecutor(1) as pool, (tmp_path / "run.err").open("w") as run_err:
        killed = spawn(_command(tmp_path / "run", *overrides), run_err)
        reference = pool.submit(train, _compose(*overrides), tmp_path / "full", progress=False)
        deadline = time.monotonic() + 300  # a safety net only: the loop ends when the run does
        while _checkpoint_iteration(checkpoint) < kill_at and killed.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        killed.send_signal(signal.SIGKILL)
        assert killed.wait() == -signal.SIGKILL, (tmp_path / "run.err").read_text()[-3000:]
        eval_full = reference.result()
    state = load_checkpoint(checkpoint)
    assert kill_at <= state["iteration"] < iterations and not state["finished"]
    assert not (tmp_path / "run" / "eval.json").exists()
    eval_run = train(_compose(*overrides, "train.resume=true"), tmp_path / "run", progress=False)
    full, run = (load_checkpoint(tmp_path / d / "checkpoint.pt") for d in ("full", "run"))
    assert full["finished"] and run["finished"] and full["iteration"] == run["iteration"] == iterations
    assert full["actor"].keys() == run["actor"].keys()
    for key, value in full["actor"].items():
        assert torch.equal(value, run["actor"][key]), key
    assert (tmp_path / "full" / "curve.csv").read_text() == (tmp_path / "run" / "curve.csv").read_text()
    assert _without_time(eval_full) == _without_time(eval_run)
    if "baseline.track=true" in overrides or "baseline=tracking" in overrides:
        assert eval_run["final_phi"] != eval_run["phi"]
    if "baseline=tracking" in overrides:
        assert eval_run["final_dtilde"] != 0.4  # it moved from bk_colored's D(d+2)(d-1) (dtilde=null)
    assert json.loads((tmp_path / "run" / "eval.json").read_text()) == eval_run

    # Resuming a finished run only evaluates it again (its checkpoint stays as it is).
    finished = checkpoint.read_bytes()
    again = train(_compose(*overrides, "train.resume=true"), tmp_path / "run", progress=False)
    assert _without_time(again) == _without_time(eval_run)
    assert again["train_seconds"] >= run["train_seconds"]
    assert checkpoint.read_bytes() == finished


def test_resume_without_a_checkpoint_is_an_error_and_auto_trains_from_scratch(tmp_path, caplog):
    with pytest.raises(ValueError, match=r"train.resume=true but there is no .*checkpoint.pt: give the directory"):
        train(_compose("train.resume=true", "train.episodes=8"), tmp_path / "typo", progress=False)
    assert not (tmp_path / "typo" / "checkpoint.pt").exists()
    with caplog.at_level(logging.WARNING, logger="pirl.checkpoint"):
        result = train(_compose("train.resume=auto", "train.episodes=8"), tmp_path, progress=False)
    assert "train.resume=auto and there is no" in caplog.text
    assert result == train(_compose("train.episodes=8"), tmp_path / "fresh", progress=False) | {
        "train_seconds": result["train_seconds"]
    }


def test_resume_under_another_config_is_refused(tmp_path):
    train(_compose("train.episodes=8"), tmp_path, progress=False)
    with pytest.raises(ValueError, match=r"train.episodes: 8 in the checkpoint, 16 now"):
        train(_compose("train.resume=true", "train.episodes=16"), tmp_path, progress=False)


def test_resumed_csv_log_has_each_row_once(tmp_path, monkeypatch):
    """The rows logged between the last checkpoint and a crash are logged again by the
    resumed run, and only once in its CSV log (rows flushed every 2 iterations, a
    checkpoint every 5, a crash at 7: rows 5 and 6 are in the log and past it)."""
    overrides = ["logger=csv", "logger.log_every=2", "train.checkpoint_every=5"]
    train(_compose(*overrides), tmp_path / "full", progress=False)
    optimise = ActorCriticAgent.optimise

    def crash_at_7(self, loss_module, optim, data, iteration):
        if iteration == 7:  # after iteration 7's row, two iterations past the checkpoint
            raise KeyboardInterrupt
        optimise(self, loss_module, optim, data, iteration)

    monkeypatch.setattr(ActorCriticAgent, "optimise", crash_at_7)
    with pytest.raises(KeyboardInterrupt):
        train(_compose(*overrides), tmp_path / "run", progress=False)
    log = tmp_path / "run" / "train" / "scalars" / "episodes.csv"  # a row every iteration
    crashed = log.read_text().splitlines()
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert state["iteration"] == 5 and int(crashed[-1].split(",")[0]) == 6  # rows past it
    monkeypatch.setattr(ActorCriticAgent, "optimise", optimise)
    train(_compose(*overrides, "train.resume=true"), tmp_path / "run", progress=False)
    full = (tmp_path / "full" / "train" / "scalars" / "episodes.csv").read_text()
    assert log.read_text() == full and full.splitlines()[: len(crashed)] == crashed
    returns = [tmp_path / run / "train" / "scalars" / "mean_return.csv" for run in ("full", "run")]
    assert returns[0].read_text() == returns[1].read_text()
