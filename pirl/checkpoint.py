"""Checkpoints and the config they were trained under: resuming a run, evaluating one.

A checkpoint (:func:`pirl.io.save_checkpoint`) carries the run's
:func:`training_config`. :func:`resume_checkpoint` continues only a run of the same
config, but for the keys a resumption may change (:data:`RESUMABLE_CHANGES`);
:func:`evaluation_config` evaluates a checkpoint under the flow, agent and baseline it
was trained with, refusing a command line that contradicts them.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from pirl.io import load_checkpoint

log = logging.getLogger(__name__)

#: Config keys that may differ between a run and its resumption.
RESUMABLE_CHANGES = ("train.resume", "eval.", "logger.")


def _flat(node, prefix: str = "") -> dict:
    if isinstance(node, dict):
        return {k: v for key, value in node.items() for k, v in _flat(value, f"{prefix}{key}.").items()}
    return {prefix[:-1]: node}


def training_config(cfg: DictConfig) -> dict:
    """The resolved config, flattened, without the keys a resumption may change."""
    flat = _flat(OmegaConf.to_container(cfg, resolve=True))
    return {k: v for k, v in flat.items() if not k.startswith(RESUMABLE_CHANGES)}


def checkpoint_to_resume(resume: bool | str, path: Path, where: str) -> dict | None:
    """The state at ``path`` under ``train.resume=resume`` (None without it): with ``true``
    it must be there (else an error that says ``where`` to look), with ``auto`` a run
    without one starts from scratch (a warning says so)."""
    if not resume:
        return None
    if not path.exists():
        if resume != "auto":
            raise ValueError(
                f"train.resume=true but there is no {path}: {where}, "
                "or train.resume=auto to start from scratch where there is none"
            )
        log.warning("train.resume=auto and there is no %s: training from scratch", path)
        return None
    return load_checkpoint(path, key="train.resume")


def resume_checkpoint(cfg: DictConfig, path: Path) -> dict | None:
    """The checkpoint at ``path`` to continue from, checked against ``cfg``: with
    ``train.resume=true`` it must be there; with ``train.resume=auto`` a run without one
    starts from scratch (a warning says so); None without ``train.resume``."""
    where = "give the directory of the run to resume (hydra.run.dir=<run dir>)"
    state = checkpoint_to_resume(cfg.train.resume, path, where)
    if state is None:
        return None
    saved, now = state["config"], training_config(cfg)
    changed = [
        f"{k}: {saved.get(k)!r} in the checkpoint, {now.get(k)!r} now"
        for k in sorted(saved.keys() | now.keys())
        if saved.get(k) != now.get(k)
    ]
    if changed:
        raise ValueError(f"train.resume: {path} was written under another config ({'; '.join(changed)})")
    log.info("resuming from %s (iteration %d, %d episodes)", path, state["iteration"], state["episodes"])
    return state


def trained_checkpoint(cfg: DictConfig) -> dict:
    """The checkpoint ``agent.checkpoint`` names, for evaluating its actor without training."""
    path = cfg.agent.get("checkpoint")
    if path is None:
        raise ValueError(f"agent={cfg.agent.name} needs agent.checkpoint=<path> to be evaluated without training")
    return load_checkpoint(path, key="agent.checkpoint")


#: The groups an evaluated checkpoint's run fixes (their every key), and the keys it
#: gives unless the command line does (where they may then differ).
TRAINED_GROUPS = ("flow", "agent", "baseline")
TRAINED_DEFAULTS = ("seed", "dtype")


def given_keys(overrides: Sequence[str]) -> set[str]:
    """The config keys (``flow``, ``agent.actor.hidden``, …) a list of Hydra overrides sets."""
    return {o.split("=", 1)[0].lstrip("+~") for o in overrides if "=" in o}


def evaluation_config(cfg: DictConfig, overrides: Sequence[str]) -> DictConfig:
    """The config that evaluates ``agent.checkpoint`` (``cfg`` itself without one): ``cfg``
    with the trained run's flow, baseline and agent keys (the actor's architecture among
    them), seed and dtype, except those ``overrides`` (the command line) give. A given key
    of the trained groups that contradicts the checkpoint is an error naming every such
    key, as is an agent that cannot load the checkpoint's actor
    (:meth:`pirl.agents.base.Agent.loads_checkpoints_of`)."""
    from pirl.agents import AGENTS
    from pirl.schema import GROUP_SCHEMAS

    path = cfg.agent.get("checkpoint")
    if path is None:
        return cfg
    trained = trained_checkpoint(cfg)["config"]
    agent, trained_agent = cfg.agent.name, trained["agent.name"]
    if trained_agent not in AGENTS[agent].loads_checkpoints_of():
        raise ValueError(
            f"agent={agent} cannot evaluate agent.checkpoint={path}, a checkpoint of agent={trained_agent}: "
            f"use agent={trained_agent}"
        )
    given, conflicts, cfg = given_keys(overrides), [], cfg.copy()
    for group in ("flow", "baseline"):
        name = trained[f"{group}.name"]
        if cfg[group].name == name:
            continue
        if group in given:
            conflicts.append(f"{group}: {name} in the checkpoint, {cfg[group].name} given")
        else:  # the trained option, with its values below
            cfg[group] = OmegaConf.structured(GROUP_SCHEMAS[group][name])
    for key, value in trained.items():
        group = key.split(".", 1)[0]
        now = OmegaConf.select(cfg, key, default=_ABSENT)
        if group not in TRAINED_GROUPS or key.endswith(".name") or key == "agent.checkpoint" or now is _ABSENT:
            continue  # not of the trained groups, or a key of the trained agent only
        if key in given:
            if now != value:
                conflicts.append(f"{key}: {value!r} in the checkpoint, {now!r} given")
        else:
            OmegaConf.update(cfg, key, value, merge=False)
    if conflicts:
        raise ValueError(
            f"agent.checkpoint={path} was trained under another config ({'; '.join(conflicts)}): "
            "leave these keys out to evaluate it as it was trained"
        )
    for key in TRAINED_DEFAULTS:
        if key not in given:
            OmegaConf.update(cfg, key, trained[key], merge=False)
    return cfg


#: What ``OmegaConf.select`` returns for a key the config does not have.
_ABSENT = object()
