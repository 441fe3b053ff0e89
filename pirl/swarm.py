"""``python -m pirl.swarm``: a swarm's agent on one flow, trained (``marl=ppo``) and evaluated.

Examples::

    python -m pirl.swarm                                        # PC at the stationary optimum, M = 4, white BK
    python -m pirl.swarm swarm.swimmers=8 swarm.cohesion=0.1 marl=optimal
    python -m pirl.swarm marl=ppo marl.value=critic marl.centralised=true   # MAPPO
    python -m pirl.swarm -m swarm.swimmers=1,2,4 seed=0,1

Writes into the Hydra run directory ``eval.json`` (:mod:`pirl.agents.swarm`),
``resolved_config.yaml``, and for a learner ``curve.csv`` (:mod:`pirl.curve`; its
``mean_return`` per swimmer, its ``mean_gain`` the centroid gain φ_∥),
``learning_curve.png`` and the log under ``train/``.
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from pirl.agents.swarm import evaluate_swarm, plot_swarm_curve
from pirl.cli import hydra_main
from pirl.io import atomic_write_bytes
from pirl.swarm_schema import check_swarm_run, register_swarm_configs, validate_swarm_run

register_swarm_configs()


def run(cfg: DictConfig, out_dir: Path, progress: bool = True) -> dict:
    """Validate, train (``marl=ppo``), evaluate; write ``eval.json``; return it."""
    agent = check_swarm_run(cfg, *validate_swarm_run(cfg))
    torch.manual_seed(int(cfg.seed))
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out_dir / "resolved_config.yaml", OmegaConf.to_yaml(cfg).encode())
    if not agent.learns:
        return evaluate_swarm(cfg, agent, out_dir, progress=progress)
    trained = agent.train(out_dir, progress)
    plot_swarm_curve(cfg, agent, trained.curve, out_dir)
    return evaluate_swarm(cfg, agent, out_dir, trained.actor, progress, train_seconds=trained.seconds, **trained.final)


main = hydra_main(run, "swarm")

if __name__ == "__main__":
    main()
