"""Structured configs: the schemas behind the YAML files under ``conf/``.

Every YAML option of ``conf/`` shows its group's values and names its schema, the
dataclass of its flow, agent or baseline module (or of :mod:`pirl.agents.options`),
stored in Hydra's ConfigStore as a config outside any group
(``<group>_<option>_schema``), so that it never shows among the options of
``--help`` or of tab completion. Hydra checks every key and type against it at
start-up (a typo or a wrong type is Hydra's own error); :func:`validate_run` then
checks the ranges, each group with its dataclass's ``validate(prefix)``, raising
``ValueError`` naming the full key, the value and the allowed range before any
compute, and :func:`pirl.agents.check_run` the rules that join groups.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from hydra import compose, initialize_config_module
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from omegaconf import MISSING, DictConfig, OmegaConf

from pirl.agents import AGENT_CONFIGS, BASELINE_CONFIGS
from pirl.agents.options import CollectorConfig, EvalConfig, LoggerConfig, LossConfig, OptimConfig, TrainConfig
from pirl.physics.config import FlowConfig
from pirl.physics.flows import FLOW_CONFIGS
from pirl.validation import check_choice, check_device, check_int

#: Where Hydra finds pirl's configs in every install: the package ``pirl.conf``
#: (the repository's top-level ``conf/``, installed as package data).
CONFIG_PATH = "pkg://pirl.conf"
#: The dtypes a run computes in.
DTYPES = ("float32", "float64")


@dataclass
class RunOptions:
    """What every run's schema shares besides its groups of choice (``flow``, ``agent``, …)."""

    eval: EvalConfig = field(default_factory=EvalConfig)
    seed: int = 0
    device: str = "cpu"
    dtype: str = "float32"
    #: torch intra-op threads (small batches run fastest on one; null keeps torch's)
    threads: int | None = 1
    #: torch.compile the flows' substep loop (pays off at thousands of envs)
    compile: bool = False
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def validate(self) -> RunConfig:
        """The run's own keys (each group checks its own)."""
        check_int("seed", self.seed, low=0, high=2**63 - 1)
        check_choice("dtype", self.dtype, DTYPES)
        check_device(self.device)
        if self.threads is not None:
            check_int("threads", self.threads, low=1, high=1024)
        return self


@dataclass
class RunConfig(RunOptions):
    """The schema of ``python -m pirl.train`` and ``python -m pirl.evaluate``."""

    flow: Any = MISSING
    agent: Any = MISSING
    baseline: Any = MISSING


#: The schema of each option of the groups whose option is a choice of dataclass.
GROUP_SCHEMAS: dict[str, dict[str, type]] = {"flow": FLOW_CONFIGS, "agent": AGENT_CONFIGS, "baseline": BASELINE_CONFIGS}
#: The presets of a choice group: a ``# @package _global_`` YAML of the group that composes
#: one of its options (the value here) with settings of other groups (``baseline=tracking``:
#: the physicist with ``track`` and ``calibrate``, and the loss and optim it is run with).
GROUP_PRESETS: dict[str, dict[str, str]] = {"baseline": {"tracking": "physicist"}}
#: The groups of one option, typed by :class:`RunConfig` itself.
FIXED_GROUPS = ("eval", "collector", "optim", "loss", "logger", "train")


def schema_name(group: str, option: str) -> str:
    """The ConfigStore name of an option's schema (what its YAML's defaults list names)."""
    return f"{group}_{option}_schema"


def store_schemas(groups: dict[str, dict[str, type]]) -> None:
    """Store each option's schema of ``groups`` ({group: {option: dataclass}}), outside any group."""
    cs = ConfigStore.instance()
    for group, schemas in groups.items():
        for option, node in schemas.items():
            cs.store(name=schema_name(group, option), node=node)


def register_configs() -> None:
    """Register ``run_schema`` and each option's schema, outside any group."""
    store_schemas(GROUP_SCHEMAS)
    ConfigStore.instance().store(name="run_schema", node=RunConfig)


def flow_from(cfg: DictConfig) -> FlowConfig:
    """The validated :class:`FlowConfig` of a composed config."""
    flow = OmegaConf.to_object(cfg.flow)
    if not isinstance(flow, FlowConfig):
        raise ValueError(f"flow must be one of {list(FLOW_CONFIGS)}, got {cfg.flow!r}")
    return flow.validate("flow")


def validate_run(cfg: DictConfig, groups: tuple[str, ...] = ("agent", "baseline")) -> FlowConfig:
    """Range checks of every key, before any compute: the run's own keys, then the flow,
    ``groups`` and the fixed groups, each with its dataclass's ``validate``; return the
    validated flow. (The rules that join groups are :func:`pirl.agents.check_run`'s.)
    Applies ``threads``."""
    run = OmegaConf.to_object(OmegaConf.masked_copy(cfg, ["seed", "device", "dtype", "threads", "compile"]))
    RunOptions(**run).validate()
    flow = flow_from(cfg)
    for group in (*groups, *FIXED_GROUPS):
        node = OmegaConf.to_object(cfg[group])
        if not hasattr(node, "validate"):
            raise ValueError(f"{group} must be one of the {group} options, got {cfg[group]!r}")
        node.validate(group)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    return flow


def override_value(value: Any) -> str:
    """A value in Hydra's override grammar."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ",".join(override_value(v) for v in value) + "]"
    return "'" + str(value).replace("\\", "\\\\").replace("'", "\\'") + "'"


def override(key: str, value: Any) -> str:
    """The Hydra override ``key=value``."""
    return f"{key}={override_value(value)}"


def compose_config(config_name: str, overrides: list[str] | tuple[str, ...] = ()) -> DictConfig:
    """The composed ``conf/<config_name>.yaml`` with ``overrides``, outside a Hydra app
    (tests, the bench, the report's figures); inside a running one, from its search path."""
    register_configs()
    if GlobalHydra.instance().is_initialized():
        return compose(config_name, overrides=list(overrides))
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        return compose(config_name, overrides=list(overrides))
