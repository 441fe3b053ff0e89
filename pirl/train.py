"""``python -m pirl.train``: train one agent on one flow, then evaluate it.

Examples::

    python -m pirl.train                                  # actor-physicist on bk_colored
    python -m pirl.train flow=abc agent=ppo baseline=critic
    python -m pirl.train -m baseline.phi=0.3,0.574,0.9,1.2 seed=0,1,2,3,4 hydra/launcher=joblib

Writes into the Hydra run directory: ``eval.json`` (the layout of ``pirl.evaluate``),
``checkpoint.pt``, the CSV log under ``train/`` and ``learning_curve.png``.
"""

from __future__ import annotations

import io
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import RewardSum, TransformedEnv
from tqdm.auto import tqdm

from pirl.agents import (
    build_actor,
    build_eval_policy,
    build_loss,
    build_value,
    check_combination,
    resolve_gamma,
)
from pirl.agents.ap_paper import evaluate_learners, train_ap_paper
from pirl.cli import hydra_main
from pirl.conf import LEARNING_AGENTS, flow_from, register_configs, validate_common
from pirl.envs.swimmer import SwimmerEnv
from pirl.evaluate import evaluate_policy
from pirl.io import atomic_write_bytes
from pirl.physics.config import FlowConfig

log = logging.getLogger(__name__)
register_configs()


@dataclass
class Curve:
    """Learning curve: mean training return (paper metric) after each batch."""

    episodes: list[int] = field(default_factory=list)
    mean_return: list[float] = field(default_factory=list)


def _total_loss(losses: TensorDictBase) -> torch.Tensor:
    total = 0.0
    for key, value in losses.items():
        if key.startswith("loss_"):
            if not torch.isfinite(value).all():
                raise FloatingPointError(f"{key} is {value.item()}: a non-finite loss reached the optimiser")
            total = total + value
    return total


def _optimise(loss_module, optim, data: TensorDictBase, cfg: DictConfig) -> None:
    """Gradient steps on one batch: A2C steps on the whole batch, PPO epochs of minibatches."""
    with torch.no_grad():
        loss_module.value_estimator(data)
        if cfg.loss.relative_advantage and cfg.baseline.name == "physicist":
            scale = data["state_value"].abs().clamp_min(torch.finfo(data["state_value"].dtype).tiny)
            data["advantage"] = data["advantage"] / scale
    flat = data.reshape(-1)
    if cfg.agent.name == "ppo":
        schedule = [torch.randperm(flat.numel()).chunk(cfg.agent.minibatches) for _ in range(cfg.agent.epochs)]
        batches = [flat[idx] for epoch in schedule for idx in epoch]
    else:
        batches = [flat] * cfg.agent.updates_per_batch
    params = list(loss_module.parameters())
    for batch in batches:
        total = _total_loss(loss_module(batch))
        optim.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.optim.max_grad_norm)
        optim.step()


def _make_logger(cfg: DictConfig, out_dir: Path):
    backend = cfg.logger.backend
    if backend == "none":
        return None
    from torchrl.record.loggers import get_logger

    return get_logger(backend, logger_name=str(out_dir), experiment_name="train")


def _checkpoint(path: Path, actor, loss_module, optim, curve: Curve, iteration: int) -> None:
    buffer = io.BytesIO()
    torch.save(
        {
            "actor": actor.state_dict(),
            "loss": loss_module.state_dict(),
            "optim": optim.state_dict(),
            "iteration": iteration,
            "curve": curve.__dict__,
            "torch_rng": torch.get_rng_state(),
        },
        buffer,
    )
    atomic_write_bytes(path, buffer.getvalue())


def train_batched(cfg: DictConfig, flow: FlowConfig, out_dir: Path, progress: bool = True):
    """A2C / PPO / hybrid: TorchRL's Collector over one batched env."""
    gamma = resolve_gamma(cfg, flow)
    base = SwimmerEnv(
        flow,
        num_envs=cfg.collector.num_envs,
        device=cfg.device,
        dtype=cfg.dtype,
        seed=int(cfg.seed),
        compile=cfg.compile,
    )
    env = TransformedEnv(base, RewardSum())
    actor = build_actor(cfg, flow).to(env.device)
    value = build_value(cfg, flow, gamma, cache_dir=out_dir).to(env.device)
    loss_module = build_loss(cfg, actor, value, gamma)
    optim = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr)
    frames_per_batch = cfg.collector.num_envs * cfg.collector.rollout_steps
    total_frames = math.ceil(cfg.train.episodes * flow.n_steps / frames_per_batch) * frames_per_batch
    collector = Collector(
        env,
        actor,
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        auto_register_policy_transforms=False,
    )
    if cfg.collector.desynchronize:  # after the collector's own reset
        base.desynchronize()
    logger = _make_logger(cfg, out_dir)
    curve = Curve()
    episodes = 0
    bar = tqdm(total=cfg.train.episodes, desc="training", unit="ep", disable=not progress)
    for iteration, data in enumerate(collector, start=1):
        done = data["next", "done"].squeeze(-1)
        finished = data["next", "episode_reward"].squeeze(-1)[done]
        episodes += int(done.sum())
        if finished.numel():
            curve.episodes.append(episodes)
            curve.mean_return.append(finished.mean().item())
            bar.set_postfix(mean_return=f"{curve.mean_return[-1]:.4f}")
            if logger is not None:
                logger.log_scalar("mean_return", curve.mean_return[-1], step=episodes)
        log.info("iteration %d: %d episodes, mean action %.4f", iteration, episodes, data["action"].mean().item())
        _optimise(loss_module, optim, data, cfg)
        collector.update_policy_weights_()
        bar.update(min(episodes, cfg.train.episodes) - bar.n)
        if iteration % cfg.train.checkpoint_every == 0:
            _checkpoint(out_dir / "checkpoint.pt", actor, loss_module, optim, curve, iteration)
    collector.shutdown()
    bar.close()
    _checkpoint(out_dir / "checkpoint.pt", actor, loss_module, optim, curve, iteration)
    return actor, curve


def plot_curve(curve: Curve, path: Path, title: str) -> None:
    """The learning curve as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(curve.episodes, curve.mean_return, marker=".", label="training episodes (stochastic policy)")
    ax.set_xlabel("training episodes")
    ax.set_ylabel("mean return (undiscounted sum of step rewards)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())


def run(cfg: DictConfig, out_dir: Path, progress: bool = True) -> dict:
    """Validate, train (learning agents), evaluate; write ``eval.json``; return it."""
    flow = flow_from(cfg)
    validate_common(cfg)
    check_combination(cfg, flow)
    torch.manual_seed(int(cfg.seed))
    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    actor = None
    if cfg.agent.name in LEARNING_AGENTS:
        trainer = train_ap_paper if cfg.agent.name == "ap_paper" else train_batched
        actor, curve = trainer(cfg, flow, out_dir, progress)
        title = f"{cfg.agent.name} + {cfg.baseline.name} on {flow.name}"
        plot_curve(curve, out_dir / "learning_curve.png", title)
    train_seconds = time.perf_counter() - start
    OmegaConf.save(cfg, out_dir / "resolved_config.yaml")
    policy = build_eval_policy(cfg, flow, actor, cache_dir=out_dir)
    extra = {"train_seconds": train_seconds} if actor is not None else {}
    evaluate = evaluate_learners if cfg.agent.name == "ap_paper" else evaluate_policy
    return evaluate(cfg, flow, policy, out_dir, progress, **extra)


main = hydra_main(run, "train")

if __name__ == "__main__":
    main()
