"""Resuming a training run: which checkpoint to continue from, and under which config.

A checkpoint (:func:`pirl.io.save_checkpoint`) carries the run's
:func:`training_config`; :func:`resume_checkpoint` continues only a run of the same
config, but for the keys a resumption may change (:data:`RESUMABLE_CHANGES`).
"""

from __future__ import annotations

import logging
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


def resume_checkpoint(cfg: DictConfig, path: Path) -> dict | None:
    """The checkpoint at ``path`` to continue from with ``train.resume=true``, checked
    against ``cfg``; None (train from scratch) without ``train.resume`` or a checkpoint."""
    if not cfg.train.resume:
        return None
    if not path.exists():
        log.warning(
            "train.resume=true but there is no %s: training from scratch "
            "(to resume a run, give its directory: hydra.run.dir=<run dir>)",
            path,
        )
        return None
    state = load_checkpoint(path)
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
    if not Path(path).is_file():
        raise ValueError(f"agent.checkpoint must be a checkpoint file, got {path!r} (no such file)")
    return load_checkpoint(path)
