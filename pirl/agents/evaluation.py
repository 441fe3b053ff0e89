"""The evaluation of a run's agent: its env (seeded apart from training) and its
``eval.json``.

``eval.json`` (a contract other tools read) holds, for each of ``return_paper`` (the
paper's metric: the undiscounted sum of the step rewards) and ``return_discounted``
(Σ γ^k r_k, γ = e^{−νΔ}), the keys ``mean``, ``sem`` and ``median``; and
``episodes``, ``terminated_episodes``, ``flow``, ``agent``, ``baseline``, ``phi`` (the
prescribed gain, or the physicist baseline's), ``seed``; training adds ``train_seconds``.
"""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig
from torchrl.envs import EnvBase, TransformedEnv

from pirl.agents.builders import prescribed_gain
from pirl.envs.swimmer import SwimmerEnv
from pirl.envs.transforms import PreviousReward
from pirl.evaluation import episode_returns
from pirl.io import write_json
from pirl.physics.config import FlowConfig
from pirl.stats import summary

log = logging.getLogger(__name__)

#: Offset between the training and the evaluation seeds of one run.
EVAL_SEED_OFFSET = 1_000_003


def evaluation_env(cfg: DictConfig, flow: FlowConfig, policy, episodes: int) -> EnvBase:
    """The env ``policy`` is evaluated in over ``episodes`` episodes: ``min(episodes,
    eval.num_envs)`` envs seeded with ``seed + EVAL_SEED_OFFSET``, so a trained agent is
    never evaluated on its training noise, and the previous step's reward in the
    observation when the policy reads it (the hybrid)."""
    env = SwimmerEnv(
        flow,
        num_envs=min(episodes, cfg.eval.num_envs),
        device=cfg.device,
        dtype=cfg.dtype,
        seed=int(cfg.seed) + EVAL_SEED_OFFSET,
        compile_flow=cfg.compile,
    )
    return TransformedEnv(env, PreviousReward()) if "previous_reward" in policy.in_keys else env


def evaluate_policy(cfg: DictConfig, flow: FlowConfig, policy, out_dir: Path, progress: bool = True, **extra) -> dict:
    """Evaluate ``policy`` on ``cfg.eval.episodes`` episodes of :func:`evaluation_env`;
    write and return ``eval.json``."""
    env = evaluation_env(cfg, flow, policy, cfg.eval.episodes)
    returns = episode_returns(
        env, policy.to(env.device), cfg.eval.episodes, deterministic=cfg.eval.deterministic, progress=progress
    )
    result = {
        "return_paper": summary(returns.paper),
        "return_discounted": summary(returns.discounted),
        "episodes": int(returns.paper.numel()),
        "terminated_episodes": int(returns.terminated.sum()),
        "flow": flow.name,
        "agent": cfg.agent.name,
        "baseline": cfg.baseline.name,
        "phi": prescribed_gain(cfg, flow),
        "seed": int(cfg.seed),
        **extra,
    }
    write_json(out_dir / "eval.json", result)
    log.info("wrote %s", out_dir / "eval.json")
    return result
