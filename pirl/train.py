"""``python -m pirl.train``: train one agent on one flow, then evaluate it.

Examples::

    python -m pirl.train                                  # actor-physicist on bk_colored
    python -m pirl.train flow=abc agent=ppo baseline=critic
    python -m pirl.train -m baseline.phi=0.3,0.574,0.9,1.2 seed=0,1,2,3,4 hydra/launcher=joblib

Writes into the Hydra run directory: ``eval.json`` (the layout of ``pirl.evaluate``),
``checkpoint.pt``, the CSV log under ``train/`` and ``learning_curve.png``.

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
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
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
from pirl.agents.evaluation import evaluate_policy
from pirl.checkpoint import resume_checkpoint, training_config
from pirl.cli import hydra_main
from pirl.conf import LEARNING_AGENTS, flow_from, register_configs, validate_common
from pirl.envs.swimmer import SwimmerEnv
from pirl.io import atomic_write_bytes, save_checkpoint, save_png
from pirl.physics.config import FlowConfig

log = logging.getLogger(__name__)
register_configs()


@dataclass
class Curve:
    """Learning curve: mean training return (paper metric) after each batch."""

    episodes: list[int] = field(default_factory=list)
    mean_return: list[float] = field(default_factory=list)
    #: training seconds of the earlier sessions of a resumed run
    earlier_seconds: float = 0.0


#: The batch entries a loss is computed from, in causal order (the collected ones, then
#: the estimator's): a non-finite batch is blamed on the first of them that holds a
#: non-finite value.
COLLECTED = (
    "observation",
    "time",
    "loc",
    "scale",
    "action",
    "action_log_prob",
    ("next", "reward"),
    ("next", "observation"),
)
ESTIMATED = ("state_value", ("next", "state_value"), "advantage", "value_target")


def nonfinite_source(batch: TensorDictBase, keys: tuple[NestedKey, ...]) -> str | None:
    """The first of ``keys`` (:data:`COLLECTED` or :data:`ESTIMATED`) in ``batch`` with a NaN or an infinity."""
    for key in keys:
        value = batch.get(key, None)
        if value is not None and not torch.isfinite(value).all():
            return "/".join(key) if isinstance(key, tuple) else key
    return None


def whole_episodes(data: TensorDictBase, flow: FlowConfig) -> torch.Tensor:
    """The steps of a collected batch that end a whole episode: terminated, or truncated
    at the horizon T; a first episode that ``collector.desynchronize`` cut short has a
    partial return, and is neither counted nor averaged in the learning curve."""
    cut = data["next", "truncated"] & (data["next", "time"] < flow.horizon - flow.delta / 2)
    return (data["next", "done"] & ~cut).squeeze(-1)


def _total_loss(losses: TensorDictBase, iteration: int) -> torch.Tensor:
    """Sum of the ``loss_*`` entries of a loss computed on a finite batch; a
    non-finite one raises ``FloatingPointError`` naming the loss and the iteration."""
    total = 0.0
    for key, value in losses.items():
        if key.startswith("loss_"):
            if not torch.isfinite(value).all():
                raise FloatingPointError(
                    f"iteration {iteration}: {key} is {value.item()} on a finite batch: "
                    "a non-finite loss reached the optimiser"
                )
            total = total + value
    return total


def _step(loss_module, optim, params: list, batch: TensorDictBase, max_norm: float, iteration: int) -> None:
    """One clipped gradient step; a non-finite gradient raises before it reaches the
    parameters, naming the first parameter it reached."""
    total = _total_loss(loss_module(batch), iteration)
    optim.zero_grad()
    total.backward()
    norm = torch.nn.utils.clip_grad_norm_(params, max_norm)
    if not torch.isfinite(norm):
        name = next(n for n, p in loss_module.named_parameters() if p.grad is not None and not p.grad.isfinite().all())
        raise FloatingPointError(f"iteration {iteration}: the gradient of {name} is not finite (loss {total.item()})")
    optim.step()


def _optimise(loss_module, optim, data: TensorDictBase, cfg: DictConfig, iteration: int) -> None:
    """Gradient steps on one batch: A2C steps on the whole batch, PPO epochs of minibatches."""
    # the collected entries before the estimator: the physicist would refuse a non-finite
    # one with a ValueError that names no iteration
    source = nonfinite_source(data, COLLECTED)
    if source is None:
        with torch.no_grad():
            loss_module.value_estimator(data)
            if cfg.loss.relative_advantage:  # with the physicist only: check_combination refuses it otherwise
                scale = data["state_value"].abs().clamp_min(torch.finfo(data["state_value"].dtype).tiny)
                data["advantage"] = data["advantage"] / scale
        source = nonfinite_source(data, ESTIMATED)
    if source is not None:
        raise FloatingPointError(f"iteration {iteration}: the batch's {source!r} is not finite (before the loss)")
    flat = data.reshape(-1)
    if cfg.agent.name == "ppo":
        schedule = [torch.randperm(flat.numel()).chunk(cfg.agent.minibatches) for _ in range(cfg.agent.epochs)]
        batches = [flat[idx] for epoch in schedule for idx in epoch]
    else:
        batches = [flat] * cfg.agent.updates_per_batch
    params = list(loss_module.parameters())
    for batch in batches:
        _step(loss_module, optim, params, batch, cfg.optim.max_grad_norm, iteration)


def _make_logger(cfg: DictConfig, out_dir: Path, resumed_episodes: int | None = None):
    """TorchRL's logger of ``logger.backend`` under ``out_dir/train``. Resuming at
    ``resumed_episodes``, the CSV log first loses its rows of later episodes (logged
    between the checkpoint and the kill, and logged again by the resumed run)."""
    backend = cfg.logger.backend
    if backend == "none":
        return None
    from torchrl.record.loggers import get_logger

    logger = get_logger(backend, logger_name=str(out_dir), experiment_name="train")
    if backend == "csv" and resumed_episodes is not None:  # the CSV files open on their first row
        for path in (Path(logger.experiment.log_dir) / "scalars").glob("*.csv"):
            rows = path.read_text().splitlines(keepends=True)
            kept = [row for row in rows if int(row.split(",", 1)[0]) <= resumed_episodes]
            atomic_write_bytes(path, "".join(kept).encode())
    return logger


def _restored_curve(state: dict) -> Curve:
    curve = Curve(**state["curve"])
    curve.earlier_seconds = state["train_seconds"]
    return curve


def train_batched(cfg: DictConfig, flow: FlowConfig, out_dir: Path, progress: bool = True):
    """A2C / PPO / hybrid: TorchRL's Collector over one batched env. With
    ``train.resume`` it continues from ``out_dir``'s checkpoint (see the module doc)."""
    started = time.perf_counter()
    path = out_dir / "checkpoint.pt"
    state = resume_checkpoint(cfg, path)
    gamma = resolve_gamma(cfg, flow)
    base = SwimmerEnv(
        flow,
        num_envs=cfg.collector.num_envs,
        device=cfg.device,
        dtype=cfg.dtype,
        seed=int(cfg.seed),
        compile_flow=cfg.compile,
    )
    env = TransformedEnv(base, RewardSum())
    actor = build_actor(cfg, flow).to(env.device)
    value = build_value(cfg, flow, gamma, cache_dir=out_dir).to(env.device)
    loss_module = build_loss(cfg, actor, value, gamma)
    optim = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr)
    if state is not None and state["finished"]:
        log.info("%s is of a finished run: evaluating its actor without training", path)
        actor.load_state_dict(state["actor"])
        return actor, _restored_curve(state)
    frames_per_batch = cfg.collector.num_envs * cfg.collector.rollout_steps
    total_frames = math.ceil(cfg.train.episodes * flow.n_steps / frames_per_batch) * frames_per_batch
    collector = Collector(
        env,
        actor,
        frames_per_batch=frames_per_batch,
        total_frames=total_frames,
        auto_register_policy_transforms=False,
    )
    if state is None:
        curve, episodes, iteration = Curve(), 0, 0
        if cfg.collector.desynchronize:  # after the collector's own reset
            base.desynchronize()
    else:
        curve, episodes, iteration = _restored_curve(state), state["episodes"], state["iteration"]
        actor.load_state_dict(state["actor"])
        loss_module.load_state_dict(state["loss"])
        optim.load_state_dict(state["optim"])
        collector.load_state_dict(state["collector"])
        # Collector.state_dict leaves out the tensordict carried to the next step.
        collector._carrier = state["carrier"].to(env.device)
        base.load_state_dict(state["env"])
        torch.set_rng_state(state["torch_rng"])
    config = training_config(cfg)

    def checkpoint(finished: bool) -> None:
        save_checkpoint(
            path,
            actor=actor.state_dict(),
            loss=loss_module.state_dict(),
            optim=optim.state_dict(),
            torch_rng=torch.get_rng_state(),
            curve=curve.__dict__,
            iteration=iteration,
            episodes=episodes,
            finished=finished,
            env=base.state_dict(),
            collector=collector.state_dict(),
            carrier=collector._carrier.clone(),
            config=config,
            train_seconds=curve.earlier_seconds + time.perf_counter() - started,
        )

    resumed_at = iteration
    logger = _make_logger(cfg, out_dir, None if state is None else episodes)

    def budget_used(iteration: int) -> int:
        """The budget spent after ``iteration``, in episodes' worth of env steps."""
        return min(iteration * frames_per_batch // flow.n_steps, cfg.train.episodes)

    bar = tqdm(
        total=cfg.train.episodes, initial=budget_used(iteration), desc="training", unit="ep", disable=not progress
    )
    for iteration, data in enumerate(collector, start=resumed_at + 1):
        done = whole_episodes(data, flow)
        returns = data["next", "episode_reward"].squeeze(-1)[done]
        episodes += int(done.sum())
        if returns.numel():
            curve.episodes.append(episodes)
            curve.mean_return.append(returns.mean().item())
            bar.set_postfix(episodes=episodes, mean_return=f"{curve.mean_return[-1]:.4f}")
            if logger is not None:
                logger.log_scalar("mean_return", curve.mean_return[-1], step=episodes)
        log.info("iteration %d: %d episodes, mean action %.4f", iteration, episodes, data["action"].mean().item())
        _optimise(loss_module, optim, data, cfg, iteration)
        collector.update_policy_weights_()
        bar.update(budget_used(iteration) - bar.n)
        if iteration % cfg.train.checkpoint_every == 0:
            checkpoint(finished=False)
    bar.close()
    checkpoint(finished=True)
    collector.shutdown()
    return actor, curve


def plot_curve(curve: Curve, path: Path, title: str) -> None:
    """The learning curve as a PNG (a matplotlib ``Figure`` of its own: no pyplot, no
    global backend)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4), layout="tight")
    ax = fig.subplots()
    ax.plot(curve.episodes, curve.mean_return, marker=".", label="training episodes (stochastic policy)")
    ax.set_xlabel("training episodes")
    ax.set_ylabel("mean return (undiscounted sum of step rewards)")
    ax.set_title(title)
    ax.legend()
    if not curve.episodes:
        message = "no whole training episode yet\n(collector.desynchronize cuts each env's first one)"
        ax.text(0.5, 0.5, message, transform=ax.transAxes, ha="center", va="center")
    save_png(fig, path)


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
    train_seconds = time.perf_counter() - start + (curve.earlier_seconds if actor is not None else 0.0)
    atomic_write_bytes(out_dir / "resolved_config.yaml", OmegaConf.to_yaml(cfg).encode())
    policy = build_eval_policy(cfg, flow, actor, cache_dir=out_dir)
    extra = {"train_seconds": train_seconds} if actor is not None else {}
    evaluate = evaluate_learners if cfg.agent.name == "ap_paper" else evaluate_policy
    return evaluate(cfg, flow, policy, out_dir, progress, **extra)


main = hydra_main(run, "train")

if __name__ == "__main__":
    main()
