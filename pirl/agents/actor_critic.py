r"""The actor-critic agents' shared part: the learned gain actor, and the training loop.

``a2c``, ``ppo`` and ``hybrid`` train one actor with TorchRL's ``Collector`` over one
batched :class:`~pirl.envs.SwimmerEnv`, the value estimator of the loss (GAE(γ, λ) over
the batch) and Adam with gradient clipping; they differ in the loss (:attr:`loss_class`,
and its physicist preset :attr:`physicist_loss_class`) and in how a batch is cut into
gradient steps (:meth:`ActorCriticAgent.batches`). The baseline builds the value and
decides whether the loss trains a critic (:mod:`pirl.agents.baselines`).

Resuming. ``checkpoint.pt`` is rewritten every ``train.checkpoint_every`` iterations
and at the end, and holds everything the continuation needs: actor, loss, optimiser,
the torch RNG, the env's internal state and generator, the collector's position and
carried tensordict, the episode count and the learning curve; ``curve.csv`` is
rewritten with it. A killed run goes on from its last checkpoint, bit for bit on the
CPU (see :mod:`pirl.train`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import torch
from omegaconf import DictConfig
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, RewardSum, TransformedEnv
from torchrl.objectives import LossModule
from tqdm.auto import tqdm

from pirl.agents.base import Agent, AgentConfig, Trained
from pirl.agents.options import lr_scale
from pirl.agents.run_log import RunLog
from pirl.checkpoint import resume_checkpoint, trained_checkpoint, training_config
from pirl.curve import LearningCurve
from pirl.envs.swimmer import SwimmerEnv, resolve_dtype
from pirl.io import save_checkpoint
from pirl.modules.actor import ACTIVATIONS, MAX_INITIAL_GAIN, gain_actor
from pirl.physics.config import ACTION_BOUND, FlowConfig
from pirl.validation import check_choice, check_int, check_layers, check_real

log = logging.getLogger(__name__)


@dataclass
class ActorConfig:
    """The learned actor: MLP over swimmer features → TanhNormal over the action."""

    hidden: list[int] = field(default_factory=lambda: [8])
    activation: str = "tanh"
    #: also feed the time to go (T − t)/T
    observe_time: bool = True
    #: feed log|s| (gain mode); without it the gain is φ(t), the form of BK's optimum P(t)
    observe_separation: bool = False
    #: feed the raw observation instead of the scale-free features (the paper's actor)
    raw_inputs: bool = False
    #: initial mean gain; null starts at the baseline's φ (or φ* without a physicist)
    init_gain: float | None = None
    #: initial standard deviation of the gain
    init_std: float = 0.3
    #: learn the exploration scale per state (false: fixed at init_std)
    learn_scale: bool = False

    def validate(self, prefix: str = "agent.actor") -> ActorConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        check_layers(f"{prefix}.hidden", self.hidden)
        check_choice(f"{prefix}.activation", self.activation, ACTIVATIONS)
        if self.init_gain is not None:
            check_real(f"{prefix}.init_gain", self.init_gain, low=-MAX_INITIAL_GAIN, high=MAX_INITIAL_GAIN)
        # a smaller scale is a deterministic policy whose log-probabilities overflow float32
        check_real(f"{prefix}.init_std", self.init_std, low=1e-3, high=ACTION_BOUND)
        return self


@dataclass
class ActorCriticConfig(AgentConfig):
    """What the actor-critic agents share."""

    actor: ActorConfig = field(default_factory=ActorConfig)
    #: path of a checkpoint to load the actor from (``pirl.evaluate``)
    checkpoint: str | None = None

    def validate(self, prefix: str = "agent") -> ActorCriticConfig:
        self.actor.validate(f"{prefix}.actor")
        return super().validate(prefix)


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
    """The first of ``keys`` (:data:`COLLECTED` or :data:`ESTIMATED`) in ``batch`` with a NaN
    or an infinity. One host read for all the keys (a sync off the CPU)."""
    present = [key for key in keys if batch.get(key, None) is not None]
    finite = torch.stack([torch.isfinite(batch.get(key)).all() for key in present]).tolist() if present else []
    bad = next((key for key, ok in zip(present, finite, strict=True) if not ok), None)
    return "/".join(bad) if isinstance(bad, tuple) else bad


def whole_episodes(data: TensorDictBase, flow: FlowConfig) -> torch.Tensor:
    """The steps of a collected batch that end a whole episode: truncated at the horizon T
    or cut at ``max_separation`` (the env's ``cut``, whose return counts, as evaluation
    counts it); a first episode that ``collector.desynchronize`` truncated short of T
    otherwise has a partial return, and is neither counted nor averaged in the learning curve."""
    next_ = data["next"]
    short = next_["truncated"] & ~next_["cut"] & (next_["time"] < flow.horizon - flow.delta / 2)
    return (next_["done"] & ~short).squeeze(-1)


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


def estimate_advantage(loss_module, data: TensorDictBase, separation: slice | None, iteration: int) -> None:
    """The loss's value estimate of one collected batch, in place; with ``separation``
    (the observation's separation components: ``loss.relative_advantage``) the advantage
    over |s|², each state weighing the same whatever its separation. A non-finite entry
    collected or estimated is a FloatingPointError naming the iteration."""
    # the collected entries before the estimator: the physicist would refuse a non-finite
    # one with a ValueError that names no iteration
    source = nonfinite_source(data, COLLECTED)
    if source is None:
        with torch.no_grad():
            loss_module.value_estimator(data)
            if separation is not None:
                # |s|², not |V_φ(s)|: V vanishes at the horizon (B(T) = C(T) = 0), where
                # the advantage over |V| would grow as 1/(T − t) and outweigh the batch
                s2 = data["observation"][..., separation].square().sum(-1, keepdim=True)
                data["advantage"] = data["advantage"] / s2.clamp_min(torch.finfo(s2.dtype).tiny)
        source = nonfinite_source(data, ESTIMATED)
    if source is not None:
        raise FloatingPointError(f"iteration {iteration}: the batch's {source!r} is not finite (before the loss)")


def batch_frames(cfg: DictConfig) -> int:
    """The frames of one collector batch of a run of ``cfg`` (a population's, per member)."""
    return cfg.collector.num_envs * cfg.collector.rollout_steps


def training_frames(cfg: DictConfig, n_steps: int) -> int:
    """The env steps a run of ``cfg`` collects (a population's, per member): its episodes
    of ``n_steps`` steps, rounded up to whole collector batches."""
    frames_per_batch = batch_frames(cfg)
    return math.ceil(cfg.train.episodes * n_steps / frames_per_batch) * frames_per_batch


def training_iterations(cfg: DictConfig, n_steps: int) -> int:
    """The collector batches of a run of ``cfg`` (a population's, per member): :func:`training_frames` over a batch."""
    return training_frames(cfg, n_steps) // batch_frames(cfg)


def budget_used(cfg: DictConfig, iteration: int, n_steps: int) -> int:
    """The training budget spent after ``iteration`` batches, in episodes' worth of env
    steps (at most ``train.episodes``): the progress bar's count."""
    return min(iteration * batch_frames(cfg) // n_steps, cfg.train.episodes)


def anneal(optim: torch.optim.Optimizer, cfg: DictConfig, iteration: int, n_steps: int) -> None:
    """Set ``optim``'s learning rate for the updates of batch ``iteration`` (``optim.anneal_lr``)."""
    for group in optim.param_groups:
        group["lr"] = cfg.optim.lr * lr_scale(cfg.optim, iteration, training_iterations(cfg, n_steps))


def training_collector(
    cfg: DictConfig, env: EnvBase, actor: TensorDictModuleBase, n_steps: int, members: int = 1
) -> Collector:
    """TorchRL's ``Collector`` of a run over ``env`` (episodes of ``n_steps`` steps): batches of
    ``collector.num_envs × collector.rollout_steps`` frames until :func:`training_frames`, of
    each of a population's ``members``."""
    return Collector(
        env,
        actor,
        frames_per_batch=members * batch_frames(cfg),
        total_frames=members * training_frames(cfg, n_steps),
        auto_register_policy_transforms=False,
    )


def _step(loss_module, optim, params: list, batch: TensorDictBase, max_norm: float, iteration: int) -> None:
    """One clipped gradient step; a non-finite loss or gradient raises before it reaches
    the parameters, naming the loss (:func:`_total_loss`) or the first parameter the
    gradient reached. The loss and the gradient norm are read in one host read (a sync
    per step off the CPU); the diagnosis runs on failure only."""
    losses = loss_module(batch)
    total = sum(value for key, value in losses.items() if key.startswith("loss_"))
    optim.zero_grad()
    total.backward()
    norm = torch.nn.utils.clip_grad_norm_(params, max_norm)
    if not torch.isfinite(torch.stack([total.detach(), norm.to(total)])).all():
        _total_loss(losses, iteration)  # raises where a loss is not finite
        name = next(n for n, p in loss_module.named_parameters() if p.grad is not None and not p.grad.isfinite().all())
        raise FloatingPointError(f"iteration {iteration}: the gradient of {name} is not finite (loss {total.item()})")
    optim.step()


def restored_curve(state: dict) -> LearningCurve:
    """The learning curve a checkpoint holds."""
    return LearningCurve(**state["curve"])


class ActorCriticAgent(Agent):
    """A gain actor trained by a TorchRL loss over the collector's batches."""

    learns = True
    joins_populations = True
    tracks_physicist = True
    uses_optim = True
    loss_options = frozenset({"gamma", "lmbda", "entropy_coeff", "relative_advantage"})
    loss_options_reason = "TorchRL's A2CLoss has no such option"
    #: TorchRL's loss of the agent, its physicist preset, and the ``critic_coeff`` that
    #: switches its critic loss off (``None`` for A2CLoss, ``0.0`` for ClipPPOLoss)
    loss_class: ClassVar[type[LossModule]]
    physicist_loss_class: ClassVar[type[LossModule]]
    critic_off: ClassVar[float | None]
    #: whether the actor writes ``action_log_prob`` (what ClipPPOLoss reads)
    writes_log_prob: ClassVar[bool] = False

    @property
    def gamma(self) -> float:
        """The per-step discount of the value estimator: ``loss.gamma`` or e^{−νΔ}."""
        return self.flow.gamma if self.cfg.loss.gamma is None else float(self.cfg.loss.gamma)

    def initial_gain(self) -> float:
        """The actor's initial mean gain: ``agent.actor.init_gain``, null → the baseline's
        φ (φ* without a physicist), strictly inside the action bounds."""
        init, name = self.cfg.agent.actor.init_gain, "agent.actor.init_gain"
        if init is None:
            from pirl.agents.baselines import flow_optimal_gain

            init, name = self.baseline.phi or flow_optimal_gain(self.flow), f"{name} (null: the baseline phi or phi*)"
        return check_real(name, init, low=-MAX_INITIAL_GAIN, high=MAX_INITIAL_GAIN)

    def reference_gain(self) -> float:
        return self.baseline.phi if self.baseline.phi is not None else self.initial_gain()

    def check(self) -> None:
        check_int("collector.rollout_steps", self.cfg.collector.rollout_steps, low=1, high=self.flow.n_steps)
        self.initial_gain()

    def advantage_scale(self) -> slice | None:
        """The observation's separation components when the advantage is taken over |s|²
        (``loss.relative_advantage``), else None."""
        return self.flow.separation_slice if self.cfg.loss.relative_advantage else None

    def build_actor(self, return_log_prob: bool | None = None) -> TensorDictModuleBase:
        """The learned actor (its initial gain defaults to the baseline's φ); it writes
        ``action_log_prob`` if ``return_log_prob`` (null: where the loss reads it)."""
        actor = self.cfg.agent.actor
        return gain_actor(  # initialised in float32 (the same draws in any dtype), then cast to the run's
            self.flow,
            hidden=actor.hidden,
            activation=actor.activation,
            observe_time=actor.observe_time,
            raw_inputs=actor.raw_inputs,
            learn_scale=actor.learn_scale,
            observe_separation=actor.observe_separation,
            init_gain=self.initial_gain(),
            init_std=actor.init_std,
            return_log_prob=self.writes_log_prob if return_log_prob is None else return_log_prob,
        ).to(resolve_dtype(self.cfg.dtype))

    def loss_kwargs(self) -> dict:
        """The loss's keyword arguments besides the actor, the value and the critic's."""
        entropy = float(self.cfg.loss.entropy_coeff)
        # functional=False: the loss calls the modules as they are (no parameter swap per
        # call, a large share of a small batch's cost); nothing here needs a functional copy.
        return {"entropy_bonus": entropy > 0, "entropy_coeff": entropy, "functional": False}

    def build_loss(self, actor: TensorDictModuleBase, value: TensorDictModuleBase, gamma: float) -> LossModule:
        """The agent's loss with its baseline's value (the baseline decides the critic loss)."""
        return self.baseline.loss(self, actor, value, gamma, float(self.cfg.loss.lmbda), **self.loss_kwargs())

    def minibatches(self, frames: int, generator: torch.Generator | None = None) -> list[Tensor | slice]:
        """The frames of each gradient step on one collected batch of ``frames`` frames
        (flattened), random ones drawn from ``generator`` (None: torch's global RNG)."""
        raise NotImplementedError

    def optimise(self, loss_module, optim, data: TensorDictBase, iteration: int) -> None:
        """The value estimate, then the gradient steps of :meth:`batches` on one batch."""
        estimate_advantage(loss_module, data, self.advantage_scale(), iteration)
        params = list(loss_module.parameters())
        flat = data.reshape(-1)
        for frames in self.minibatches(flat.numel()):
            _step(loss_module, optim, params, flat[frames], self.cfg.optim.max_grad_norm, iteration)

    def policy(self, trained=None, cache_dir=None):
        """The evaluated actor (:meth:`evaluation_actor`)."""
        return self.evaluation_actor(trained)

    @classmethod
    def population_policy(cls, agents, rows, actor=None):
        return actor

    def evaluation_actor(self, trained=None):
        """The trained actor as it is evaluated (an actor that writes its action's
        log-probability for a loss is evaluated as a copy that does not: an evaluation
        reads none), or ``agent.checkpoint``'s."""
        actor = self.build_actor(return_log_prob=False)
        if trained is None:
            actor.load_state_dict(trained_checkpoint(self.cfg)["actor"])
        elif trained.log_prob_key in trained.out_keys:
            actor.load_state_dict(trained.state_dict())
        else:
            actor = trained
        return actor

    def train(self, out_dir: Path, progress: bool = True) -> Trained:
        """TorchRL's Collector over one batched env; with ``train.resume`` it continues
        from ``out_dir``'s checkpoint (see the module doc)."""
        cfg, flow = self.cfg, self.flow
        started = time.perf_counter()
        path = out_dir / "checkpoint.pt"
        state = resume_checkpoint(cfg, path)
        gamma = self.gamma
        base = SwimmerEnv(
            flow,
            num_envs=cfg.collector.num_envs,
            device=cfg.device,
            dtype=cfg.dtype,
            seed=int(cfg.seed),
            compile_flow=cfg.compile,
        )
        # the actor's TanhNormal is within the bounds, and estimate_advantage checks each
        # batch's actions finite before any update: no host read per step for the env's check
        base.check_actions = False
        env = TransformedEnv(base, RewardSum())
        actor = self.build_actor().to(env.device)
        value = self.baseline.value(gamma, cache_dir=out_dir).to(env.device)
        loss_module = self.build_loss(actor, value, gamma)
        optim = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr)
        if state is not None and state["finished"]:
            log.info("%s is of a finished run: evaluating its actor without training", path)
            actor.load_state_dict(state["actor"])
            loss_module.load_state_dict(state["loss"])  # a tracking physicist's final gain
            return Trained(
                actor, restored_curve(state), state["train_seconds"], self.baseline.final_constants(value)[0]
            )
        frames_per_batch = batch_frames(cfg)
        collector = training_collector(cfg, env, actor, flow.n_steps)
        earlier_seconds = 0.0
        if state is None:
            curve, episodes, iteration = LearningCurve(), 0, 0
            if cfg.collector.desynchronize:  # after the collector's own reset
                base.desynchronize()
        else:
            curve, episodes, iteration = restored_curve(state), state["episodes"], state["iteration"]
            earlier_seconds = state["train_seconds"]
            actor.load_state_dict(state["actor"])
            loss_module.load_state_dict(state["loss"])
            optim.load_state_dict(state["optim"])
            collector.load_state_dict(state["collector"])
            # Collector.state_dict leaves out the tensordict carried to the next step.
            carrier = state["carrier"]
            collector._carrier = TensorDict(carrier["data"], batch_size=carrier["batch_size"], device=env.device)
            base.load_state_dict(state["env"])
            torch.set_rng_state(state["torch_rng"])
        config = training_config(cfg)

        def seconds() -> float:
            return earlier_seconds + time.perf_counter() - started

        def checkpoint(finished: bool) -> None:
            save_checkpoint(
                path,
                actor=actor.state_dict(),
                loss=loss_module.state_dict(),
                optim=optim.state_dict(),
                torch_rng=torch.get_rng_state(),
                curve=curve.to_dict(),
                iteration=iteration,
                episodes=episodes,
                finished=finished,
                env=base.state_dict(),
                collector=collector.state_dict(),
                carrier={"data": collector._carrier.to_dict(), "batch_size": list(collector._carrier.batch_size)},
                config=config,
                train_seconds=seconds(),
            )
            curve.write(out_dir)

        resumed_at = iteration
        run_log = RunLog(cfg, out_dir, None if state is None else iteration)
        gain_mode = flow.action_mode == "gain"
        bar = tqdm(
            total=cfg.train.episodes,
            initial=budget_used(cfg, iteration, flow.n_steps),
            desc="training",
            unit="ep",
            disable=not progress,
        )
        for iteration, data in enumerate(collector, start=resumed_at + 1):
            done = whole_episodes(data, flow)
            returns = torch.where(done, data["next", "episode_reward"].squeeze(-1), 0.0)
            # the curve's figures in one host read: a sync per iteration off the CPU
            ended, return_sum, mean_action = torch.stack(
                [done.sum().to(returns), returns.sum(), data["action"].mean().to(returns)]
            ).tolist()
            episodes += int(ended)
            mean_return = return_sum / ended if ended else math.nan
            curve.append(
                iteration=iteration,
                env_steps=iteration * frames_per_batch,
                episodes=episodes,
                mean_return=mean_return,
                mean_gain=mean_action if gain_mode else math.nan,
                **self.baseline.constants(value)[0],
            )
            if ended:
                bar.set_postfix(episodes=episodes, mean_return=f"{mean_return:.4f}")
            run_log.update(curve)
            log.info("iteration %d: %d episodes, mean action %.4f", iteration, episodes, mean_action)
            anneal(optim, cfg, iteration, flow.n_steps)
            self.optimise(loss_module, optim, data, iteration)
            self.baseline.after_update(value, actor, data)
            collector.update_policy_weights_()
            bar.update(budget_used(cfg, iteration, flow.n_steps) - bar.n)
            if iteration % cfg.train.checkpoint_every == 0:
                checkpoint(finished=False)
        bar.close()
        run_log.update(curve, final=True)
        checkpoint(finished=True)
        collector.shutdown()
        return Trained(actor, curve, seconds(), self.baseline.final_constants(value)[0])
