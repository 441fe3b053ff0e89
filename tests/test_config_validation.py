"""Every bad config value fails before any compute, with a message that names the full
key, the value and the allowed range (or Hydra's own error for a wrong type or an
unknown group option); the CLI prints it as one line."""

import copy
import dataclasses
import functools
import re
import subprocess
import sys
import typing

import pytest
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from sweeps import hydra_main

import pirl.agents.actor_critic
import pirl.agents.ap_paper
import pirl.agents.evaluation
import pirl.physics.lyapunov
import pirl.train
from pirl.agents import AGENT_CONFIGS, BASELINE_CONFIGS
from pirl.physics.flows import FLOW_CONFIGS
from pirl.schema import RunConfig, register_configs


class ComputeStarted(Exception):
    """Raised in place of building an env or estimating a Lyapunov exponent."""


def _compute(*args, **kwargs):
    raise ComputeStarted


@pytest.fixture(scope="module")
def hydra_context():
    register_configs()
    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        yield


@pytest.fixture
def run_until_compute(monkeypatch, tmp_path):
    """``pirl.train.run`` with every compute entry replaced by :class:`ComputeStarted`:
    returns the ``ValueError``'s message, or None when the config passed validation."""
    for module in (pirl.agents.actor_critic, pirl.agents.ap_paper, pirl.agents.evaluation):
        monkeypatch.setattr(module, "SwimmerEnv", _compute)
    monkeypatch.setattr(pirl.physics.lyapunov, "estimate_dtilde", _compute)
    runs = iter(range(1_000_000))

    def run(cfg: DictConfig) -> str | None:
        out_dir = tmp_path / str(next(runs))
        try:
            pirl.train.run(cfg, out_dir, progress=False)
        except ComputeStarted:
            return None
        except ValueError as err:
            assert not out_dir.exists() or not any(out_dir.iterdir()), "a file was written before the error"
            return str(err)
        raise AssertionError("run returned without computing")

    return run


@pytest.fixture
def validate(hydra_context, run_until_compute):
    """Compose ``train`` with overrides and run it until compute; return the error's
    message (Hydra's error with its cause), or None when the config is valid."""

    def check(overrides: list[str]) -> str | None:
        try:
            cfg = compose(config_name="train", overrides=overrides)
        except HydraException as err:
            return f"{err}\n{err.__cause__ or ''}"
        return run_until_compute(cfg)

    return check


BAD = [
    # flow
    (["flow.kappa=-0.1"], "flow.kappa must be in [0, 100], got -0.1"),
    (["flow.D=2"], "flow.D must be in [0, 1], got 2.0"),
    (["flow.beta=1e3"], "flow.beta must be in [0, 100], got 1000.0"),
    (["flow.nu=nan"], "flow.nu must be finite and in [0, 100], got nan"),
    (["flow.delta=2"], "flow.delta must be in (0, 1], got 2.0"),
    (["flow.dt=0.1"], "flow.dt must be in (0, 0.05], got 0.1"),
    (["flow.dt=0.003"], "flow.delta must be an integer multiple of flow.dt, got delta=0.05, dt=0.003"),
    (["flow.horizon=20000"], "flow.horizon must be in [0.05, 10000], got 20000.0"),
    (["flow.s0=0"], "flow.s0 must be in [1e-06, 1e+06), got 0.0"),
    (["flow.max_separation=0.5"], "flow.max_separation must be in (0.628319, 1e+06], got 0.5"),
    (["flow.action_mode=torque"], "flow.action_mode must be one of ['gain', 'vector'], got 'torque'"),
    (["flow.observe=[speed]"], "flow.observe[] must be one of ['separation', 'relative_velocity'], got 'speed'"),
    (
        ["flow.observe=[relative_velocity,separation]"],
        "flow.observe must list its items in the order of ['separation', 'relative_velocity']",
    ),
    (["flow.observe=[relative_velocity]"], "flow.observe must include 'separation': every agent and baseline reads it"),
    (["flow=bk", "flow.dim=4"], "flow.dim must be an integer in [2, 3], got 4"),
    (["flow=abc", "flow.dim=2"], "flow.dim must be an integer in [3, 3], got 2"),
    (["flow=abc", "flow.A=1000"], "flow.A must be in [-100, 100], got 1000.0"),
    (["flow.tau=0"], "flow.tau must be in [0.005, 1e+06], got 0.0"),
    (["flow.kappa=fast"], "Value 'fast' of type 'str' could not be converted to Float\n    full_key: flow.kappa"),
    # agent
    (["agent=pc", "agent.phi=6"], "agent.phi must be in [-5, 5], got 6.0"),
    (["agent=pc", "flow.beta=100"], "agent.phi (null: the phi*) must be in [-5, 5], got 10.2"),
    (["agent.actor.init_std=0"], "agent.actor.init_std must be in [0.001, 5], got 0.0"),
    (["agent.actor.init_gain=5"], "agent.actor.init_gain must be in [-4.99, 4.99], got 5.0"),
    (["flow.beta=100"], "agent.actor.init_gain (null: the baseline phi or phi*) must be in [-4.99, 4.99], got 10.2"),
    (["agent.actor.hidden=[]"], "agent.actor.hidden must be a non-empty list of integers in [1, 4096], got []"),
    (
        ["agent.actor.hidden=[64,0]"],
        "agent.actor.hidden must be a non-empty list of integers in [1, 4096], got [64, 0]",
    ),
    (
        ["agent.actor.activation=sigmoid"],
        "agent.actor.activation must be one of ['tanh', 'relu', 'elu'], got 'sigmoid'",
    ),
    (["agent.updates_per_batch=0"], "agent.updates_per_batch must be an integer in [1, 1000], got 0"),
    (["agent=ppo", "agent.clip_epsilon=1.5"], "agent.clip_epsilon must be in (0, 1], got 1.5"),
    (["agent=ppo", "agent.epochs=0"], "agent.epochs must be an integer in [1, 1000], got 0"),
    (["agent=ppo", "agent.minibatches=65"], "agent.minibatches must be an integer in [1, 64], got 65"),
    (
        ["agent=ppo", "agent.epochs=2.5"],
        "Value '2.5' of type 'float' could not be converted to Integer\n    full_key: agent.epochs",
    ),
    (["agent=hybrid", "agent.window=0"], "agent.window must be an integer in [1, 1000000], got 0"),
    (["agent=hybrid", "agent.window=500"], "agent.window must be an integer in [1, 200], got 500"),
    (["agent=hybrid", "agent.threshold=inf"], "agent.threshold must be finite and in (-inf, inf), got inf"),
    (["agent=hybrid", "agent.phi=-7"], "agent.phi must be in [-5, 5], got -7.0"),
    (["agent=hybrid", "agent.threshold=maybe"], "agent.threshold must be a real number or 'auto', got 'maybe'"),
    (["agent=ap_paper", "optim.anneal_lr=true"], "optim.anneal_lr=true anneals the optim group's Adam: use agent="),
    (["agent=hybrid", "agent.z=2"], "agent.z is read with agent.threshold=auto only, got 2.0"),
    (["agent=hybrid", "agent.threshold=auto", "agent.z=11"], "agent.z must be in [-10, 10], got 11.0"),
    (["agent=hybrid", "agent.threshold=auto", "agent.alpha=1"], "agent.alpha must be in (0, 1), got 1.0"),
    (
        ["agent=hybrid", "agent.alpha=0.1"],
        "agent.alpha is read with agent.threshold=auto and agent.z=null only, got 0.1",
    ),
    (["agent=ap_paper", "agent.lr=0"], "agent.lr must be in (0, 1], got 0.0"),
    (
        ["agent=ap_paper", "agent.hidden=[32,-1]"],
        "agent.hidden must be a non-empty list of integers in [1, 4096], got [32, -1]",
    ),
    (
        ["agent=a2c", "agent.name=ppo"],
        "agent.name='ppo' does not match the A2CAgentConfig parameters: choose the option with agent=ppo",
    ),
    (["agent=sac"], "Could not find 'agent/sac'"),
    # baseline
    (["baseline.phi=5.5"], "baseline.phi must be in [0, 5], got 5.5"),
    (["baseline.phi=-0.1"], "baseline.phi must be in [0, 5], got -0.1"),
    (["baseline.track_rate=0.5"], "baseline.track_rate is read with baseline.track=true only, got 0.5"),
    (["baseline.track=true", "baseline.track_rate=0"], "baseline.track_rate must be in (0, 1], got 0.0"),
    (["baseline.track=true", "baseline.track_margin=-1"], "baseline.track_margin must be in [0, 5], got -1.0"),
    (
        ["agent=ap_paper", "baseline.track=true"],
        "baseline.track=true moves the physicist's gain with a learned actor's: use agent=a2c|hybrid|ppo, "
        "got agent=ap_paper",
    ),
    (["baseline.dtilde=-1"], "baseline.dtilde must be in (0, 100], got -1.0"),
    (["baseline.dtilde=fast"], "baseline.dtilde must be 'auto', null or a real number in (0, 100], got 'fast'"),
    (["baseline=critic", "baseline.coeff=0"], "baseline.coeff must be in (0, inf), got 0.0"),
    (
        ["baseline=critic", "baseline.hidden=[0]"],
        "baseline.hidden must be a non-empty list of integers in [1, 4096], got [0]",
    ),
    (
        ["baseline=critic", "baseline.name=none"],
        "baseline.name='none' does not match the CriticBaselineConfig parameters",
    ),
    (["baseline=mc"], "Could not find 'baseline/mc'"),
    # collector
    (["collector.num_envs=0"], "collector.num_envs must be an integer in [1, 1000000], got 0"),
    (["collector.rollout_steps=201"], "collector.rollout_steps must be an integer in [1, 200], got 201"),
    (["collector.rollout_steps=-1"], "collector.rollout_steps must be an integer in [1, 1000000], got -1"),
    (
        ["collector.num_envs=abc"],
        "Value 'abc' of type 'str' could not be converted to Integer\n    full_key: collector.num_envs",
    ),
    # optimiser and loss
    (["optim.lr=2"], "optim.lr must be in (0, 1], got 2.0"),
    (["optim.max_grad_norm=0"], "optim.max_grad_norm must be in (0, inf), got 0.0"),
    (["optim.lr=fast"], "Value 'fast' of type 'str' could not be converted to Float\n    full_key: optim.lr"),
    (["loss.gamma=1.5"], "loss.gamma must be in (0, 1], got 1.5"),
    (["loss.lmbda=-0.1"], "loss.lmbda must be in [0, 1], got -0.1"),
    (["loss.entropy_coeff=-1"], "loss.entropy_coeff must be in [0, inf), got -1.0"),
    # train, eval, logger and the run's own keys
    (["train.episodes=0"], "train.episodes must be an integer in [1, 10000000], got 0"),
    (["train.checkpoint_every=0"], "train.checkpoint_every must be an integer in [1, 10000000], got 0"),
    (["eval.episodes=0"], "eval.episodes must be an integer in [2, 10000000], got 0"),
    (["eval.num_envs=-5"], "eval.num_envs must be an integer in [1, 10000000], got -5"),
    (["eval.deterministic=maybe"], "Value 'maybe' is not a valid bool (type str)\n    full_key: eval.deterministic"),
    (["logger.backend=mlflow"], "logger.backend must be one of ['csv', 'tensorboard', 'wandb', 'none'], got 'mlflow'"),
    (["seed=-1"], "seed must be an integer in [0, 9223372036854775807], got -1"),
    (["dtype=float16"], "dtype must be one of ['float32', 'float64'], got 'float16'"),
    (["threads=0"], "threads must be an integer in [1, 1024], got 0"),
    (["device=tpu"], "device must be 'cpu' or 'cuda[:N]', got 'tpu'"),
    # unknown group options and conflicting combinations
    (["flow=foo"], "Could not find 'flow/foo'\n\nAvailable options in 'flow':\n\tabc"),
    (
        ["agent=optimal", "flow=abc"],
        "agent=optimal needs a flow whose optimal control is known, flow=bk; got flow='abc'",
    ),
    (["agent=pc", "baseline=critic"], "agent=pc learns nothing, so baseline=critic has nothing to train"),
    (
        ["agent=optimal", "flow=bk", "baseline=none"],
        "agent=optimal learns nothing, so baseline=none has nothing to train",
    ),
    (
        ["agent=hybrid", "baseline=none"],
        "agent=hybrid needs the physicist's advantage: use baseline=physicist, got baseline=none",
    ),
    (["agent=ap_paper", "flow.action_mode=vector"], "agent=ap_paper acts with the scalar gain"),
]


@pytest.mark.parametrize(("overrides", "message"), BAD, ids=[" ".join(overrides) for overrides, _ in BAD])
def test_bad_value_is_named_before_any_compute(validate, overrides, message):
    error = validate(overrides)
    assert error is not None, "the config passed validation"
    assert message in error


def _leaves(schema: type, prefix: str):
    """(full key, type) of every numeric or list field of a schema, nested ones included."""
    hints = typing.get_type_hints(schema)
    for f in dataclasses.fields(schema):
        kind, key = hints[f.name], f"{prefix}{f.name}"
        if dataclasses.is_dataclass(kind):
            yield from _leaves(kind, f"{key}.")
        elif kind in (int, float, int | None, float | None, list[int]) or key == "baseline.dtilde":
            yield key, kind


def _groups():
    """(the overrides that select an option, its schema's leaves) for every option of every group."""
    yield [], list(_leaves(RunConfig, ""))
    for name, schema in FLOW_CONFIGS.items():
        yield [f"flow={name}"], list(_leaves(schema, "flow."))
    for name, schema in AGENT_CONFIGS.items():
        yield [f"agent={name}", *(["flow=bk"] if name == "optimal" else [])], list(_leaves(schema, "agent."))
    for name, schema in BASELINE_CONFIGS.items():
        yield [f"baseline={name}"], list(_leaves(schema, "baseline."))


GROUPS = list(_groups())
LEAVES = [(selection, key, kind) for selection, leaves in GROUPS for key, kind in leaves]
#: Values that leave every range: one of them must be refused with the key named.
OUT_OF_RANGE = {int: [-(10**9), 10**9], float: [-1e9, 1e9, float("nan")], list[int]: [[0]]}


@functools.cache
def _composed(selection: tuple[str, ...]) -> DictConfig:
    return compose(config_name="train", overrides=list(selection))


def test_the_table_covers_every_group_and_kind_of_error():
    assert len(BAD) >= 30
    messages = [message for _, message in BAD]
    for group in ("flow", "agent", "baseline", "collector", "optim", "loss", "train", "eval"):
        assert any(m.startswith(f"{group}.") and "got " in m for m in messages), group
    assert any("could not be converted" in m for m in messages)  # wrong type: Hydra's error
    assert any("Could not find" in m for m in messages)  # unknown group option: Hydra's error
    assert any(m.startswith("agent=") for m in messages)  # conflicting combination


@pytest.mark.parametrize("selection", [s for s, _ in GROUPS], ids=lambda s: " ".join(s) or "run")
def test_the_defaults_of_every_option_are_valid(hydra_context, run_until_compute, selection):
    assert run_until_compute(copy.deepcopy(_composed(tuple(selection)))) is None


@pytest.mark.parametrize(("selection", "key", "kind"), LEAVES, ids=[" ".join([*s, k]) for s, k, _ in LEAVES])
def test_every_numeric_field_is_range_checked(hydra_context, run_until_compute, selection, key, kind):
    optional = typing.get_origin(kind) is not list and type(None) in typing.get_args(kind)
    values = OUT_OF_RANGE.get(typing.get_args(kind)[0] if optional else kind, OUT_OF_RANGE[float])
    errors = []
    for value in values:
        cfg = copy.deepcopy(_composed(tuple(selection)))
        OmegaConf.update(cfg, key, value, merge=False)
        errors.append(run_until_compute(cfg))
    named = [e for e in errors if e is not None and e.startswith(f"{key} ") and "got " in e]
    assert named, f"{key}: none of {values} was refused with the key named: {errors}"


def test_cli_prints_one_error_line_without_traceback(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "pirl.train", "collector.num_envs=0", f"hydra.run.dir={tmp_path}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 1
    assert out.stderr.strip().splitlines() == ["error: collector.num_envs must be an integer in [1, 1000000], got 0"]
    assert out.stdout == ""
    assert not (tmp_path / "eval.json").exists() and not (tmp_path / "checkpoint.pt").exists()


def test_cli_keeps_the_traceback_with_hydra_full_error(tmp_path, monkeypatch):
    """In this process (tests/sweeps.py): the ValueError itself leaves the entry point, which the
    interpreter prints as its traceback."""
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    message = "collector.num_envs must be an integer in [1, 1000000], got 0"
    with pytest.raises(ValueError, match=re.escape(message)):
        hydra_main(monkeypatch, "train", "collector.num_envs=0", f"hydra.run.dir={tmp_path}")
