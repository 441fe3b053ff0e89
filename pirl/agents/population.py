r"""A population: P runs that differ only in batchable keys, trained (or evaluated) as one
TorchRL run.

The members of a population share the flow, the agent, the baseline, the architecture
and every budget; they may differ in :data:`BATCHABLE` keys (the seed, the gains, the
learning rate, the entropy weight). Member i is what its own ``pirl.train`` run would
be, computed beside the others:

- **env**: one :class:`~pirl.envs.SwimmerEnv` of P × ``collector.num_envs`` envs whose
  block i draws its starts, noise and truncation limits from a generator seeded as
  member i's run seeds its env (``SwimmerEnv(seed=[...])``): each member sees the
  noise it would see alone;
- **randomness**: what a run draws from torch's global RNG (its actor's and critic's
  initial weights, its action samples, PPO's minibatch permutations) member i draws from
  a generator of its own, seeded and advanced as its run's global RNG would be
  (:class:`~pirl.modules.population.MemberGenerators`);
- **modules**: the members' actors (critics) stacked in one module, a batched matmul per
  layer (:func:`~pirl.modules.population.member_actor`); the physicist with a gain and a
  D̃ per env;
- **loss and optimiser**: the agent's own TorchRL loss with ``reduction="none"``, each
  member's loss its own mean over its frames, the population's loss their sum; the
  gradients clipped to each member's own norm, and one Adam per member
  (:class:`~pirl.agents.member_optim.MemberAdam`, at the member's learning rate);
- **outputs**: each member's directory gets what its run writes: ``curve.csv``,
  ``learning_curve.png``, the CSV log, ``checkpoint.pt`` (its actor and config, what
  ``pirl.evaluate`` reads), ``resolved_config.yaml`` and ``eval.json``
  (:func:`~pirl.agents.evaluation.evaluate_policy`'s contract, plus ``population``:
  P). The population's own state, rewritten every ``train.checkpoint_every``
  iterations to resume it (``train.resume=true``; serialised in the loop, written and
  fsynced by a background thread, atomically), is ``population.pt`` in the first
  member's directory; the members' ``checkpoint.pt`` and ``curve.csv`` are written at
  the end.

A run of the population gives each member its separate run's result to float rounding
(the stacked matmuls sum in another order): the same actions drawn, the same noise.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import RewardSum, TransformedEnv
from tqdm.auto import tqdm

from pirl.agents import Agent, check_run
from pirl.agents.actor_critic import (
    ActorCriticAgent,
    batch_frames,
    budget_used,
    estimate_advantage,
    training_collector,
    training_iterations,
    whole_episodes,
)
from pirl.agents.evaluation import EVAL_SEED_OFFSET, evaluation_result, reference_result
from pirl.agents.member_optim import MemberAdam, clip_member_gradients, member_losses, standardize_members
from pirl.agents.options import lr_scale
from pirl.agents.run_log import RunLog
from pirl.checkpoint import _flat, checkpoint_to_resume, training_config
from pirl.curve import LearningCurve, plot_learning_curve
from pirl.envs.swimmer import SwimmerEnv
from pirl.envs.transforms import PreviousReward
from pirl.evaluation import member_returns
from pirl.io import BackgroundWriter, atomic_write_bytes, load_checkpoint, save_checkpoint
from pirl.modules.policies import prescribed_control
from pirl.modules.population import MemberGenerators, load_member_actor, member_actor
from pirl.physics.config import FlowConfig
from pirl.schema import validate_run

log = logging.getLogger(__name__)

#: The keys whose values may differ between the members of one population.
BATCHABLE = ("seed", "baseline.phi", "agent.phi", "agent.actor.init_gain", "optim.lr", "loss.entropy_coeff")
#: Keys that may differ in an evaluation of trained members (each evaluates its own checkpoint).
EVALUATION_BATCHABLE = (*BATCHABLE, "agent.checkpoint", "agent.window", "agent.threshold", "agent.z", "agent.alpha")
#: Keys that bear on no result (where a run logs, whether it resumes).
FREE = ("train.resume", "logger.", "baseline.cache_dir")
#: The population's state, in its first member's directory.
POPULATION_FILE = "population.pt"


@dataclass
class Member:
    """One run of a population: its config, its directory, its flow and its agent."""

    cfg: DictConfig
    out_dir: Path
    flow: FlowConfig
    agent: Agent


def member(cfg: DictConfig, out_dir: Path, training: bool) -> Member:
    """Validate ``cfg`` as its own run would (the range checks, then the cross-group
    rules): a bad config fails here, alone, before any compute."""
    flow = validate_run(cfg)
    return Member(cfg, Path(out_dir), flow, check_run(cfg, flow, training=training))


def population_key(m: Member, training: bool) -> str | None:
    """What the members of one population share: the config without its batchable and
    free keys, and what the batchable keys decide beyond numbers (an entropy bonus or
    none; a learned scale's bias, which the initial gain sets). None: the run cannot
    join a population (its agent trains in its own way, e.g. ``ap_paper``)."""
    if not type(m.agent).joins_populations:
        return None
    batchable = BATCHABLE if training else EVALUATION_BATCHABLE
    flat = _flat(OmegaConf.to_container(m.cfg, resolve=True))
    shared = {k: v for k, v in flat.items() if k not in batchable and not k.startswith(FREE)}
    if training and isinstance(m.agent, ActorCriticAgent):
        shared["entropy bonus"] = m.cfg.loss.entropy_coeff > 0
        if m.cfg.agent.actor.learn_scale:
            shared["initial gain"] = m.agent.initial_gain()
    return json.dumps(shared, sort_keys=True, default=str)


def populations(members: Sequence, training: bool, key: Callable = population_key) -> list[list[int]]:
    """The indices of ``members`` grouped into populations by ``key(member, training)`` (a
    run whose key is None is a group of its own), in the order of their first members."""
    groups: dict[str, list[int]] = {}
    for i, m in enumerate(members):
        group_key = key(m, training)
        groups.setdefault(f"alone {i}" if group_key is None else group_key, []).append(i)
    return list(groups.values())


def _population_env(members: Sequence[Member], num_envs: int, seeds: Sequence[int]) -> SwimmerEnv:
    cfg = members[0].cfg
    return SwimmerEnv(
        members[0].flow,
        num_envs=len(members) * num_envs,
        device=cfg.device,
        dtype=cfg.dtype,
        seed=list(seeds),
        compile_flow=cfg.compile,
    )


class Population:
    """P learning members of one agent (see the module doc): their stacked modules,
    their env, their loss and optimiser, trained and evaluated."""

    def __init__(self, members: Sequence[Member]):
        self.members = list(members)
        self.size = len(members)
        first = members[0]
        self.cfg, self.flow, self.agent = first.cfg, first.flow, first.agent
        self.gamma = first.agent.gamma
        # what each checkpoint records of the members, resolved once: not per checkpoint
        self.dirs, self.configs = [str(m.out_dir) for m in members], [training_config(m.cfg) for m in members]
        singles, values, states = [], [], []
        for m in members:  # each member's initial weights, from its run's global RNG
            torch.manual_seed(int(m.cfg.seed))
            singles.append(m.agent.build_actor())
            values.append(m.agent.baseline.value(self.gamma, cache_dir=m.out_dir))
            states.append(torch.get_rng_state())
        self.generators = MemberGenerators(states)
        self.actor = member_actor(singles, self.generators, return_log_prob=first.agent.writes_log_prob)
        self.value = first.agent.baseline.stack(values, first.cfg.collector.num_envs, self.gamma)
        entropy = [float(m.cfg.loss.entropy_coeff) for m in members]
        self.entropy = torch.tensor(entropy)
        kwargs = first.agent.loss_kwargs() | {"reduction": "none"}
        if entropy[0] > 0:  # the weights are each member's, applied by member_losses
            kwargs["entropy_coeff"] = 1.0
        # each member's minibatch standardised on its own, in _optimise
        self.normalize_advantage = bool(kwargs.get("normalize_advantage"))
        if self.normalize_advantage:
            kwargs["normalize_advantage"] = False
        lmbda = float(first.cfg.loss.lmbda)
        self.loss = first.agent.baseline.loss(first.agent, self.actor, self.value, self.gamma, lmbda, **kwargs)
        self.optim = MemberAdam(self.loss.parameters(), [float(m.cfg.optim.lr) for m in members])

    # ---------------------------------------------------------------- training
    def _optimise(self, data: TensorDictBase, iteration: int) -> None:
        """The value estimate, then each member's gradient steps on its own frames."""
        estimate_advantage(self.loss, data, self.agent.advantage_scale(), iteration)
        flat = data.reshape(-1)
        frames = flat.numel() // self.size
        schedules = [m.agent.minibatches(frames, self.generators.generators[i]) for i, m in enumerate(self.members)]
        params = list(self.loss.parameters())
        scale = lr_scale(self.cfg.optim, iteration, training_iterations(self.cfg, self.flow.n_steps))
        for step in zip(*schedules, strict=True):
            if isinstance(step[0], slice):
                batch = flat
            else:
                batch = flat[torch.cat([i * frames + idx for i, idx in enumerate(step)])]
            if self.normalize_advantage:
                batch["advantage"] = standardize_members(batch["advantage"], self.size)
            total = member_losses(self.loss(batch), self.size, self.entropy, iteration).sum()
            self.optim.zero_grad()
            total.backward()
            clip_member_gradients(params, self.cfg.optim.max_grad_norm, self.size, iteration)
            self.optim.step(scale)

    def train(self, progress: bool = True) -> float:
        """Train every member (resuming from ``population.pt`` with ``train.resume``);
        write each member's curve, log and checkpoint; return the training seconds."""
        cfg, flow = self.cfg, self.flow
        started = time.perf_counter()
        state = self._resume_state()
        num_envs = cfg.collector.num_envs
        base = _population_env(self.members, num_envs, [int(m.cfg.seed) for m in self.members])
        base.check_actions = False  # as ActorCriticAgent.train: a bounded actor, each batch checked
        env = TransformedEnv(base, RewardSum())
        self.actor.to(env.device)
        self.value.to(env.device)
        self.optim.to(env.device)
        self.entropy = self.entropy.to(env.device)
        if state is not None and state["finished"]:
            self._load_modules(state)
            return state["train_seconds"]
        frames_per_member = batch_frames(cfg)
        collector = training_collector(cfg, env, self.actor, flow.n_steps, members=self.size)
        earlier = 0.0
        curves = [LearningCurve() for _ in self.members]
        episodes, iteration = [0] * self.size, 0
        if state is None:
            if cfg.collector.desynchronize:  # after the collector's own reset
                base.desynchronize()
        else:
            self._load_modules(state)
            self.optim.load_state_dict(state["optim"])
            self.generators.load(state["generators"])
            collector.load_state_dict(state["collector"])
            carrier = state["carrier"]
            collector._carrier = TensorDict(carrier["data"], batch_size=carrier["batch_size"], device=env.device)
            base.load_state_dict(state["env"])
            torch.set_rng_state(state["torch_rng"])
            curves = [LearningCurve(**c) for c in state["curves"]]
            episodes, iteration, earlier = state["episodes"], state["iteration"], state["train_seconds"]
        logs = [RunLog(m.cfg, m.out_dir, None if state is None else iteration) for m in self.members]
        gain_mode = flow.action_mode == "gain"

        def seconds() -> float:
            return earlier + time.perf_counter() - started

        def checkpoint(finished: bool, writer: BackgroundWriter | None = None) -> None:
            save_checkpoint(
                self.members[0].out_dir / POPULATION_FILE,
                writer,
                members=self.dirs,
                configs=self.configs,
                actor=self.actor.state_dict(),
                value=self.value.state_dict(),
                optim=self.optim.state_dict(),
                generators=self.generators.states(),
                torch_rng=torch.get_rng_state(),
                env=base.state_dict(),
                collector=collector.state_dict(),
                carrier={"data": collector._carrier.to_dict(), "batch_size": list(collector._carrier.batch_size)},
                curves=[c.to_dict() for c in curves],
                episodes=episodes,
                iteration=iteration,
                finished=finished,
                train_seconds=seconds(),
            )
            if finished:  # the members' own files, once: population.pt is what a resumption reads
                for i, m in enumerate(self.members):
                    self._member_checkpoint(i, curves[i], episodes[i], iteration, finished, seconds())
                    curves[i].write(m.out_dir)

        bar = tqdm(total=cfg.train.episodes, desc="training", unit="ep", disable=not progress)
        resumed_at = iteration
        # the periodic population.pt serialised in the loop, written and fsynced beside it
        with BackgroundWriter() as writer:
            for iteration, data in enumerate(collector, start=resumed_at + 1):
                done = whole_episodes(data, flow)
                rewards = data["next", "episode_reward"].squeeze(-1)
                constants = self.agent.baseline.constants(self.value, self.size)
                for i in range(self.size):
                    rows = slice(i * num_envs, (i + 1) * num_envs)
                    member_done = done[rows]
                    returns = rewards[rows][member_done]
                    episodes[i] += int(member_done.sum())
                    curves[i].append(
                        iteration=iteration,
                        env_steps=iteration * frames_per_member,
                        episodes=episodes[i],
                        mean_return=returns.mean().item() if returns.numel() else math.nan,
                        mean_gain=data["action"][rows].mean().item() if gain_mode else math.nan,
                        **constants[i],
                    )
                    logs[i].update(curves[i])
                self._optimise(data, iteration)
                self.agent.baseline.after_update(self.value, self.actor, data, self.size)
                collector.update_policy_weights_()
                bar.update(budget_used(cfg, iteration, flow.n_steps) - bar.n)
                if iteration % cfg.train.checkpoint_every == 0:
                    checkpoint(finished=False, writer=writer)
        bar.close()
        for run_log, curve in zip(logs, curves, strict=True):
            run_log.update(curve, final=True)
        checkpoint(finished=True)
        collector.shutdown()
        return seconds()

    def _resume_state(self) -> dict | None:
        """The population's state to continue from, checked against every member's config."""
        path = self.members[0].out_dir / POPULATION_FILE
        where = "relaunch the sweep into its own directory (hydra.sweep.dir=<sweep dir>)"
        state = checkpoint_to_resume(self.cfg.train.resume, path, where)
        if state is None:
            return None
        if (state["members"], state["configs"]) != (self.dirs, self.configs):
            raise ValueError(f"train.resume: {path} is of another population (other members or configs)")
        log.info("resuming the population of %d from %s (iteration %d)", self.size, path, state["iteration"])
        return state

    def _load_modules(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.value.load_state_dict(state["value"])

    def member_actor(self, i: int):
        """Member ``i``'s actor alone, as its run's (without the log-probability)."""
        return load_member_actor(self.actor, i, self.members[i].agent.build_actor(return_log_prob=False))

    def _member_checkpoint(self, i: int, curve: LearningCurve, episodes: int, iteration: int, finished, seconds):
        m = self.members[i]
        save_checkpoint(
            m.out_dir / "checkpoint.pt",
            actor=self.member_actor(i).state_dict(),
            curve=curve.to_dict(),
            iteration=iteration,
            episodes=episodes,
            finished=finished,
            config=self.configs[i],
            train_seconds=seconds,
            population=self.size,
        )

    # ---------------------------------------------------------------- evaluation
    def policy(self, rows: int):
        """The members' evaluation policy over a member-major batch of ``rows`` envs each."""
        actor = member_actor([self.member_actor(i) for i in range(self.size)], self.generators, return_log_prob=False)
        return type(self.agent).population_policy([m.agent for m in self.members], rows, actor)


def train_population(members: Sequence[Member], progress: bool = True) -> list[dict]:
    """Train ``members`` (of one population: :func:`populations`) as one run, then
    evaluate each; write every member's outputs (see the module doc); return their
    ``eval.json``. Members that learn nothing (prescribed control, the optimum) are
    evaluated, as their ``pirl.train`` runs are."""
    if not type(members[0].agent).learns:
        return evaluate_population(members, progress)
    for m in members:
        m.out_dir.mkdir(parents=True, exist_ok=True)
    population = Population(members)
    seconds = population.train(progress)
    rows = evaluation_rows(members)
    gains = [m.agent.reference_gain() for m in members]
    references = [None] * len(members)
    if members[0].cfg.eval.reference and None not in gains:
        policy = prescribed_control(members[0].flow, [g for g in gains for _ in range(rows)])
        results = _member_results(members, policy, gains, progress)
        references = [reference_result(g, r) for g, r in zip(gains, results, strict=True)]
    for m, reference in zip(members, references, strict=True):
        atomic_write_bytes(m.out_dir / "resolved_config.yaml", OmegaConf.to_yaml(m.cfg).encode())
        curve = LearningCurve(**load_checkpoint(m.out_dir / "checkpoint.pt")["curve"])
        title = f"{m.cfg.agent.name} + {m.cfg.baseline.name} on {m.flow.name}"
        plot_learning_curve(curve, m.out_dir / "learning_curve.png", title, reference)
    results = _member_results(members, population.policy(rows), [m.agent.phi for m in members], progress)
    finals = population.agent.baseline.final_constants(population.value, population.size)
    return [
        m.agent.write_evaluation(
            result,
            m.out_dir,
            train_seconds=seconds,
            population=len(members),
            **({"reference": r} if r else {}),
            **final,
        )
        for m, result, r, final in zip(members, results, references, finals, strict=True)
    ]


def evaluate_population(members: Sequence[Member], progress: bool = True, **extra) -> list[dict]:
    """Evaluate ``members`` (of one population) without training: fixed controls, or each
    member's trained actor of ``agent.checkpoint``, all in one batch; write and return
    each member's ``eval.json``."""
    for m in members:
        m.out_dir.mkdir(parents=True, exist_ok=True)
    rows = evaluation_rows(members)
    agents = [m.agent for m in members]
    actor = None
    if isinstance(agents[0], ActorCriticAgent):  # the trained actors of their checkpoints
        generators = MemberGenerators([torch.get_rng_state()] * len(members))  # unused: deterministic
        actor = member_actor([a.evaluation_actor() for a in agents], generators, return_log_prob=False)
    policy = type(agents[0]).population_policy(agents, rows, actor)
    results = _member_results(members, policy, [a.phi for a in agents], progress)
    return [
        m.agent.write_evaluation(result, m.out_dir, population=len(members), **extra_of(m, extra))
        for m, result in zip(members, results, strict=True)
    ]


def extra_of(m: Member, extra: dict) -> dict:
    """What ``pirl.evaluate`` adds to a member's ``eval.json``: its checkpoint's path."""
    path = m.cfg.agent.get("checkpoint")
    return extra | ({} if path is None else {"checkpoint": str(Path(path).resolve())})


def evaluation_rows(members: Sequence[Member]) -> int:
    """The envs each member's evaluation steps at once (as its own run's evaluation env)."""
    cfg = members[0].cfg
    return min(cfg.eval.episodes, cfg.eval.num_envs)


def _member_results(members: Sequence[Member], policy, phis: Sequence, progress: bool) -> list[dict]:
    """Each member's :func:`~pirl.agents.evaluation.evaluation_returns` (its own evaluation
    env, seeded apart from training; ``phis``: the members' gains), all members'
    evaluation envs stepped as one."""
    cfg = members[0].cfg
    env = _population_env(members, evaluation_rows(members), [int(m.cfg.seed) + EVAL_SEED_OFFSET for m in members])
    if "previous_reward" in policy.in_keys:
        env = TransformedEnv(env, PreviousReward())
    returns = member_returns(
        env,
        policy.to(env.device),
        cfg.eval.episodes,
        len(members),
        deterministic=cfg.eval.deterministic,
        progress=progress,
    )
    return [evaluation_result(r, m.flow, phi) for r, m, phi in zip(returns, members, phis, strict=True)]
