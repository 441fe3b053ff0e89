"""Structured configs: the schemas behind the YAML files under ``conf/``.

Hydra checks every key and type against these dataclasses at start-up (a typo or a
wrong type is Hydra's own error); :func:`validate` then checks the ranges and raises
``ValueError`` naming the full key, before any compute.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from pirl.physics.config import FLOW_CONFIGS, FlowConfig
from pirl.validation import check_choice, check_int, check_real

#: The repository's ``conf/`` directory (Hydra's primary config path).
CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@dataclass
class EvalConfig:
    """How a policy is evaluated."""

    episodes: int = 1000
    #: environments stepped at once (episodes are run in batches of this size).
    num_envs: int = 1000
    deterministic: bool = True

    def validate(self, prefix: str = "eval") -> EvalConfig:
        check_int(f"{prefix}.episodes", self.episodes, low=1, high=10_000_000)
        check_int(f"{prefix}.num_envs", self.num_envs, low=1, high=10_000_000)
        return self


@dataclass
class AgentConfig:
    """Common to every agent."""

    name: str = MISSING


@dataclass
class PrescribedAgentConfig(AgentConfig):
    """Prescribed control a = φ s at a fixed gain (``phi: null`` is the flow's φ*)."""

    name: str = "pc"
    phi: float | None = None


@dataclass
class OptimalAgentConfig(AgentConfig):
    """The optimal linear control of white BK, a = P(t) s (Riccati)."""

    name: str = "optimal"


AGENT_CONFIGS: dict[str, type[AgentConfig]] = {"pc": PrescribedAgentConfig, "optimal": OptimalAgentConfig}


@dataclass
class EvaluateConfig:
    """``python -m pirl.evaluate``: evaluate one agent on one flow."""

    flow: Any = MISSING
    agent: Any = MISSING
    eval: EvalConfig = field(default_factory=EvalConfig)
    seed: int = 0
    device: str = "cpu"
    dtype: str = "float32"


def register_configs() -> None:
    """Register the schemas: ``base_<name>`` in groups ``flow``/``agent``, and the
    primary ``evaluate_schema``."""
    cs = ConfigStore.instance()
    for name, node in FLOW_CONFIGS.items():
        cs.store(group="flow", name=f"base_{name}", node=node)
    for name, node in AGENT_CONFIGS.items():
        cs.store(group="agent", name=f"base_{name}", node=node)
    cs.store(group="eval", name="base_eval", node=EvalConfig)
    cs.store(name="evaluate_schema", node=EvaluateConfig)


def flow_from(cfg: DictConfig) -> FlowConfig:
    """The validated :class:`FlowConfig` of a composed config."""
    flow = OmegaConf.to_object(cfg.flow)
    if not isinstance(flow, FlowConfig):
        raise ValueError(f"flow must be one of {list(FLOW_CONFIGS)}, got {cfg.flow!r}")
    return flow.validate("flow")


def validate_common(cfg: DictConfig) -> None:
    """Range checks of the keys every entry point shares."""
    check_int("seed", cfg.seed, low=0, high=2**63 - 1)
    check_choice("dtype", cfg.dtype, ("float32", "float64"))
    if not str(cfg.device).startswith(("cpu", "cuda")):
        raise ValueError(f"device must be 'cpu' or 'cuda[:N]', got {cfg.device!r}")
    OmegaConf.to_object(cfg.eval).validate("eval")


def agent_phi(cfg: DictConfig, flow: FlowConfig) -> float:
    """``agent.phi``, or φ* of the flow when it is null."""
    from pirl.physics import theory

    if cfg.agent.phi is None:
        return theory.optimal_gain(theory.dtilde(flow.D, flow.dim), flow.beta)
    return check_real("agent.phi", cfg.agent.phi, low=-5.0, high=5.0)
