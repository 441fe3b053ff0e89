"""The structured configs of ``python -m pirl.swarm`` (``conf/swarm.yaml``).

The run composes the ``flow`` group of ``pirl.train``, the ``swarm`` group (one option,
``default``: the :class:`~pirl.physics.swarm.SwarmConfig` fields), the ``marl`` group of
the swarm's agents (:data:`pirl.agents.swarm.MARL_CONFIGS`) and ``pirl.train``'s fixed
groups (``eval``, ``collector``, ``optim``, ``loss``, ``logger``, ``train``). Each
option's schema is stored as :mod:`pirl.schema` stores the flow group's
(``<group>_<option>_schema``, outside any group); :func:`validate_swarm_run` checks the
ranges before any compute, :func:`check_swarm_run` the rules that join groups.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

# importing the PPO module registers it
from pirl.agents import swarm_ppo  # noqa: F401  isort: skip
from pirl.agents.options import LossConfig
from pirl.agents.swarm import MARL_AGENTS, MARL_CONFIGS, SwarmAgent
from pirl.physics.config import FlowConfig
from pirl.physics.swarm import SwarmConfig
from pirl.schema import RunOptions, register_configs, store_schemas, validate_run

#: The schema of each option of the swarm run's own groups.
SWARM_GROUP_SCHEMAS: dict[str, dict[str, type]] = {"swarm": {"default": SwarmConfig}, "marl": MARL_CONFIGS}


@dataclass
class SwarmRunConfig(RunOptions):
    """The schema of ``python -m pirl.swarm``."""

    flow: Any = MISSING
    swarm: Any = MISSING
    marl: Any = MISSING


def register_swarm_configs() -> None:
    """Register ``swarm_run_schema``, the swarm groups' schemas and (for ``flow`` and the
    fixed groups) :func:`pirl.schema.register_configs`'."""
    register_configs()
    store_schemas(SWARM_GROUP_SCHEMAS)
    ConfigStore.instance().store(name="swarm_run_schema", node=SwarmRunConfig)


def validate_swarm_run(cfg: DictConfig) -> tuple[FlowConfig, SwarmConfig]:
    """:func:`pirl.schema.validate_run` over the swarm run's groups: the validated flow and swarm."""
    flow = validate_run(cfg, groups=("swarm", "marl"))
    return flow, OmegaConf.to_object(cfg.swarm)


def check_swarm_run(cfg: DictConfig, flow: FlowConfig, swarm: SwarmConfig) -> SwarmAgent:
    """The rules that join groups: a ``loss`` option that the agent does not read stays at
    its default, then the agent's own rules; return the run's agent."""
    agent = MARL_AGENTS[cfg.marl.name](cfg, flow, swarm)
    if not agent.learns:
        for key, default in LossConfig().__dict__.items():
            if cfg.loss[key] != default:
                raise ValueError(
                    f"loss.{key} is not read by marl={cfg.marl.name} (it learns nothing), got {cfg.loss[key]}"
                )
    agent.check()
    return agent
