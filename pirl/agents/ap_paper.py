r"""The authors' actor-physicist (``agent=ap_paper``), many independent learners at once.

Per learner, the algorithm of the paper's code: one env; after every env step, one
Adam update of the actor on the episode so far, the loss being the mean over the
episode's steps of :math:`−\log π(a_k|s_k)\,A_k` with the TD(0) advantage
:math:`A_k = r_k + V_φ(s_{k+1}) − V_φ(s_k)` (no γ in the TD error; the physicist
discounted at the flow's ν) of the physicist at a fixed φ.

Here ``L = len(agent.phis) × agent.learners`` such learners train in one process:
learner i acts on env i of one ``SwimmerEnv(num_envs=L)``, with its own actor (one
``gain_actor(..., learners=L)``, a :class:`~pirl.modules.actor.StackedMLP` inside) and
the physicist at its own gain (one :class:`~pirl.modules.PhysicistValue` with a φ per
env). Learner i has the gain ``phis[i // learners]`` and the seed index
``i % learners``. The loss of a step is the sum over the learners of each one's own
mean over its episode so far, so learner i's gradient is that of its own loss, and
one Adam over the stacked parameters (Adam is elementwise) is L independent Adams.
The advantage is computed once per step, from the physicist's value of the new state
(the value of the old one is the previous step's): the physicist is fixed, so each
step's advantage is final. All envs share the horizon: the episodes run in step.

Early termination (|s| > ``flow.max_separation``). A learner alone ends its episode
there and starts the next. Here the others go on, so a learner whose env terminated
is masked out for the rest of the episode: its loss (hence its gradient) is zero and
its env's later steps (the env restarts) count neither in its data nor in its return.
Its Adam still applies its momentum on those steps (the stacked parameters share one
step counter), which a learner alone would not do; terminations are rare at the
default ``max_separation``.

Outputs, in the run directory: ``checkpoint.pt`` (all learners: their stacked actor,
the loss, the optimiser, the curves, ``learners`` = L and ``phis``, each learner's
gain); per learner ``learners/<i>/checkpoint.pt`` (learner i as the single actor that
``pirl.evaluate agent=ap_paper agent.checkpoint=<it>`` loads) and
``learners/<i>/eval.json`` (:func:`pirl.agents.evaluation.evaluate_policy` of its deterministic
policy, with ``phi`` its gain, ``seed`` its index in its gain's group, ``learner`` = i
and ``learner_seed`` = ``seed + i``: learner i is evaluated on its own noise, as
``pirl.evaluate seed=<learner_seed>`` evaluates it); and ``eval.json``, the same
contract over the pooled episodes of all learners (``eval.episodes`` per learner,
env j of the pooled evaluation acting with learner j mod L), with ``phi`` the list
of the gains when there are several and ``learners`` = L. With one learner, that is
the single-learner run of before (and its ``checkpoint.pt`` still loads in
``pirl.evaluate``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor
from torchrl.objectives.value.functional import td0_advantage_estimate
from tqdm.auto import tqdm

from pirl.agents.builders import baseline_phi, build_actor, build_loss, build_value
from pirl.agents.evaluation import evaluate_policy
from pirl.checkpoint import resume_checkpoint, training_config
from pirl.envs.swimmer import SwimmerEnv
from pirl.io import save_checkpoint
from pirl.modules.actor import LearnerPool, learner_actor
from pirl.physics.config import FlowConfig

log = logging.getLogger(__name__)

#: What the loss reads of each step (with the advantage).
_STEP_KEYS = ("observation", "time", "action")


@dataclass
class LearnerCurves:
    """Training returns (paper metric, stochastic policy) of every learner, each episode."""

    episodes: list[int] = field(default_factory=list)
    #: the mean over learners (what ``learning_curve.png`` draws)
    mean_return: list[float] = field(default_factory=list)
    #: per episode, the return of each learner
    returns: list[list[float]] = field(default_factory=list)
    #: training seconds of the earlier sessions of a resumed run
    earlier_seconds: float = 0.0


def learner_gains(cfg: DictConfig, flow: FlowConfig) -> list[float]:
    """The physicist's gain of each learner: every gain of ``agent.phis`` (null:
    ``[baseline.phi]``) repeated ``agent.learners`` times."""
    phis = [baseline_phi(cfg, flow)] if cfg.agent.phis is None else [float(phi) for phi in cfg.agent.phis]
    return [phi for phi in phis for _ in range(cfg.agent.learners)]


def _learner_means(losses: TensorDict, alive: torch.Tensor, steps: int) -> torch.Tensor:
    """Σ over learners still in their episode of their mean loss over its ``steps``
    steps (each ``loss_*`` entry of shape [steps, L]); a non-finite loss raises."""
    total = 0.0
    for key, value in losses.items():
        if key.startswith("loss_"):
            per_learner = torch.where(alive, value.sum(0), 0.0)
            if not torch.isfinite(per_learner).all():
                bad = (~torch.isfinite(per_learner)).nonzero().flatten().tolist()
                raise FloatingPointError(f"{key} of learners {bad} is not finite: a non-finite loss reached Adam")
            total = total + per_learner.sum() / steps
    return total


def train_ap_paper(cfg: DictConfig, flow: FlowConfig, out_dir: Path, progress: bool = True):
    """Train the ``L`` learners (see the module doc); return their actor (one
    ``gain_actor(..., learners=L)``) and their :class:`LearnerCurves`. With
    ``train.resume`` it continues from the last episode ``out_dir``'s checkpoint
    holds, bit for bit on the CPU (as :mod:`pirl.train` describes)."""
    started = time.perf_counter()
    path = out_dir / "checkpoint.pt"
    state = resume_checkpoint(cfg, path)
    gains = learner_gains(cfg, flow)
    n = len(gains)
    env = SwimmerEnv(flow, num_envs=n, device=cfg.device, dtype=cfg.dtype, seed=int(cfg.seed), compile_flow=cfg.compile)
    actor = build_actor(cfg, flow, learners=n).to(env.device)
    value = build_value(cfg, flow, gamma=flow.gamma, cache_dir=out_dir, phi=gains).to(env.device)
    loss_module = build_loss(cfg, actor, value, gamma=flow.gamma)
    optim = torch.optim.Adam(loss_module.parameters(), lr=cfg.agent.lr, fused=True)
    curves, done = LearnerCurves(), 0
    if state is not None:
        actor.load_state_dict(state["actor"])
        curves, done = LearnerCurves(**state["curve"]), state["episodes"]
        curves.earlier_seconds = state["train_seconds"]
        if state["finished"]:
            log.info("%s is of a finished run: evaluating its learners without training", path)
            return actor, curves
        loss_module.load_state_dict(state["loss"])
        optim.load_state_dict(state["optim"])
        env.load_state_dict(state["env"])
        torch.set_rng_state(state["torch_rng"])
    config = training_config(cfg)

    def checkpoint(episode: int, finished: bool) -> None:
        save_checkpoint(
            path,
            actor=actor.state_dict(),
            loss=loss_module.state_dict(),
            optim=optim.state_dict(),
            iteration=episode,
            episodes=episode,
            finished=finished,
            curve=curves.__dict__,
            torch_rng=torch.get_rng_state(),
            env=env.state_dict(),
            config=config,
            train_seconds=curves.earlier_seconds + time.perf_counter() - started,
            learners=n,
            phis=gains,
        )

    steps = None  # the episode so far, [n_steps, L], allocated at the first step
    bar = tqdm(total=cfg.train.episodes, initial=done, desc="training", unit="ep", disable=not progress)
    for episode in range(done + 1, cfg.train.episodes + 1):
        td = env.reset()
        with torch.no_grad():
            state_value = value(td)["state_value"]
        alive = torch.ones(n, dtype=torch.bool, device=env.device)
        total = torch.zeros(n, dtype=torch.float64, device=env.device)
        for k in range(flow.n_steps):
            with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
                td = actor(td)
            td, td_next = env.step_and_maybe_reset(td)
            after = td.get("next")
            with torch.no_grad():  # the physicist is fixed: each step's advantage is final
                next_value = value(after)["state_value"]
            reward, terminated = after.get("reward"), after.get("terminated")
            advantage = td0_advantage_estimate(1.0, state_value, next_value, reward, after.get("done"), terminated)
            if steps is None:
                steps = td.select(*_STEP_KEYS).expand(flow.n_steps, n).clone()
                steps.set("advantage", advantage.new_zeros((flow.n_steps, *advantage.shape)))
            for key in _STEP_KEYS:
                steps.get(key)[k] = td.get(key)
            steps.get("advantage")[k] = advantage
            optim.zero_grad()
            _learner_means(loss_module(steps[: k + 1]), alive, k + 1).backward()
            optim.step()
            total += torch.where(alive, reward.squeeze(-1), 0.0)
            alive = alive & ~after.get("done").squeeze(-1)
            if not alive.any():
                break
            td, state_value = td_next, next_value
        returns = total.tolist()
        curves.episodes.append(episode)
        curves.returns.append(returns)
        curves.mean_return.append(sum(returns) / n)
        bar.set_postfix(mean_return=f"{curves.mean_return[-1]:.4f}")
        bar.update(1)
        log.info("episode %d: mean return %.4f over %d learners", episode, curves.mean_return[-1], n)
        if episode % cfg.train.checkpoint_every == 0:
            checkpoint(episode, finished=False)
    bar.close()
    checkpoint(cfg.train.episodes, finished=True)
    for i in range(n):
        single = learner_actor(actor, i, build_actor(cfg, flow))
        save_checkpoint(
            out_dir / "learners" / str(i) / "checkpoint.pt",
            actor=single.state_dict(),
            iteration=cfg.train.episodes,
            curve={"episodes": curves.episodes, "mean_return": [r[i] for r in curves.returns]},
            **_identity(cfg, gains, i),
        )
    return actor, curves


def _identity(cfg: DictConfig, gains: list[float], i: int) -> dict:
    """What names learner ``i`` in its files."""
    return {"learner": i, "phi": gains[i], "seed": i % cfg.agent.learners, "learner_seed": int(cfg.seed) + i}


def evaluate_learners(
    cfg: DictConfig, flow: FlowConfig, actor: ProbabilisticActor, out_dir: Path, progress: bool = True, **extra
) -> dict:
    """Evaluate every learner of ``actor`` into ``learners/<i>/eval.json`` and all of
    them pooled into ``eval.json`` (see the module doc); return the pooled result."""
    gains = learner_gains(cfg, flow)
    n = len(gains)
    for i in range(n):
        single = learner_actor(actor, i, build_actor(cfg, flow))
        own = OmegaConf.merge(cfg, {"seed": int(cfg.seed) + i})
        evaluate_policy(own, flow, single, out_dir / "learners" / str(i), progress, **_identity(cfg, gains, i))
    episodes = n * cfg.eval.episodes
    num_envs = n * max(1, min(cfg.eval.num_envs, episodes) // n)  # a multiple of n: learner j mod n
    pooled = OmegaConf.merge(cfg, {"eval": {"episodes": episodes, "num_envs": num_envs}})
    phis = list(dict.fromkeys(gains))
    phi = phis[0] if len(phis) == 1 else phis
    return evaluate_policy(pooled, flow, LearnerPool(actor), out_dir, progress, phi=phi, learners=n, **extra)
