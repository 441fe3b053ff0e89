r"""The authors' actor-physicist (``agent=ap_paper``), their published update, many
independent learners at once.

Per learner, the loop of the authors' code (``RL_phi_agent``, ``train_batchelor_AP.py``):
one env; their actor (:func:`~pirl.modules.paper_actor.paper_actor`: 4 hidden ReLU layers
of 32 on the raw observation, mean and log-std each ``5·tanh(·/5)``, an unsquashed Normal
sample clipped to the ±5 action bound); after every env step one Adam step (lr 1e-5) on
the episode so far, with the TD(0) advantage :math:`A_k = r_k + V_φ(s_{k+1}) − V_φ(s_k)`
(no γ in the TD error, as theirs; the physicist at a fixed φ, discounted at the flow's
ν) and their loss, the mean over the k² pairs (i, j) of :math:`−\log N(a_i; μ_j, σ_j)
A_i` (their ``log_prob`` of [k, 1] actions under a batch of k Normals broadcasts to
[k, k]), computed from three running sums (:mod:`pirl.objectives.paper`); or, with
``agent.cross_terms=false``, the paper's Algorithm, the diagonal i = j alone. The
score is that of the unclipped sample, as theirs (their env took any gain).

Here ``L = len(agent.phis) × agent.learners`` such learners train in one process:
learner i acts on env i of one ``SwimmerEnv(num_envs=L)``, with its own MLP (one
:class:`~pirl.modules.actor.StackedMLP`; learner i initialised under the seed
``seed + i mod learners``, so its net starts as their ``PolicyNet`` of that seed) and the
physicist at its own gain. Learner i has the gain ``phis[i // learners]`` and the seed
index ``i % learners``. The update is one fixed-form step over the learners' stacked
data, kept learner-major: the MLP over the [L, k] states so far, the loss per learner,
their sum's gradient (learner i's is its own loss's), one fused Adam over the stacked
parameters (Adam is elementwise: L independent Adams). The advantage is computed once
per step from the physicist's value of the new state (the old one's is the previous
step's): the physicist is fixed, so each step's advantage and the running sums are final.
All envs share the horizon: the episodes run in step.

The cut at |s| > ``flow.max_separation`` (the authors' env has none) is a truncation:
the step's advantage bootstraps with the physicist's value of the cut state,
:math:`r_k + V_φ(s_{\rm cut}) − V_φ(s_k)`, as any other step's. A learner alone ends
its episode there and starts the next. Here the others go on, so a learner whose env
was cut is masked out for the rest of the episode: its loss (hence its gradient) is
zero, its env restarts and its later steps count neither in its data nor in its
return. Its Adam still applies its momentum on those steps (the stacked parameters
share one step counter), which a learner alone would not do; cuts are rare at the
default ``max_separation``.

The actions' normals are drawn from a generator of the run's own, seeded
``seed + ACTION_SEED_OFFSET`` (apart from the env's noise and the evaluation's).

Outputs, in the run directory: ``checkpoint.pt`` (all learners: their stacked actor,
the optimiser, the generators, the curves, ``learners`` = L and ``phis``, each learner's
gain) and ``curve.csv`` (the learners' mean return and mean gain, each episode); per
learner ``learners/<i>/checkpoint.pt`` (learner i as the single actor that
``pirl.evaluate agent=ap_paper agent.checkpoint=<it>`` loads),
``learners/<i>/curve.csv`` (its own return and mean gain, each episode) and
``learners/<i>/eval.json`` (:func:`pirl.agents.evaluation.evaluate_policy` of its deterministic
policy, the clipped mean, with ``phi`` its gain, ``seed`` its index in its gain's group,
``learner`` = i and ``learner_seed`` = ``seed + i``: learner i is evaluated on its own noise, as
``pirl.evaluate seed=<learner_seed>`` evaluates it); and ``eval.json``, the same
contract over the pooled episodes of all learners (``eval.episodes`` per learner,
env j of the pooled evaluation acting with learner j mod L), with ``phi`` the list
of the gains when there are several and ``learners`` = L. With one learner, that is
the single-learner run (and its ``checkpoint.pt`` still loads in ``pirl.evaluate``).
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
from tqdm.auto import tqdm

from pirl.agents.base import Agent, AgentConfig, Trained, register_agent
from pirl.agents.evaluation import evaluate_policy
from pirl.agents.run_log import RunLog
from pirl.checkpoint import resume_checkpoint, trained_checkpoint, training_config
from pirl.curve import LearningCurve
from pirl.envs.swimmer import SwimmerEnv, resolve_dtype
from pirl.io import save_checkpoint
from pirl.modules.actor import LearnerPool, StackedMLP, learner_actor
from pirl.modules.paper_actor import PaperNet, paper_actor
from pirl.objectives.paper import cross_score_loss, diagonal_score_loss, score_sums
from pirl.physics.config import ACTION_BOUND
from pirl.validation import check_int, check_layers, check_real

log = logging.getLogger(__name__)

#: Offset of the seed of the actions' normals from the run's seed (the env draws from ``seed``).
ACTION_SEED_OFFSET = 2_000_029


@dataclass
class APPaperAgentConfig(AgentConfig):
    """The authors' actor-physicist: one env per learner, their actor (4 hidden ReLU
    layers of 32 on the raw observation, an unsquashed Normal clipped to ±5), Adam at
    ``lr``, one update per env step over the episode so far with their cross-term loss,
    advantage r + V(s') − V(s) with the physicist at a fixed φ.

    ``learners`` independent learners (the seeds) train per physicist gain of
    ``phis`` (null: ``[baseline.phi]``), all in one process."""

    name: str = "ap_paper"
    #: the actor's hidden layers (ReLU); theirs: 4 of 32 (their num_layers = 3 counts those after the first)
    hidden: list[int] = field(default_factory=lambda: [32, 32, 32, 32])
    #: Adam's learning rate
    lr: float = 1e-5
    #: true: their code's loss (every action scored under every state's Normal); false: the paper's diagonal
    cross_terms: bool = True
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


class PaperUpdate:
    """The learners' update of one env step (see the module doc): the stacked MLP over the
    learner-major episode so far, each alive learner's loss, one fused Adam step.

    ``states`` [L, T/Δ, obs], ``samples`` and ``advantages`` [L, T/Δ] hold the episode;
    ``sums`` [L, 3] the running sums of the cross-term loss."""

    def __init__(self, mlp: StackedMLP, lr: float, cross_terms: bool, steps: int, obs_dim: int, device, dtype):
        self.mlp, self.cross_terms = mlp, cross_terms
        self.optim = torch.optim.Adam(mlp.parameters(), lr=lr, fused=True)
        n = mlp.learners
        self.states = torch.zeros((n, steps, obs_dim), device=device, dtype=dtype)
        self.samples = torch.zeros((n, steps), device=device, dtype=dtype)
        self.advantages = torch.zeros_like(self.samples)
        self.sums = torch.zeros((n, 3), device=device, dtype=torch.float64)

    def _loss(self, states, samples, advantages, sums, alive):
        """Each learner's loss over the episode so far (zero for one past its episode's end), [L]."""
        mean, log_std = (x.squeeze(-1) for x in PaperNet.heads(self.mlp.learner_major(states)))
        if self.cross_terms:
            per_learner = cross_score_loss(mean, log_std, sums)
        else:
            per_learner = diagonal_score_loss(mean, log_std, samples, advantages)
        return torch.where(alive, per_learner, 0.0)

    def start_episode(self) -> None:
        self.sums.zero_()

    @torch.no_grad()
    def act(self, observation: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Each learner's sample x ~ N(μ(s), σ(s)) at its env's ``observation`` [L, obs],
        and the gain acted, x clipped to ±5; both [L]."""
        mean, log_std = PaperNet.heads(self.mlp.learner_major(observation.unsqueeze(1)))
        noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        sample = (mean + log_std.exp() * noise).flatten()
        return sample, sample.clamp(-ACTION_BOUND, ACTION_BOUND)

    def record(self, k: int, observation, sample, advantage, alive) -> None:
        """Step ``k``'s data; a learner past its episode's end (not ``alive``) adds nothing."""
        advantage = torch.where(alive, advantage, 0.0)
        self.states[:, k] = observation
        self.samples[:, k] = sample
        self.advantages[:, k] = advantage
        self.sums += score_sums(advantage, sample)

    def step(self, k: int, alive: torch.Tensor, episode: int) -> None:
        """One Adam step on the ``k`` steps so far of every ``alive`` learner; a
        non-finite loss raises, naming the learners, before it reaches Adam."""
        per_learner = self._loss(self.states[:, :k], self.samples[:, :k], self.advantages[:, :k], self.sums, alive)
        if not torch.isfinite(per_learner).all():
            bad = (~torch.isfinite(per_learner)).nonzero().flatten().tolist()
            raise FloatingPointError(f"episode {episode}, step {k}: the loss of learners {bad} is not finite")
        self.optim.zero_grad(set_to_none=True)
        per_learner.sum().backward()
        self.optim.step()


@register_agent
class APPaper(Agent):
    """The authors' loop, ``L`` learners at once (see the module doc)."""

    config_class = APPaperAgentConfig
    learns = True
    baselines = ("physicist",)
    baselines_reason = "needs the physicist's advantage"
    needs_gain_actions = True
    loss_options = frozenset()
    loss_options_reason = "its loss and advantage are the authors' (agent.cross_terms chooses the loss)"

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

    def build_actor(self, learners: int | None = None):
        """The authors' actor (:func:`~pirl.modules.paper_actor.paper_actor`); ``learners=L``
        makes L independent ones in one module, learner i initialised under the seed
        ``seed + i mod agent.learners``."""
        seeds = None
        if learners is not None:
            seeds = [int(self.cfg.seed) + i % self.cfg.agent.learners for i in range(learners)]
        actor = paper_actor(self.flow, hidden=self.cfg.agent.hidden, learners=learners, seeds=seeds)
        return actor.to(resolve_dtype(self.cfg.dtype))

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
        ``paper_actor(..., learners=L)``) and their mean curve. With ``train.resume`` it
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
        env.check_actions = False  # gains clipped to ±5; a NaN one makes the loss NaN, which PaperUpdate.step refuses
        actor = self.build_actor(learners=n).to(env.device)
        mlp = actor.module[0].module.mlp
        value = self.baseline.value(flow.gamma, cache_dir=out_dir, phi=gains).to(env.device)
        obs_dim = flow.dim * len(flow.observe)
        update = PaperUpdate(
            mlp, cfg.agent.lr, cfg.agent.cross_terms, flow.n_steps, obs_dim, env.device, resolve_dtype(cfg.dtype)
        )
        generator = torch.Generator(device=env.device).manual_seed(int(cfg.seed) + ACTION_SEED_OFFSET)
        curves, done, earlier_seconds = LearnerCurves(), 0, 0.0
        if state is not None:
            actor.load_state_dict(state["actor"])
            curves, done = LearnerCurves(**state["curve"]), state["episodes"]
            earlier_seconds = state["train_seconds"]
            if state["finished"]:
                log.info("%s is of a finished run: evaluating its learners without training", path)
                return Trained(actor, curves.curve(phi=self.reference_gain()), earlier_seconds)
            update.optim.load_state_dict(state["optim"])
            env.load_state_dict(state["env"])
            generator.set_state(state["generator"])
        config = training_config(cfg)

        def seconds() -> float:
            return earlier_seconds + time.perf_counter() - started

        def checkpoint(episode: int, finished: bool) -> None:
            save_checkpoint(
                path,
                actor=actor.state_dict(),
                optim=update.optim.state_dict(),
                iteration=episode,
                episodes=episode,
                finished=finished,
                curve=curves.__dict__,
                generator=generator.get_state(),
                env=env.state_dict(),
                config=config,
                train_seconds=seconds(),
                learners=n,
                phis=gains,
            )
            curves.curve(phi=self.reference_gain()).write(out_dir)

        run_log = RunLog(cfg, out_dir, None if state is None else done)
        bar = tqdm(total=cfg.train.episodes, initial=done, desc="training", unit="ep", disable=not progress)
        for episode in range(done + 1, cfg.train.episodes + 1):
            returns, mean_gains = self._episode(env, value, update, generator, episode)
            curves.episodes.append(episode)
            curves.returns.append(returns)
            curves.gains.append(mean_gains)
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

    @staticmethod
    def _episode(env: SwimmerEnv, value, update: PaperUpdate, generator, episode: int):
        """One training episode of every learner, an update after each step; each
        learner's return and mean gain over its own steps."""
        n = env.num_envs
        td = env.reset()
        observation = td.get("observation")
        state_value = value.module(observation, td.get("time")).squeeze(-1)
        alive = torch.ones(n, dtype=torch.bool, device=env.device)
        total = torch.zeros(n, dtype=torch.float64, device=env.device)
        gain_sum = torch.zeros_like(total)
        taken = torch.zeros(n, dtype=torch.int64, device=env.device)
        update.start_episode()
        for k in range(env.config.n_steps):
            sample, gain = update.act(observation, generator)
            step = env.advance(gain.unsqueeze(-1))
            cut = step.cut.squeeze(-1)
            reward = step.reward.squeeze(-1)
            next_value = value.module(step.observation, step.time).squeeze(-1)  # a cut bootstraps, as a truncation
            update.record(k, observation, sample, reward + next_value - state_value, alive)
            update.step(k + 1, alive, episode)
            total += torch.where(alive, reward, 0.0)
            gain_sum += torch.where(alive, gain, 0.0)
            taken += alive
            alive = alive & ~cut
            if not alive.any():
                break
            observation, state_value = step.observation, next_value
            if cut.any():  # the env restarts (its states stay finite); its learner sits out the episode
                fresh = env.reset(TensorDict({"_reset": cut.unsqueeze(-1)}, batch_size=[n], device=env.device))
                observation = fresh.get("observation")
        return total.tolist(), (gain_sum / taken).tolist()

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
