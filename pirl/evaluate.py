"""``python -m pirl.evaluate``: evaluate an agent and write ``eval.json``.

Examples::

    python -m pirl.evaluate flow=abc agent=pc agent.phi=1.1 eval.episodes=1000 seed=0
    python -m pirl.evaluate agent=a2c agent.checkpoint=<run dir>/checkpoint.pt

It writes ``eval.json`` into the run directory: its layout, a contract other tools read, is
in :mod:`pirl.agents.evaluation`. A checkpoint is evaluated under the flow, baseline,
agent keys (the actor's architecture), seed and dtype it was trained with, unless the
command line gives them: a given key that contradicts the checkpoint is refused,
naming it (:func:`pirl.checkpoint.evaluation_config`); ``seed`` may differ, to
evaluate on other noise. ``eval.json`` then records the checkpoint's path.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from pirl.agents import check_run
from pirl.checkpoint import evaluation_config
from pirl.cli import hydra_main
from pirl.schema import register_configs, validate_run

register_configs()


def run(cfg: DictConfig, out_dir: Path, progress: bool = True, overrides: Sequence[str] | None = None) -> dict:
    """Evaluate ``cfg.agent`` (a fixed control, or a trained actor from ``agent.checkpoint``);
    ``overrides`` are the keys the caller gave (default: the Hydra command line's)."""
    validate_run(cfg)
    if overrides is None:
        overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    cfg = evaluation_config(cfg, overrides)
    flow = validate_run(cfg)
    agent = check_run(cfg, flow, training=False)
    torch.manual_seed(cfg.seed)
    extra = {} if cfg.agent.get("checkpoint") is None else {"checkpoint": str(Path(cfg.agent.checkpoint).resolve())}
    return agent.evaluate(agent.policy(cache_dir=out_dir), out_dir, progress, **extra)


main = hydra_main(run, "evaluate")

if __name__ == "__main__":
    main()
