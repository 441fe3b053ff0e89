"""``python -m pirl.evaluate``: evaluate an agent and write ``eval.json``.

Example::

    python -m pirl.evaluate flow=abc agent=pc agent.phi=1.1 eval.episodes=1000 seed=0

It writes ``eval.json`` into the run directory: its layout, a contract other tools read, is
in :mod:`pirl.agents.evaluation`.
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig

from pirl.agents import check_run
from pirl.cli import hydra_main
from pirl.schema import register_configs, validate_run

register_configs()


def run(cfg: DictConfig, out_dir: Path, progress: bool = True) -> dict:
    """Evaluate ``cfg.agent`` (a fixed control, or a trained actor from ``agent.checkpoint``)."""
    flow = validate_run(cfg)
    agent = check_run(cfg, flow, training=False)
    torch.manual_seed(cfg.seed)
    return agent.evaluate(agent.policy(cache_dir=out_dir), out_dir, progress)


main = hydra_main(run, "evaluate")

if __name__ == "__main__":
    main()
