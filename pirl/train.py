"""``python -m pirl.train``: train one agent on one flow, then evaluate it.

Examples::

    python -m pirl.train                                  # actor-physicist on bk_colored
    python -m pirl.train flow=abc agent=ppo baseline=critic
    python -m pirl.train -m baseline.phi=0.3,0.574,0.9,1.2 seed=0,1,2,3,4 hydra/launcher=joblib

Writes into the Hydra run directory: ``eval.json`` (the layout of ``pirl.evaluate``,
:mod:`pirl.agents.evaluation`), ``checkpoint.pt``, ``curve.csv`` (:mod:`pirl.curve`),
``learning_curve.png``, ``resolved_config.yaml`` and the CSV log under ``train/``.

Resuming. ``checkpoint.pt`` is rewritten every ``train.checkpoint_every`` iterations
and at the end, and holds everything the continuation needs: actor, loss, optimiser,
the torch RNG, the env's internal state and generator, the collector's position and
carried tensordict, the episode count and the learning curve. A killed run goes on
from its last checkpoint, bit for bit on the CPU, with ``train.resume=true`` and
*its own directory* (the default one has a timestamp, so name it)::

    python -m pirl.train flow=abc hydra.run.dir=runs/abc0                  # killed
    python -m pirl.train flow=abc hydra.run.dir=runs/abc0 train.resume=true

With the same overrides otherwise: a checkpoint written under a different config is
refused, naming the keys that differ (``eval.*``, ``logger.*`` may change). With
no checkpoint in the directory the run starts from scratch (a warning says so);
with the checkpoint of a finished run, training is skipped and the actor is
evaluated again. A sweep resumes the same way: the same ``-m`` command with
``hydra.sweep.dir=<its dir> train.resume=true``. The CSV log of a resumed run is
that of the uninterrupted one (the rows logged after the checkpoint are dropped on
resuming, then logged again).
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from pirl.agents import check_run
from pirl.agents.evaluation import reference_returns
from pirl.cli import hydra_main
from pirl.curve import plot_learning_curve
from pirl.io import atomic_write_bytes
from pirl.schema import register_configs, validate_run

log = logging.getLogger(__name__)
register_configs()


def run(cfg: DictConfig, out_dir: Path, progress: bool = True) -> dict:
    """Validate, train (learning agents), evaluate; write ``eval.json``; return it."""
    flow = validate_run(cfg)
    agent = check_run(cfg, flow)
    torch.manual_seed(int(cfg.seed))
    out_dir.mkdir(parents=True, exist_ok=True)
    trained = agent.train(out_dir, progress) if agent.learns else None
    atomic_write_bytes(out_dir / "resolved_config.yaml", OmegaConf.to_yaml(cfg).encode())
    if trained is None:
        return agent.evaluate(agent.policy(cache_dir=out_dir), out_dir, progress)
    gain = agent.reference_gain()
    reference = reference_returns(cfg, flow, gain, progress) if cfg.eval.reference and gain is not None else None
    title = f"{cfg.agent.name} + {cfg.baseline.name} on {flow.name}"
    plot_learning_curve(trained.curve, out_dir / "learning_curve.png", title, reference)
    extra = {"train_seconds": trained.seconds} | ({"reference": reference} if reference else {})
    extra |= trained.final
    return agent.evaluate(agent.policy(trained.actor, cache_dir=out_dir), out_dir, progress, **extra)


main = hydra_main(run, "train")

if __name__ == "__main__":
    main()
