r"""A swarm population: P ``pirl.swarm`` runs of one learner (``marl=ppo``) on one flow and
one swarm that differ only in :data:`SWARM_BATCHABLE` keys (the seed, the gains, the
learning rate, the entropy weight), trained as one TorchRL run, as
:mod:`pirl.agents.population` trains the single swimmer's. Member i is what its own
``pirl.swarm`` run would be, computed beside the others:

- **env**: one :class:`~pirl.envs.SwarmEnv` of P × ``collector.num_envs`` swarms whose
  block i draws as member i's run's env (``SwarmEnv(seed=[...])``);
- **randomness**: what a run draws from torch's global RNG after its modules are built
  (action samples, minibatch permutations, a Monte-Carlo entropy) member i draws from
  its generator (:class:`~pirl.modules.population.MemberGenerators`);
- **modules**: the members' shared-parameter ``MultiAgentMLP`` actors (critics) stacked,
  one batched matmul per layer (:class:`MemberSwarmNet`); the physicist with each
  member's gains (:meth:`~pirl.modules.swarm.SwarmPhysicistValue.stack`), each tracking
  its own actor with ``marl.track``;
- **loss and optimiser**: the agent's ``ClipPPOLoss`` with ``reduction="none"``, each
  member's loss its own mean over its frames, the gradients clipped to each member's
  norm, one Adam per member (:class:`~pirl.agents.member_optim.MemberAdam`);
- **outputs**: each member's directory gets what its run writes (``resolved_config.yaml``,
  ``curve.csv``, ``learning_curve.png``, the log, ``eval.json`` with ``population``: P).

A swarm run does not resume, nor does its population; a population's member equals its
separate run to float rounding (the stacked matmuls sum in another order). The fixed
controls (``marl=pc``, ``marl=optimal``) train nothing: their population is one
evaluation of P blocks of swarms, each member's its run's, bit for bit.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.modules import ProbabilisticActor
from tqdm.auto import tqdm

from pirl.agents.actor_critic import batch_frames, budget_used, training_collector, training_iterations
from pirl.agents.member_optim import MemberAdam, clip_member_gradients, member_losses, standardize_members
from pirl.agents.options import lr_scale
from pirl.agents.population import FREE
from pirl.agents.run_log import RunLog
from pirl.agents.swarm import SwarmAgent, plot_swarm_curve, swarm_evaluation, write_swarm_result
from pirl.agents.swarm_ppo import KEYS, batch_figures, curve_row, group_actor, track, training_env
from pirl.checkpoint import _flat
from pirl.curve import LearningCurve
from pirl.io import atomic_write_bytes
from pirl.modules.actor import StackedMLP
from pirl.modules.population import MemberGenerators, MemberStack, MemberTanhNormal
from pirl.modules.swarm import SwarmPhysicistValue
from pirl.physics.config import FlowConfig
from pirl.physics.swarm import SwarmConfig
from pirl.swarm_schema import check_swarm_run, validate_swarm_run

#: The keys whose values may differ between the members of one swarm population.
SWARM_BATCHABLE = ("seed", "marl.gains", "optim.lr", "loss.entropy_coeff")


@dataclass
class SwarmMember:
    """One ``pirl.swarm`` run of a population: its config, directory, flow, swarm and agent."""

    cfg: DictConfig
    out_dir: Path
    flow: FlowConfig
    swarm: SwarmConfig
    agent: SwarmAgent


def swarm_member(cfg: DictConfig, out_dir: Path, training: bool = True) -> SwarmMember:
    """Validate ``cfg`` as its own run would: a bad config fails here, alone, before any compute."""
    flow, swarm = validate_swarm_run(cfg)
    return SwarmMember(cfg, Path(out_dir), flow, swarm, check_swarm_run(cfg, flow, swarm))


def swarm_population_key(m: SwarmMember, training: bool = True) -> str | None:
    """What the members of one swarm population share: the config without its batchable and
    free keys, and whether there is an entropy bonus."""
    flat = _flat(OmegaConf.to_container(m.cfg, resolve=True))
    shared = {k: v for k, v in flat.items() if k not in SWARM_BATCHABLE and not k.startswith(FREE)}
    shared["entropy bonus"] = m.cfg.loss.entropy_coeff > 0
    return json.dumps(shared, sort_keys=True, default=str)


class MemberSwarmNet(nn.Module):
    """P members' swarm networks over a member-major batch [P·k, ..., M, in]: the members'
    features, then member i's MLP on block i, per agent or (``centralised``, as
    ``MultiAgentMLP``'s centralised shared network) over every agent's input at once, its
    output the same for each agent; with ``scales`` [P, out] (an actor's) also each
    member's fixed scale."""

    def __init__(self, features: nn.Module, mlp: MemberStack, agents: int, centralised: bool, scales: Tensor | None):
        super().__init__()
        self.features, self.mlp, self.agents, self.centralised = features, mlp, agents, centralised
        self.register_buffer("scales", scales)

    def forward(self, observation: Tensor, time: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        x = self.features(observation, time)
        if self.centralised:
            out = self.mlp(x.flatten(-2, -1)).unsqueeze(-2)
            out = out.expand(*out.shape[:-2], self.agents, out.shape[-1])
        else:
            out = self.mlp(x)
        if self.scales is None:
            return out
        rows = self.scales.to(out.dtype).repeat_interleave(out.shape[0] // self.scales.shape[0], 0)
        return out, rows.view(out.shape[0], *(1,) * (out.ndim - 2), out.shape[-1]).expand_as(out)


def _stacked(nets: Sequence[nn.Module], scales: Tensor | None = None) -> MemberSwarmNet:
    """The single runs' ``features → MultiAgentMLP`` networks ``nets`` as one :class:`MemberSwarmNet`."""
    first = nets[0].mlp
    mlp = MemberStack(StackedMLP([net.mlp.get_stateful_net() for net in nets]))
    return MemberSwarmNet(nets[0].features, mlp, first.n_agents, first.centralized, scales)


def _net(actor: ProbabilisticActor) -> nn.Module:
    return actor.module[0].module


def member_swarm_actor(
    actors: Sequence[ProbabilisticActor], members: MemberGenerators, return_log_prob: bool = True
) -> ProbabilisticActor:
    """The P single swarm actors ``actors`` (:func:`~pirl.agents.swarm_ppo.swarm_actor`'s, of
    one architecture) as one actor over a member-major batch, sampling from ``members``."""
    nets = [_net(actor) for actor in actors]
    net = _stacked(nets, torch.stack([net.scale for net in nets]))
    return _member_actor(net, list(actors[0].module[0].in_keys), members, return_log_prob)


def _member_actor(
    net: MemberSwarmNet, in_keys: list, members: MemberGenerators, return_log_prob: bool
) -> ProbabilisticActor:
    # the members' blocks lie along the batch dimension before the agents'
    return group_actor(net, in_keys, MemberTanhNormal, return_log_prob, members=members, member_dim=-3)


def member_swarm_value(values: Sequence[TensorDictModule]) -> TensorDictModule:
    """The members' values as one module: the physicists with each member's gains, or the critics stacked."""
    if isinstance(values[0], SwarmPhysicistValue):
        return SwarmPhysicistValue.stack(values)
    first = values[0]
    return TensorDictModule(_stacked([v.module for v in values]), in_keys=first.in_keys, out_keys=first.out_keys)


class SwarmPopulation:
    """P learning members of one swarm agent (the module doc): their env, stacked modules,
    loss and optimiser, trained."""

    def __init__(self, members: Sequence[SwarmMember]):
        self.members, self.size = list(members), len(members)
        first = members[0]
        self.cfg, self.flow, self.agent = first.cfg, first.flow, first.agent
        seeds = [int(m.cfg.seed) for m in members]
        self.base, self.env = training_env(
            self.cfg, self.flow, first.swarm, self.size * self.cfg.collector.num_envs, seeds
        )
        actors, values, states = [], [], []
        for m in members:  # each member's initial weights, from its run's global RNG
            torch.manual_seed(int(m.cfg.seed))
            actors.append(m.agent.build_actor())
            values.append(m.agent.build_value(self.base))
            states.append(torch.get_rng_state())
        self.generators = MemberGenerators(states)
        device = self.env.device
        self.actor = member_swarm_actor(actors, self.generators).to(device)
        self.value = member_swarm_value(values).to(device)
        entropy = [float(m.cfg.loss.entropy_coeff) for m in members]
        self.entropy = torch.tensor(entropy, device=device)
        # each member's loss and advantage standardisation its own (member_losses, _optimise)
        kwargs = {"reduction": "none", "normalize_advantage": False}
        if entropy[0] > 0:
            kwargs["entropy_coeff"] = 1.0
        self.loss = self.agent.build_loss(self.actor, self.value, **kwargs)
        self.optim = MemberAdam(self.loss.parameters(), [float(m.cfg.optim.lr) for m in members]).to(device)

    def train(self, progress: bool = True) -> tuple[list[LearningCurve], float]:
        """Train every member; write each one's curve and log; return the curves and the seconds."""
        cfg, flow, size = self.cfg, self.flow, self.size
        started = time.perf_counter()
        collector = training_collector(cfg, self.env, self.actor, flow.n_steps, members=size)
        if cfg.collector.desynchronize:  # after the collector's own reset
            self.base.desynchronize()
        frames = batch_frames(cfg)
        iterations = training_iterations(cfg, flow.n_steps)
        curves, episodes = [LearningCurve() for _ in range(size)], [0] * size
        logs = [RunLog(m.cfg, m.out_dir) for m in self.members]
        bar = tqdm(total=cfg.train.episodes, desc="training", unit="ep", disable=not progress)
        for iteration, data in enumerate(collector, start=1):
            for i, figures in enumerate(batch_figures(data, flow, size)):
                episodes[i] += figures[0]
                curves[i].append(**curve_row(flow, iteration, frames, episodes[i], figures))
                logs[i].update(curves[i])
            self._optimise(data, iteration, lr_scale(cfg.optim, iteration, iterations))
            if cfg.marl.track:
                track(self.value, self.actor, data, size)
            collector.update_policy_weights_()
            bar.update(budget_used(cfg, iteration, flow.n_steps) - bar.n)
            if iteration % cfg.train.checkpoint_every == 0:
                for m, curve in zip(self.members, curves, strict=True):
                    curve.write(m.out_dir)
        bar.close()
        for m, run_log, curve in zip(self.members, logs, curves, strict=True):
            run_log.update(curve, final=True)
            curve.write(m.out_dir)
        collector.shutdown()
        return curves, time.perf_counter() - started

    def _optimise(self, data, iteration: int, scale: float) -> None:
        """The advantage, then ``marl.epochs`` passes of ``marl.minibatches`` steps, each
        member's minibatch its own permutation's chunk of its own frames."""
        self.agent.estimate(self.loss, data, iteration)
        flat = data.reshape(-1)
        frames, marl = flat.numel() // self.size, self.cfg.marl
        params = list(self.loss.parameters())
        for _ in range(marl.epochs):
            schedules = [self.generators.randperm(frames, i).chunk(marl.minibatches) for i in range(self.size)]
            for step in zip(*schedules, strict=True):
                batch = flat[torch.cat([i * frames + idx for i, idx in enumerate(step)])]
                if self.cfg.loss.normalize_advantage:
                    batch[KEYS["advantage"]] = standardize_members(batch[KEYS["advantage"]], self.size)
                total = member_losses(self.loss(batch), self.size, self.entropy, iteration).sum()
                self.optim.zero_grad()
                total.backward()
                clip_member_gradients(params, self.cfg.optim.max_grad_norm, self.size, iteration)
                self.optim.step(scale)

    def evaluation_actor(self) -> ProbabilisticActor:
        """The trained members' actor without the log-probability (an evaluation's), on
        the same network."""
        return _member_actor(_net(self.actor), list(self.actor.module[0].in_keys), self.generators, False)


def train_swarm_population(members: Sequence[SwarmMember], progress: bool = True) -> list[dict]:
    """Train ``members`` (of one population: their :func:`swarm_population_key` equal) as
    one run, then evaluate them as one; write every member's outputs (the module doc);
    return their ``eval.json``. Members that learn nothing (the fixed controls) are
    evaluated, as their ``pirl.swarm`` runs are."""
    for m in members:
        m.out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(m.out_dir / "resolved_config.yaml", OmegaConf.to_yaml(m.cfg).encode())
    agents = [m.agent for m in members]
    if not agents[0].learns:
        return _evaluate(members, lambda env, rows: type(agents[0]).population_policy(agents, env, rows), progress)
    population = SwarmPopulation(members)
    curves, seconds = population.train(progress)
    for m, curve in zip(members, curves, strict=True):
        plot_swarm_curve(m.cfg, m.agent, curve, m.out_dir)
    phis = population.value.module.phi.tolist() if members[0].cfg.marl.track else None
    extra = [{"train_seconds": seconds} | ({"final_phi": phis[i]} if phis else {}) for i in range(len(members))]

    actor = population.evaluation_actor()  # deterministic: the generators are not drawn
    return _evaluate(members, lambda env, rows: actor, progress, extra)


def _evaluate(
    members: Sequence[SwarmMember], policy, progress: bool, extra: Sequence[dict] | None = None
) -> list[dict]:
    """Each member's :func:`~pirl.agents.swarm.swarm_evaluation` on its own evaluation
    swarms, all members' stepped as one under ``policy(env, rows)``; write each one's ``eval.json``."""
    first = members[0]
    rows = min(first.cfg.eval.episodes, first.cfg.eval.num_envs)
    seeds = [int(m.cfg.seed) for m in members]
    results = swarm_evaluation(first.cfg, first.agent, lambda env: policy(env, rows), seeds, progress)
    extra = extra or [{} for _ in members]
    return [
        write_swarm_result(m.cfg, m.agent, m.out_dir, returns, optimum, population=len(members), **more)
        for m, (returns, optimum), more in zip(members, results, extra, strict=True)
    ]
