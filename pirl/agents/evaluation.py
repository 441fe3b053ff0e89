"""The evaluation of a run's agent, the one path every caller takes (``pirl.train``,
``pirl.evaluate``, the ``ap_paper`` learners, the report's figures): its env, seeded
apart from training, and its ``eval.json``.

``eval.json`` (a contract other tools read) holds, for each of ``return_paper`` (the
paper's metric: the undiscounted sum of the step rewards), ``return_discounted``
(Σ γ^k r_k, γ = e^{−νΔ}) and ``return_paper_completed``, the keys ``mean``, ``sem``
and ``median`` (:func:`pirl.stats.summary` over the episodes); and ``episodes``,
``cut_episodes``, ``flow``, ``agent``, ``baseline``, ``phi`` (the prescribed gain, or
the physicist baseline's), ``seed``. Training adds ``train_seconds`` and, with
``eval.reference``, ``reference``: prescribed control at the run's gain on the same
evaluation episodes (the same noise), ``{"phi", "return_paper", "return_discounted",
"return_paper_completed", "cut_episodes"}``. ``agent=ap_paper`` adds its learners'
identity (see :mod:`pirl.agents.ap_paper`).

``cut_episodes`` counts the episodes cut at ``flow.max_separation`` (a policy that lost
the target). ``return_paper`` of a cut episode is the sum of its rewards until the cut;
``return_paper_completed`` adds the physicist's estimate of the rest,
V_φ(t_cut, s_cut) undiscounted at the run's gain ``phi`` (:func:`pirl.evaluation.completed_returns`),
and equals ``return_paper`` when no episode was cut; it is ``null`` where no physicist
values the gain (φ < 0, or V_φ overflowing over the horizon), which a warning names.
"""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig
from torchrl.envs import EnvBase, TransformedEnv

from pirl.envs.swimmer import SwimmerEnv
from pirl.envs.transforms import PreviousReward
from pirl.evaluation import EpisodeReturns, Trajectories, completed_returns, episode_returns, record_trajectories
from pirl.io import write_json
from pirl.modules.policies import prescribed_control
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


def evaluation_result(returns: EpisodeReturns, flow: FlowConfig, phi) -> dict:
    """The figures of ``eval.json`` of a policy's evaluation episodes, at the run's gain
    ``phi``: ``return_paper``, ``return_discounted``, ``return_paper_completed`` (each
    :func:`~pirl.stats.summary`), ``episodes``, ``cut_episodes``."""
    try:
        completed = summary(completed_returns(returns, flow, phi))
    except ValueError as error:  # the physicist's: it values no cut episode at this gain
        log.warning("return_paper_completed is null: %s", error)
        completed = None
    return {
        "return_paper": summary(returns.paper),
        "return_discounted": summary(returns.discounted),
        "return_paper_completed": completed,
        "episodes": int(returns.paper.numel()),
        "cut_episodes": int(returns.cut.sum()),
    }


def evaluation_returns(cfg: DictConfig, flow: FlowConfig, policy, phi, progress: bool = True) -> dict:
    """:func:`evaluation_result` of ``policy`` (of the gain ``phi``) over ``eval.episodes``
    episodes of :func:`evaluation_env`."""
    env = evaluation_env(cfg, flow, policy, cfg.eval.episodes)
    returns = episode_returns(
        env, policy.to(env.device), cfg.eval.episodes, deterministic=cfg.eval.deterministic, progress=progress
    )
    return evaluation_result(returns, flow, phi)


def evaluation_trajectories(cfg: DictConfig, flow: FlowConfig, policy, episodes: int) -> Trajectories:
    """The first ``episodes`` evaluation episodes of :func:`evaluation_returns`, recorded
    (the same env, seed and draws: the same returns)."""
    env = evaluation_env(cfg, flow, policy, episodes)
    return record_trajectories(env, policy.to(env.device), episodes, deterministic=cfg.eval.deterministic)


def reference_result(phi: float, result: dict) -> dict:
    """``eval.json``'s ``reference`` from prescribed control's :func:`evaluation_result` at ``phi``."""
    figures = ("return_paper", "return_discounted", "return_paper_completed", "cut_episodes")
    return {"phi": phi, **{key: result[key] for key in figures}}


def reference_returns(cfg: DictConfig, flow: FlowConfig, phi: float, progress: bool = True) -> dict:
    """Prescribed control at the gain ``phi`` over the run's evaluation episodes (the
    same noise as the agent's): ``eval.json``'s ``reference``."""
    return reference_result(phi, evaluation_returns(cfg, flow, prescribed_control(flow, phi), phi, progress))


def write_evaluation(cfg: DictConfig, flow: FlowConfig, result: dict, out_dir: Path, *, phi, **extra) -> dict:
    """Write and return ``eval.json``: the figures ``result`` (:func:`evaluation_result`)
    with the run's identity (``phi``: its gain, ``extra``: more keys)."""
    result = {
        **result,
        "flow": flow.name,
        "agent": cfg.agent.name,
        "baseline": cfg.baseline.name,
        "phi": phi,
        "seed": int(cfg.seed),
        **extra,
    }
    write_json(out_dir / "eval.json", result)
    log.info("wrote %s", out_dir / "eval.json")
    return result


def evaluate_policy(
    cfg: DictConfig, flow: FlowConfig, policy, out_dir: Path, progress: bool = True, *, phi, **extra
) -> dict:
    """Evaluate ``policy`` (:func:`evaluation_returns`); write and return ``eval.json``
    (``phi``: the run's gain, ``extra``: more keys)."""
    result = evaluation_returns(cfg, flow, policy, phi, progress)
    return write_evaluation(cfg, flow, result, out_dir, phi=phi, **extra)
