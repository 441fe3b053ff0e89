"""The policies of a trained job and their evaluation episodes, for the figures that
show a job (Figs. return, short, pen_n_sep).

A job's directory holds ``resolved_config.yaml`` and ``checkpoint.pt`` (``pirl.train``'s
outputs). From them come the ``evaluate`` configs (composed with
:func:`pirl.schema.compose_config`) of its actor-physicist, of prescribed control and of
the hybrid, on the job's own flow, seed and dtype; their recorded episodes are cached
under ``<out_dir>/data/rollouts/``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from pirl.agents import check_run, make_agent
from pirl.agents.evaluation import evaluation_trajectories
from pirl.physics.config import FlowConfig
from pirl.report.cache import cache_key, cached, stamp
from pirl.schema import compose_config, flow_from, override_value

#: label → (distance |s(t_k)| [episodes, K+1], reward r_k [episodes, K]) of each policy.
Rollouts = dict[str, dict[str, np.ndarray]]


def _leaf_overrides(node: DictConfig, prefix: str, skip: Sequence[str] = ()) -> list[str]:
    """``prefix.key=value`` for every leaf of ``node`` (lists are leaves), except ``skip``."""
    out = []
    for key, value in OmegaConf.to_container(node, resolve=True).items():
        if key in skip:
            continue
        if isinstance(value, dict):
            out += _leaf_overrides(node[key], f"{prefix}.{key}")
        else:
            out.append(f"{prefix}.{key}={override_value(value)}")
    return out


def job_configs(job: Path, phi: float | None, labels: Sequence[str]) -> tuple[dict[str, DictConfig], float]:
    """The evaluation configs of the job's actor-physicist (``AP``, always) and of those
    of ``labels`` among prescribed control (``PC``) and the ``hybrid`` at the gain φ
    (default: the job's physicist's), with the job's flow, seed and dtype; and that φ."""
    job = Path(job)
    trained = OmegaConf.load(job / "resolved_config.yaml")
    checkpoint = f"agent.checkpoint={override_value(str((job / 'checkpoint.pt').resolve()))}"
    common = [
        f"flow={trained.flow.name}",
        *_leaf_overrides(trained.flow, "flow", skip=["name"]),
        f"seed={trained.seed}",
        f"dtype={trained.dtype}",
    ]
    baseline = [f"baseline={trained.baseline.name}", *_leaf_overrides(trained.baseline, "baseline", skip=["name"])]
    agent = [f"agent={trained.agent.name}", *_leaf_overrides(trained.agent, "agent", skip=["name", "checkpoint"])]
    configs = {"AP": compose_config("evaluate", [*common, *agent, checkpoint, *baseline])}
    if phi is None:
        phi = make_agent(configs["AP"], flow_from(configs["AP"])).baseline.phi
    others = {
        "PC": ["agent=pc", f"agent.phi={phi!r}"],
        "hybrid": [
            "agent=hybrid",
            *_leaf_overrides(trained.agent.actor, "agent.actor"),
            checkpoint,
            *baseline,
            f"baseline.phi={phi!r}",
        ],
    }
    configs |= {label: compose_config("evaluate", common + others[label]) for label in labels if label != "AP"}
    return configs, phi


def rollout(out_dir: Path, cfg: DictConfig, job: Path, episodes: int) -> dict[str, np.ndarray]:
    """``episodes`` evaluation episodes of the policy of ``cfg`` (env seeded as
    ``pirl.evaluate`` seeds it, so every policy sees the same noise), cached:
    ``distance`` |s(t_k)| [episodes, K+1] and ``reward`` r_k [episodes, K]."""
    flow = flow_from(cfg)
    checkpoint = cfg.agent.get("checkpoint")
    key = cache_key(
        cfg=OmegaConf.to_container(cfg, resolve=True),
        episodes=episodes,
        checkpoint=checkpoint and stamp(Path(checkpoint)),
    )
    path = (
        out_dir
        / "data"
        / "rollouts"
        / f"{flow.name}-{cfg.agent.name}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"
    )

    def simulate() -> dict[str, np.ndarray]:
        agent = check_run(cfg, flow, training=False)
        torch.manual_seed(int(cfg.seed))
        paths = evaluation_trajectories(cfg, flow, agent.policy(cache_dir=Path(job)), episodes)
        return {"distance": paths.distance.numpy(), "reward": paths.reward.numpy()}

    return cached(path, key, simulate)


def job_rollouts(
    out_dir: Path, job: Path, phi: float | None, episodes: int, labels: Sequence[str]
) -> tuple[Rollouts, FlowConfig, float]:
    """``episodes`` rollouts of each of ``labels`` (from ``AP``, ``PC``, ``hybrid``) of one
    job (:func:`job_configs`), the job's flow and φ."""
    configs, phi = job_configs(job, phi, labels)
    rollouts = {label: rollout(out_dir, cfg, job, episodes) for label, cfg in configs.items()}
    return rollouts, flow_from(configs["AP"]), phi
