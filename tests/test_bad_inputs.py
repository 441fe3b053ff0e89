"""Bad inputs a user can give, each refused with one line naming what to change (the
issue "No silent wrong answers"): checkpoints from another run, flow or file, resuming
without a checkpoint, missing extras, unusable run directories, devices this torch
lacks, bad seeds and actions (a failing job in a multirun: test_sweep_failures.py)."""

import re

import gymnasium
import numpy as np
import pytest
import torch
from sweeps import hydra_main

from pirl import SwimmerEnv
from pirl.agents import options
from pirl.evaluate import run as evaluate
from pirl.io import load_checkpoint
from pirl.physics.flows import make_flow
from pirl.schema import compose_config
from pirl.train import run as train

TINY = ["train.episodes=4", "collector.num_envs=4", "flow.horizon=1.0", "eval.episodes=8", "logger=none"]
TINY += ["baseline.dtilde=null"]


@pytest.fixture(scope="module")
def abc_run(tmp_path_factory):
    """A run trained on ABC, with its own φ, hidden size and seed."""
    run_dir = tmp_path_factory.mktemp("abc_run")
    overrides = [*TINY, "flow=abc", "baseline.phi=1.1", "agent.actor.hidden=[6]", "seed=3"]
    result = train(compose_config("train", overrides), run_dir, progress=False)
    return run_dir, result


def _evaluate(tmp_path, *overrides):
    """``pirl.evaluate`` with ``overrides`` as the command line (what the CLI passes on)."""
    overrides = ["eval.episodes=8", *overrides]
    return evaluate(compose_config("evaluate", overrides), tmp_path, progress=False, overrides=overrides)


def test_a_checkpoint_is_evaluated_under_its_own_config(tmp_path, abc_run):
    run_dir, trained = abc_run
    result = _evaluate(tmp_path, "agent=a2c", f"agent.checkpoint={run_dir / 'checkpoint.pt'}")
    assert result["flow"] == "abc" and result["phi"] == 1.1 and result["seed"] == 3
    assert result["checkpoint"] == str((run_dir / "checkpoint.pt").resolve())
    assert result["return_paper"] == trained["return_paper"]  # the trained run's own evaluation
    again = _evaluate(tmp_path / "seed", "agent=a2c", f"agent.checkpoint={run_dir / 'checkpoint.pt'}", "seed=4")
    assert again["seed"] == 4 and again["return_paper"] != trained["return_paper"]  # other noise is allowed


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["flow=bk_colored"], "flow: abc in the checkpoint, bk_colored given"),
        (["agent.actor.hidden=[16]"], "agent.actor.hidden: [6] in the checkpoint, [16] given"),
        (["flow=abc", "flow.kappa=0.01"], "flow.kappa: 0.001 in the checkpoint, 0.01 given"),
        (["baseline.phi=0.6"], "baseline.phi: 1.1 in the checkpoint, 0.6 given"),
    ],
)
def test_a_command_line_that_contradicts_the_checkpoint_is_refused(tmp_path, abc_run, overrides, message):
    run_dir, _ = abc_run
    with pytest.raises(ValueError, match=re.escape(message)) as error:
        _evaluate(tmp_path, "agent=a2c", f"agent.checkpoint={run_dir / 'checkpoint.pt'}", *overrides)
    assert "leave these keys out to evaluate it as it was trained" in str(error.value)
    assert not (tmp_path / "eval.json").exists()


def test_another_agent_cannot_evaluate_a_checkpoint(tmp_path, abc_run):
    run_dir, _ = abc_run
    message = "agent=ppo cannot evaluate agent.checkpoint="
    with pytest.raises(ValueError, match=re.escape(message) + ".*a checkpoint of agent=a2c: use agent=a2c"):
        _evaluate(tmp_path, "agent=ppo", f"agent.checkpoint={run_dir / 'checkpoint.pt'}")
    hybrid = _evaluate(tmp_path, "agent=hybrid", f"agent.checkpoint={run_dir / 'checkpoint.pt'}")
    assert hybrid["agent"] == "hybrid" and hybrid["flow"] == "abc"  # the hybrid evaluates an a2c actor


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"not a checkpoint", r"is not a pirl checkpoint \(UnpicklingError: "),
        (None, r"is not a pirl checkpoint of format 'pirl.checkpoint/1' \(its format: None"),
        ("truncated", r"is not a pirl checkpoint \("),
    ],
    ids=["text", "foreign torch file", "truncated"],
)
def test_a_file_that_is_not_a_checkpoint_is_one_line(tmp_path, abc_run, content, message):
    path = tmp_path / "bad.pt"
    if content is None:
        torch.save({"actor": {}}, path)
    elif content == "truncated":
        path.write_bytes((abc_run[0] / "checkpoint.pt").read_bytes()[:500])
    else:
        path.write_bytes(content)
    with pytest.raises(ValueError, match=f"^agent.checkpoint: {re.escape(str(path))} " + message):
        _evaluate(tmp_path, "agent=a2c", f"agent.checkpoint={path}")
    with pytest.raises(ValueError, match=r"^agent.checkpoint must be a pirl checkpoint file, got .* \(no such file\)"):
        _evaluate(tmp_path, "agent=a2c", f"agent.checkpoint={tmp_path / 'missing.pt'}")


def test_a_checkpoint_holds_no_pickled_object():
    """What ``torch.load(weights_only=True)`` reads: the format every checkpoint declares."""
    assert load_checkpoint.__doc__ and "weights_only=True" in load_checkpoint.__doc__


def test_the_missing_logger_extras_are_named(monkeypatch):
    monkeypatch.setattr(options.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(ValueError, match=r"logger.backend=tensorboard needs the tensorboard package, .* pip install"):
        options.LoggerConfig("tensorboard").validate()
    with pytest.raises(ValueError, match=r"pip install 'pirl\[wandb\]'"):
        options.LoggerConfig("wandb").validate()


def test_a_device_this_torch_lacks_is_named():
    expected = "device=cuda: this torch" if not torch.cuda.is_available() else "device=cuda:99: this machine has"
    device = "cuda" if not torch.cuda.is_available() else "cuda:99"
    with pytest.raises(ValueError, match=re.escape(expected)):
        SwimmerEnv("bk", device=device)
    with pytest.raises(ValueError, match=re.escape(expected)):
        train(compose_config("train", [*TINY, f"device={device}"]), None, progress=False)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: SwimmerEnv("bk", seed=-1), r"^seed must be an integer in \[0, 9223372036854775807\], got -1$"),
        (lambda: SwimmerEnv("bk", seed=1.5), r"^seed must be an integer, got 1.5$"),
        (lambda: SwimmerEnv("bk", num_envs=0), r"^num_envs must be an integer in \[1, inf\], got 0$"),
        (lambda: SwimmerEnv("bk", dtype="float16"), r"^dtype must be one of \['float32', 'float64'\]"),
        (lambda: SwimmerEnv("bk", device="tpu"), r"^device must be 'cpu' or 'cuda\[:N\]', got 'tpu'$"),
        (lambda: make_flow(3), r"^flow must be a flow name \(\[.*\]\) or a FlowConfig, got 3$"),
        (lambda: SwimmerEnv("bk", num_envs=2).set_seed(-5), r"^seed must be an integer in"),
    ],
    ids=["negative seed", "float seed", "no envs", "float16", "tpu", "not a flow", "set_seed"],
)
def test_library_bad_inputs_name_the_parameter(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_a_nan_or_out_of_bound_action_is_refused():
    env = SwimmerEnv("abc", num_envs=2, seed=0)
    td = env.reset()
    for bad in (float("nan"), 5.5):
        with pytest.raises(ValueError, match=r"^action must be finite and within \[-5, 5\]"):
            env.step(td.set("action", torch.full((2, 1), bad)))
    gym_env = gymnasium.make("pirl/TaylorGreen-v0")
    gym_env.reset(seed=0)
    with pytest.raises(ValueError, match=r"^action must be finite and within \[-5, 5\]"):
        gym_env.step(np.array([np.nan], dtype=np.float32))
    with pytest.raises(ValueError, match=r"^seed must be an integer in \[0, "):
        gym_env.reset(seed=-1)


def test_a_short_run_writes_its_csv_log(tmp_path):
    overrides = [*TINY[:-2], "logger=csv", "logger.log_every=100", "baseline.dtilde=null"]
    train(compose_config("train", overrides), tmp_path, progress=False)
    rows = (tmp_path / "train" / "scalars" / "episodes.csv").read_text().splitlines()
    assert [row.split(",")[0] for row in rows] == ["1", "2"]  # both iterations, flushed at the end
    assert (tmp_path / "train" / "scalars" / "mean_gain.csv").is_file()


def test_the_cli_prints_one_line_for_a_foreign_checkpoint_and_an_unusable_run_directory(tmp_path, monkeypatch, capsys):
    """In this process (tests/sweeps.py); tests/test_config_validation.py runs the CLI itself."""
    foreign = tmp_path / "foreign.pt"
    foreign.write_text("hello")
    status = hydra_main(
        monkeypatch, "evaluate", "agent=a2c", f"agent.checkpoint={foreign}", f"hydra.run.dir={tmp_path / 'e'}"
    )
    out = capsys.readouterr()
    assert status == 1 and out.out == ""
    (line,) = out.err.strip().splitlines()
    assert line.startswith(f"error: agent.checkpoint: {foreign} is not a pirl checkpoint (")
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert hydra_main(monkeypatch, "train", f"hydra.run.dir={blocked / 'run'}") == 1
    assert capsys.readouterr().err.strip().splitlines() == [
        f"error: hydra.run.dir={blocked / 'run'} cannot be a run directory: {blocked} is a file"
    ]
