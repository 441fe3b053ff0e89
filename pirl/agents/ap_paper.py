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
gain) and ``curve.csv`` (the learners' mean return and mean gain, each episode); per
learner ``learners/<i>/checkpoint.pt`` (learner i as the single actor that
``pirl.evaluate agent=ap_paper agent.checkpoint=<it>`` loads),
``learners/<i>/curve.csv`` (its own return and mean gain, each episode) and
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
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ValueEstimators
from torchrl.objectives.value.functional import td0_advantage_estimate
from tqdm.auto import tqdm

from pirl.agents.base import Agent, AgentConfig, Trained, register_agent
from pirl.agents.evaluation import evaluate_policy
from pirl.agents.run_log import RunLog
from pirl.checkpoint import resume_checkpoint, trained_checkpoint, training_config
from pirl.curve import LearningCurve
from pirl.envs.swimmer import SwimmerEnv, resolve_dtype
from pirl.io import save_checkpoint
from pirl.modules.actor import LearnerPool, gain_actor, learner_actor
from pirl.objectives import ActorPhysicistLoss
from pirl.physics.config import ACTION_BOUND
from pirl.validation import check_int, check_layers, check_real

log = logging.getLogger(__name__)

#: What the loss reads of each step (with the advantage).
_STEP_KEYS = ("observation", "time", "action")


@dataclass
class APPaperAgentConfig(AgentConfig):
    """The authors' actor-physicist: one env per learner, actor 3×32 ReLU on the raw
    observation, Adam at ``lr``, one update per env step over the episode so far,
    advantage r + V(s') − V(s) with the physicist at a fixed φ.

    ``learners`` independent learners (the seeds) train per physicist gain of
    ``phis`` (null: ``[baseline.phi]``), all in one process."""

    name: str = "ap_paper"
    #: the actor's hidden layers (ReLU)
    hidden: list[int] = field(default_factory=lambda: [32, 32, 32])
    #: Adam's learning rate
    lr: float = 1e-5
    #: path of a checkpoint to load a learner from (``pirl.evaluate``)
    checkpoint: str | None = None
    #: independent learners per physicist gain
    learners: int = 1
    #: the physicists' gains, one group of ``learners`` learners each; null: [baseline.phi]
    phis: list[float] | None = None

    def validate(self, prefix: str = "agent") -> APPaperAgentConfig:
        check_layers(f"{prefix}.hidden", self.hidden)
        check_real(f"{prefix}.lr", self.lr, low=0.0, high=1.0, low_open=True)
        check_int(f"{prefix}.learners", self.learners, low=1, high=100_000)
        if self.phis is not None:
            if not self.phis:
                raise ValueError(f"{prefix}.phis must be null or a non-empty list of gains, got []")
            for j, phi in enumerate(self.phis):
                check_real(f"{prefix}.phis[{j}]", phi, low=0.0, high=ACTION_BOUND)
        return super().validate(prefix)


@dataclass
class LearnerCurves:
    """Each learner's training return (paper metric, stochastic policy) and mean gain, each episode."""

    episodes: list[int] = field(default_factory=list)
    #: per episode, the return of each learner
    returns: list[list[float]] = field(default_factory=list)
    #: per episode, each learner's mean gain over its steps
    gains: list[list[float]] = field(default_factory=list)

    def curve(self, learner: int | None = None, phi: float | None = None) -> LearningCurve:
        """Learner ``learner``'s :class:`LearningCurve` (None: the mean over learners)."""
        curve = LearningCurve()

        def pick(row: list[float]) -> float:
            return sum(row) / len(row) if learner is None else row[learner]

        for episode, returns, gains in zip(self.episodes, self.returns, self.gains, strict=True):
            curve.append(
                iteration=episode,
                env_steps=episode * len(returns),
                episodes=episode,
                mean_return=pick(returns),
                mean_gain=pick(gains),
                physicist_phi=math.nan if phi is None else phi,
            )
        return curve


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


@register_agent
class APPaper(Agent):
    """The authors' loop, ``L`` learners at once (see the module doc)."""

    config_class = APPaperAgentConfig
    learns = True
    baselines = ("physicist",)
    baselines_reason = "needs the physicist's advantage"
    needs_gain_actions = True
    loss_options = frozenset({"entropy_coeff"})
    loss_options_reason = "its advantage is the authors' r + V(s') - V(s), the physicist at the flow's nu"

    def gains(self) -> list[float]:
        """The physicist's gain of each learner: every gain of ``agent.phis`` (null:
        ``[baseline.phi]``) repeated ``agent.learners`` times."""
        agent = self.cfg.agent
        phis = [self.baseline.phi] if agent.phis is None else [float(phi) for phi in agent.phis]
        return [phi for phi in phis for _ in range(agent.learners)]

    @property
    def phi(self) -> float | list[float]:
        """The gain of the learners, or the list of their gains when there are several."""
        phis = list(dict.fromkeys(self.gains()))
        return phis[0] if len(phis) == 1 else phis

    def reference_gain(self) -> float | None:
        phi = self.phi
        return None if isinstance(phi, list) else phi

    def build_actor(self, learners: int | None = None, return_log_prob: bool = False):
        """The paper's actor (3 hidden layers of 32, ReLU, on the raw observation, no time);
        ``learners=L`` makes L independent ones in one module.

        Its exploration scale is fixed (a gain std of 0.5): learned, the loss over the
        episode so far drove the TanhNormal's scale to its floor (1e-4) and its loc into
        the tanh's saturation (a gain of ±5, where no sample carries a signal back) or to
        negative gains, in about half of the learners (docs/ap_paper.md)."""
        return gain_actor(
            self.flow,
            hidden=self.cfg.agent.hidden,
            activation="relu",
            observe_time=False,
            raw_inputs=True,
            learn_scale=False,
            learners=learners,
            return_log_prob=return_log_prob,
        ).to(resolve_dtype(self.cfg.dtype))

    def build_loss(self, actor, value) -> ActorPhysicistLoss:
        """The authors' TD(0) advantage r + V(s') − V(s) (γ = 1 in the TD error) and the
        loss per element: :meth:`train` averages it per learner."""
        entropy = float(self.cfg.loss.entropy_coeff)
        loss = ActorPhysicistLoss(
            actor, value, reduction="none", entropy_bonus=entropy > 0, entropy_coeff=entropy, functional=False
        )
        loss.make_value_estimator(ValueEstimators.TD0, gamma=1.0)
        return loss

    def policy(self, trained=None, cache_dir=None):
        """The learners pooled after training (env j acting with learner j mod L), or the
        one learner of ``agent.checkpoint``."""
        if trained is not None:
            return LearnerPool(trained)
        actor, state = self.build_actor(), trained_checkpoint(self.cfg)
        if "learners" not in state:  # a learner's own checkpoint
            actor.load_state_dict(state["actor"])
            return actor
        if state["learners"] != 1:
            raise ValueError(
                f"{self.cfg.agent.checkpoint} holds {state['learners']} ap_paper learners: "
                "evaluate one of them, agent.checkpoint=<run dir>/learners/<i>/checkpoint.pt"
            )
        learners = self.build_actor(learners=1)
        learners.load_state_dict(state["actor"])
        return learner_actor(learners, 0, actor)

    def train(self, out_dir: Path, progress: bool = True) -> Trained:
        """Train the ``L`` learners (see the module doc); return their actor (one
        ``gain_actor(..., learners=L)``) and their mean curve. With ``train.resume`` it
        continues from the last episode ``out_dir``'s checkpoint holds, bit for bit on
        the CPU (as :mod:`pirl.train` describes)."""
        cfg, flow = self.cfg, self.flow
        started = time.perf_counter()
        path = out_dir / "checkpoint.pt"
        state = resume_checkpoint(cfg, path)
        gains = self.gains()
        n = len(gains)
        env = SwimmerEnv(
            flow, num_envs=n, device=cfg.device, dtype=cfg.dtype, seed=int(cfg.seed), compile_flow=cfg.compile
        )
        env.check_actions = False  # a TanhNormal actor; a non-finite step reaches _learner_means' check
        actor = self.build_actor(learners=n).to(env.device)
        value = self.baseline.value(flow.gamma, cache_dir=out_dir, phi=gains).to(env.device)
        loss_module = self.build_loss(actor, value)
        optim = torch.optim.Adam(loss_module.parameters(), lr=cfg.agent.lr, fused=True)
        curves, done, earlier_seconds = LearnerCurves(), 0, 0.0
        if state is not None:
            actor.load_state_dict(state["actor"])
            curves, done = LearnerCurves(**state["curve"]), state["episodes"]
            earlier_seconds = state["train_seconds"]
            if state["finished"]:
                log.info("%s is of a finished run: evaluating its learners without training", path)
                return Trained(actor, curves.curve(phi=self.reference_gain()), earlier_seconds)
            loss_module.load_state_dict(state["loss"])
            optim.load_state_dict(state["optim"])
            env.load_state_dict(state["env"])
            torch.set_rng_state(state["torch_rng"])
        config = training_config(cfg)

        def seconds() -> float:
            return earlier_seconds + time.perf_counter() - started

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
                train_seconds=seconds(),
                learners=n,
                phis=gains,
            )
            curves.curve(phi=self.reference_gain()).write(out_dir)

        run_log = RunLog(cfg, out_dir, None if state is None else done)
        steps = None  # the episode so far, [n_steps, L], allocated at the first step
        bar = tqdm(total=cfg.train.episodes, initial=done, desc="training", unit="ep", disable=not progress)
        for episode in range(done + 1, cfg.train.episodes + 1):
            td = env.reset()
            with torch.no_grad():
                state_value = value(td)["state_value"]
            alive = torch.ones(n, dtype=torch.bool, device=env.device)
            total = torch.zeros(n, dtype=torch.float64, device=env.device)
            gain_sum = torch.zeros(n, dtype=torch.float64, device=env.device)
            taken = torch.zeros(n, dtype=torch.int64, device=env.device)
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
                gain_sum += torch.where(alive, td.get("action").squeeze(-1), 0.0)
                taken += alive
                alive = alive & ~after.get("done").squeeze(-1)
                if not alive.any():
                    break
                td, state_value = td_next, next_value
            returns = total.tolist()
            curves.episodes.append(episode)
            curves.returns.append(returns)
            curves.gains.append((gain_sum / taken).tolist())
            mean_return = sum(returns) / n
            bar.set_postfix(mean_return=f"{mean_return:.4f}")
            bar.update(1)
            log.info("episode %d: mean return %.4f over %d learners", episode, mean_return, n)
            if run_log.due(episode):
                run_log.update(curves.curve())
            if episode % cfg.train.checkpoint_every == 0:
                checkpoint(episode, finished=False)
        bar.close()
        run_log.update(curves.curve(), final=True)
        checkpoint(cfg.train.episodes, finished=True)
        for i in range(n):
            single = learner_actor(actor, i, self.build_actor())
            learner_dir = out_dir / "learners" / str(i)
            save_checkpoint(
                learner_dir / "checkpoint.pt",
                actor=single.state_dict(),
                iteration=cfg.train.episodes,
                config=self._learner_config(config, gains, i),
                **self._identity(gains, i),
            )
            curves.curve(i, phi=gains[i]).write(learner_dir)
        return Trained(actor, curves.curve(phi=self.reference_gain()), seconds())

    def _learner_config(self, config: dict, gains: list[float], i: int) -> dict:
        """The run's config as learner ``i``'s alone: one learner at its gain, its own seed
        (what ``pirl.evaluate agent.checkpoint=learners/<i>/checkpoint.pt`` evaluates under)."""
        own = {"agent.learners": 1, "agent.phis": None, "baseline.phi": gains[i], "seed": int(self.cfg.seed) + i}
        return config | own

    def _identity(self, gains: list[float], i: int) -> dict:
        """What names learner ``i`` in its files."""
        cfg = self.cfg
        return {"learner": i, "phi": gains[i], "seed": i % cfg.agent.learners, "learner_seed": int(cfg.seed) + i}

    def evaluate(self, policy, out_dir: Path, progress: bool = True, **extra) -> dict:
        """Without training (``agent.checkpoint``): the one learner. After it: every learner
        into ``learners/<i>/eval.json`` and all of them pooled into ``eval.json`` (see the
        module doc); return the pooled result."""
        cfg, flow = self.cfg, self.flow
        if not isinstance(policy, LearnerPool):
            return super().evaluate(policy, out_dir, progress, **extra)
        gains = self.gains()
        n = len(gains)
        for i in range(n):
            single = learner_actor(policy.actor, i, self.build_actor())
            own = OmegaConf.merge(cfg, {"seed": int(cfg.seed) + i})
            evaluate_policy(own, flow, single, out_dir / "learners" / str(i), progress, **self._identity(gains, i))
        episodes = n * cfg.eval.episodes
        num_envs = n * max(1, min(cfg.eval.num_envs, episodes) // n)  # a multiple of n: learner j mod n
        pooled = OmegaConf.merge(cfg, {"eval": {"episodes": episodes, "num_envs": num_envs}})
        return evaluate_policy(pooled, flow, policy, out_dir, progress, phi=self.phi, learners=n, **extra)
