r"""Multi-agent PPO on the swarm (``marl=ppo``), TorchRL's multi-agent pattern.

The actor is one MLP shared by the swimmers (TorchRL ``MultiAgentMLP``,
``share_params=True``, ``centralized=False``) over the time to go (T − t)/T and, with
``marl.actor.observe_separation`` (or vector actions), the swimmer's observation scaled by
1/s0, giving the mean of a TanhNormal over the action in
[−5, 5]² (the gains (φ_∥, φ_⊥)) or [−5, 5]^d (the force), at a fixed scale. Its last
layer starts at zero, so the initial policy is prescribed control at the gains
``marl.gains`` (null: the stationary optimum's).

The value (``marl.value``) is ``physicist``: :class:`~pirl.modules.swarm.SwarmPhysicistValue`
at those gains, fixed (no critic loss), or ``critic``: a ``MultiAgentMLP`` trained by the
loss, per swimmer (``marl.centralised=false``: IPPO) or over every swimmer's input
(``true``: MAPPO). The loss is TorchRL's ``ClipPPOLoss`` with ``set_keys`` on the group's
keys and GAE(γ, λ) over each collected batch; the collector is TorchRL's ``Collector``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators
from tqdm.auto import tqdm

from pirl.agents.actor_critic import _step, anneal, batch_frames, budget_used, training_collector, whole_episodes
from pirl.agents.base import Trained
from pirl.agents.baselines import PhysicistBaselineConfig, tracked_gain
from pirl.agents.run_log import RunLog
from pirl.agents.swarm import MarlConfig, SwarmAgent, check_gains, default_gains, register_marl
from pirl.curve import LearningCurve
from pirl.envs.swarm import GROUP, SwarmEnv
from pirl.envs.swimmer import resolve_dtype
from pirl.modules.actor import ACTIVATIONS
from pirl.modules.swarm import SwarmPhysicistValue
from pirl.physics.config import ACTION_BOUND, FlowConfig
from pirl.physics.swarm import SwarmConfig
from pirl.validation import check_choice, check_int, check_layers, check_real

#: The group's keys the loss reads and the estimator writes.
KEYS = {
    "action": (GROUP, "action"),
    "reward": (GROUP, "reward"),
    "sample_log_prob": (GROUP, "action_log_prob"),
    "value": (GROUP, "state_value"),
    "done": (GROUP, "done"),
    "terminated": (GROUP, "terminated"),
    "advantage": (GROUP, "advantage"),
    "value_target": (GROUP, "value_target"),
}
VALUES = ("physicist", "critic")


@dataclass
class SwarmActorConfig:
    """The shared actor: MultiAgentMLP → TanhNormal over the action."""

    hidden: list[int] = field(default_factory=lambda: [16])
    activation: str = "tanh"
    #: also feed the swimmer's observation (vector actions always do); without it the gains
    #: are a function of the time to go, the form of the optimum φ_∥(t), φ_⊥(t)
    observe_separation: bool = False
    #: the standard deviation of each gain at the start (the scale is fixed)
    init_std: float = 0.3

    def validate(self, prefix: str = "marl.actor") -> SwarmActorConfig:
        check_layers(f"{prefix}.hidden", self.hidden)
        check_choice(f"{prefix}.activation", self.activation, ACTIVATIONS)
        # a smaller scale is a deterministic policy whose log-probabilities overflow float32
        check_real(f"{prefix}.init_std", self.init_std, low=1e-3, high=ACTION_BOUND)
        return self


@dataclass
class SwarmCriticConfig:
    """The learned critic (``marl.value=critic``)."""

    hidden: list[int] = field(default_factory=lambda: [64, 64])
    #: weight of the critic's loss
    coeff: float = 1.0

    def validate(self, prefix: str = "marl.critic") -> SwarmCriticConfig:
        check_layers(f"{prefix}.hidden", self.hidden)
        check_real(f"{prefix}.coeff", self.coeff, low=0.0, low_open=True)
        return self


@dataclass
class SwarmPPOConfig(MarlConfig):
    """Multi-agent clipped PPO (TorchRL ``ClipPPOLoss`` on the group's keys)."""

    name: str = "ppo"
    #: the advantage's value: ``physicist`` (the swarm's closed form, fixed) or ``critic``
    value: str = "physicist"
    #: the critic sees every swimmer's input (MAPPO) rather than its own (IPPO)
    centralised: bool = False
    #: the physicist's gains [φ_∥, φ_⊥] and the actor's initial ones (gain actions);
    #: null: the stationary optimum's, φ*(β) and φ*(β + λ)
    gains: list[float] | None = None
    #: the physicist's gains follow the actor's: after each update, the mean over the batch
    #: of its deterministic gains (value=physicist, gain actions), as ``baseline.track``
    #: does for one swimmer
    track: bool = False
    #: each swimmer's advantage the swarm's mean advantage: the policy gradient of the
    #: swimmers' mean cost (the team optimum's objective) rather than of each one's own,
    #: which leaves out what a swimmer's push does to the others' cohesion cost
    team_advantage: bool = False
    actor: SwarmActorConfig = field(default_factory=SwarmActorConfig)
    critic: SwarmCriticConfig = field(default_factory=SwarmCriticConfig)
    #: the clip range ε of the probability ratio
    clip_epsilon: float = 0.2
    #: passes over each collected batch
    epochs: int = 4
    #: minibatches per pass
    minibatches: int = 4

    def validate(self, prefix: str = "marl") -> SwarmPPOConfig:
        check_choice(f"{prefix}.value", self.value, VALUES)
        if self.centralised and self.value != "critic":
            raise ValueError(
                f"{prefix}.centralised=true centralises a learned critic: use {prefix}.value=critic, "
                f"got {prefix}.value={self.value} (the physicist reads the swarm's mean separation already)"
            )
        check_gains(f"{prefix}.gains", self.gains)
        if self.track and self.value != "physicist":
            raise ValueError(f"{prefix}.track=true moves the physicist's gains: use {prefix}.value=physicist")
        self.actor.validate(f"{prefix}.actor")
        self.critic.validate(f"{prefix}.critic")
        check_real(f"{prefix}.clip_epsilon", self.clip_epsilon, low=0.0, high=1.0, low_open=True)
        check_int(f"{prefix}.epochs", self.epochs, low=1, high=1000)
        check_int(f"{prefix}.minibatches", self.minibatches, low=1, high=1_000_000)
        return super().validate(prefix)


class SwarmFeatures(nn.Module):
    """Each swimmer's network input: its observation over s0 (if ``observe``), then the time
    to go (T − t)/T (the root's time, broadcast over the agent axis −2): [..., M, size]."""

    def __init__(self, flow: FlowConfig, swarm: SwarmConfig, observe: bool = True):
        super().__init__()
        self.s0, self.horizon, self.observe = flow.s0, flow.horizon, observe
        self.size = swarm.observation_dim(flow) * observe + 1

    def forward(self, observation: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        to_go = ((self.horizon - time) / self.horizon).unsqueeze(-2).expand(*observation.shape[:-1], 1)
        return torch.cat([observation / self.s0, to_go], -1) if self.observe else to_go


class _ActorNet(nn.Module):
    """features → shared MultiAgentMLP → (loc, scale), the scale a fixed buffer."""

    def __init__(self, features: SwarmFeatures, mlp: MultiAgentMLP, scale: torch.Tensor):
        super().__init__()
        self.features, self.mlp = features, mlp
        self.register_buffer("scale", scale)

    def forward(self, observation: torch.Tensor, time: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.mlp(self.features(observation, time))
        return loc, self.scale.to(loc.dtype).expand_as(loc)


class _CriticNet(nn.Module):
    def __init__(self, features: SwarmFeatures, mlp: MultiAgentMLP):
        super().__init__()
        self.features, self.mlp = features, mlp

    def forward(self, observation: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.features(observation, time))


def swarm_actor(
    flow: FlowConfig,
    swarm: SwarmConfig,
    *,
    hidden: list[int],
    activation: str,
    init_gains: list[float],
    init_std: float,
    observe_separation: bool = False,
    return_log_prob: bool = True,
) -> ProbabilisticActor:
    """The shared stochastic actor writing ``("agents", "action")``: gain actions start at
    ``init_gains`` (the TanhNormal's deterministic action ``5 tanh(loc)``), vector actions
    at zero force; each component's standard deviation is about ``init_std`` at the start.
    It reads the swimmer's observation with ``observe_separation`` or vector actions, and
    the time to go."""
    gain = flow.action_mode == "gain"
    width = 2 if gain else flow.dim
    features = SwarmFeatures(flow, swarm, observe=observe_separation or not gain)
    mlp = MultiAgentMLP(
        n_agent_inputs=features.size,
        n_agent_outputs=width,
        n_agents=swarm.swimmers,
        centralized=False,
        share_params=True,
        num_cells=list(hidden),
        activation_class=ACTIVATIONS[activation],
    )
    mean = torch.tensor(init_gains if gain else [0.0] * width, dtype=torch.float64) / ACTION_BOUND
    net = mlp.get_stateful_net()
    last = [m for m in net.modules() if isinstance(m, nn.Linear)][-1]
    with torch.no_grad():
        nn.init.zeros_(last.weight)
        last.bias.copy_(torch.atanh(mean))
    mlp.from_stateful_net(net)
    # TanhNormal(loc, scale) maps to 5 tanh(x): a component's std is about 5 (1 − mean²) scale
    scale = (init_std / (ACTION_BOUND * (1 - mean.square()))).float()
    return group_actor(_ActorNet(features, mlp, scale), [(GROUP, "observation"), "time"], TanhNormal, return_log_prob)


def group_actor(
    net: nn.Module, in_keys: list, distribution_class: type, return_log_prob: bool, **distribution_kwargs
) -> ProbabilisticActor:
    """``net`` (reading ``in_keys``, returning the loc and scale) as the swarm's
    ProbabilisticActor over ``("agents", "action")``, a ``distribution_class`` on
    ±ACTION_BOUND."""
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=in_keys, out_keys=[(GROUP, "loc"), (GROUP, "scale")]),
        in_keys=[(GROUP, "loc"), (GROUP, "scale")],
        out_keys=[KEYS["action"]],
        distribution_class=distribution_class,
        distribution_kwargs={"low": -ACTION_BOUND, "high": ACTION_BOUND, **distribution_kwargs},
        return_log_prob=return_log_prob,
        log_prob_key=KEYS["sample_log_prob"],
    )


def swarm_critic(flow: FlowConfig, swarm: SwarmConfig, hidden: list[int], centralised: bool) -> TensorDictModule:
    """A learned value per swimmer, ``("agents", "state_value")``: a shared MultiAgentMLP
    over the swimmer's input (IPPO) or every swimmer's (``centralised``: MAPPO)."""
    features = SwarmFeatures(flow, swarm)
    mlp = MultiAgentMLP(
        n_agent_inputs=features.size,
        n_agent_outputs=1,
        n_agents=swarm.swimmers,
        centralized=centralised,
        share_params=True,
        num_cells=list(hidden),
        activation_class=nn.Tanh,
    )
    return TensorDictModule(
        _CriticNet(features, mlp), in_keys=[(GROUP, "observation"), "time"], out_keys=[KEYS["value"]]
    )


def track(value: SwarmPhysicistValue, actor: ProbabilisticActor, data, members: int = 1) -> None:
    """``marl.track``: the physicist's gains (φ_∥, φ_⊥) ← the mean over the batch ``data`` of
    the just-updated actor's deterministic gains, each kept where the mode's value stays
    bounded (:func:`pirl.agents.baselines.tracked_gain`); in a population (``data``
    member-major over ``members``, the physicist :meth:`~SwarmPhysicistValue.stack`'s),
    each member's gains the mean over its own frames."""
    core = value.module
    states = data.reshape(-1).select(*actor.in_keys)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        gains = actor(states)[KEYS["action"]].reshape(members, -1, 2).to(core.phi).mean(1)
    margin = PhysicistBaselineConfig.track_margin
    core.phi.copy_(tracked_gain(core.phi, gains.view_as(core.phi), core.dtilde, float(core.nu), 1.0, margin))


def training_env(cfg, flow: FlowConfig, swarm: SwarmConfig, num_envs: int, seed) -> tuple[SwarmEnv, TransformedEnv]:
    """The training swarms (``seed``: one, or a population's list of members' blocks) and
    the env the collector steps, which sums each swimmer's episode reward."""
    base = SwarmEnv(
        flow,
        swarm=swarm,
        num_envs=num_envs,
        device=cfg.device,
        dtype=cfg.dtype,
        seed=seed,
        compile_flow=cfg.compile,
    )
    return base, TransformedEnv(base, RewardSum(in_keys=[KEYS["reward"]], out_keys=[(GROUP, "episode_reward")]))


def batch_figures(data, flow: FlowConfig, members: int = 1) -> list[tuple[int, float, float]]:
    """Per member of a member-major collected batch: the whole episodes it ended, the sum of
    their returns per swimmer and the mean centroid gain φ_∥ of its actions (one host read)."""
    done = whole_episodes(data, flow).reshape(members, -1)
    per_swimmer = data["next", GROUP, "episode_reward"].mean(-2).reshape(members, -1)
    returns = torch.where(done, per_swimmer, 0.0)
    gains = data[KEYS["action"]][..., 0].reshape(members, -1).mean(1).to(returns)
    rows = torch.stack([done.sum(1).to(returns), returns.sum(1), gains], 1).tolist()
    return [(int(ended), total, gain) for ended, total, gain in rows]


def curve_row(flow: FlowConfig, iteration: int, frames: int, episodes: int, figures) -> dict:
    """A ``curve.csv`` row of a member at ``iteration`` (``frames`` per batch), whose
    :func:`batch_figures` are ``figures``, ``episodes`` counted to the end of this batch."""
    ended, total, gain = figures
    return {
        "iteration": iteration,
        "env_steps": iteration * frames,
        "episodes": episodes,
        "mean_return": total / ended if ended else math.nan,
        "mean_gain": gain if flow.action_mode == "gain" else math.nan,
    }


@register_marl
class SwarmPPO(SwarmAgent):
    """The shared actor trained by ClipPPOLoss over the collector's batches (module doc)."""

    config_class = SwarmPPOConfig
    learns = True

    @property
    def gains(self) -> list[float]:
        return default_gains(self.flow, self.swarm, self.cfg.marl.gains, "marl.gains")

    @property
    def baseline(self) -> str:
        return self.cfg.marl.value

    @property
    def gamma(self) -> float:
        """The estimator's per-step discount: ``loss.gamma`` or (null) e^{−νΔ}."""
        return self.flow.gamma if self.cfg.loss.gamma is None else float(self.cfg.loss.gamma)

    def check(self) -> None:
        cfg = self.cfg
        default_gains(self.flow, self.swarm, cfg.marl.gains, "marl.gains")
        check_int("collector.rollout_steps", cfg.collector.rollout_steps, low=1, high=self.flow.n_steps)
        check_int("marl.minibatches", cfg.marl.minibatches, low=1, high=batch_frames(cfg))
        if cfg.train.resume is not False:
            raise ValueError(f"train.resume: a swarm run does not resume, got train.resume={cfg.train.resume}")
        if cfg.marl.track and self.flow.action_mode != "gain":
            raise ValueError("marl.track=true follows the actor's gains: it needs gain actions (flow.action_mode=gain)")
        if cfg.loss.relative_advantage:
            raise ValueError("loss.relative_advantage is not read by marl=ppo (the swarm's advantage is not rescaled)")

    def build_actor(self, return_log_prob: bool = True) -> ProbabilisticActor:
        """The shared actor of ``marl.actor``, starting at the gains ``marl.gains``."""
        actor = self.cfg.marl.actor
        return swarm_actor(
            self.flow,
            self.swarm,
            hidden=actor.hidden,
            activation=actor.activation,
            init_gains=self.gains,
            init_std=actor.init_std,
            observe_separation=actor.observe_separation,
            return_log_prob=return_log_prob,
        ).to(resolve_dtype(self.cfg.dtype))

    def build_value(self, env: SwarmEnv) -> TensorDictModuleBase:
        """The advantage's value on ``env`` (the training env): the physicist or a critic."""
        marl = self.cfg.marl
        if marl.value == "physicist":  # at the estimator's discount rate ν = −ln(γ)/Δ: it values the
            # return the advantage is computed for
            return SwarmPhysicistValue.from_env(env, self.gains, nu=-math.log(self.gamma) / self.flow.delta)
        critic = swarm_critic(self.flow, self.swarm, marl.critic.hidden, marl.centralised)
        return critic.to(resolve_dtype(self.cfg.dtype))

    def loss_kwargs(self) -> dict:
        """ClipPPOLoss's options of ``marl`` and ``loss``; the physicist's critic loss off."""
        cfg = self.cfg
        entropy = float(cfg.loss.entropy_coeff)
        return {
            "clip_epsilon": float(cfg.marl.clip_epsilon),
            "entropy_bonus": entropy > 0,
            "entropy_coeff": entropy,
            "critic_coeff": float(cfg.marl.critic.coeff) if cfg.marl.value == "critic" else 0.0,
            "normalize_advantage": bool(cfg.loss.normalize_advantage),
            "functional": False,  # no parameter swap per call: nothing here needs a functional copy
        }

    def build_loss(self, actor: ProbabilisticActor, value: TensorDictModuleBase, **kwargs) -> ClipPPOLoss:
        """ClipPPOLoss on the group's keys with GAE(γ, λ), at :meth:`loss_kwargs` updated by ``kwargs``."""
        cfg = self.cfg
        loss = ClipPPOLoss(actor, value, **(self.loss_kwargs() | kwargs))
        loss.set_keys(**KEYS)
        loss.make_value_estimator(ValueEstimators.GAE, gamma=self.gamma, lmbda=float(cfg.loss.lmbda))
        return loss

    def policy(self, env, trained=None):
        actor = self.build_actor(return_log_prob=False)
        actor.load_state_dict(trained.state_dict())
        return actor.to(env.device)

    def train(self, out_dir: Path, progress: bool = True) -> Trained:
        """TorchRL's Collector over one batched SwarmEnv; ``curve.csv`` every
        ``train.checkpoint_every`` iterations and at the end (no checkpoint: no resuming)."""
        cfg, flow = self.cfg, self.flow
        started = time.perf_counter()
        base, env = training_env(cfg, flow, self.swarm, cfg.collector.num_envs, int(cfg.seed))
        actor = self.build_actor().to(env.device)
        value = self.build_value(base).to(env.device)
        loss = self.build_loss(actor, value)
        params = list(loss.parameters())
        optim = torch.optim.Adam(params, lr=cfg.optim.lr)
        frames_per_batch = batch_frames(cfg)
        collector = training_collector(cfg, env, actor, flow.n_steps)
        if cfg.collector.desynchronize:  # after the collector's own reset
            base.desynchronize()
        curve, episodes = LearningCurve(), 0
        run_log = RunLog(cfg, out_dir)
        bar = tqdm(total=cfg.train.episodes, desc="training", unit="ep", disable=not progress)
        for iteration, data in enumerate(collector, start=1):
            (figures,) = batch_figures(data, flow)
            episodes += figures[0]
            curve.append(**curve_row(flow, iteration, frames_per_batch, episodes, figures))
            run_log.update(curve)
            anneal(optim, cfg, iteration, flow.n_steps)
            self.optimise(loss, optim, params, data, iteration)
            if cfg.marl.track:
                track(value, actor, data)
            collector.update_policy_weights_()
            bar.update(budget_used(cfg, iteration, flow.n_steps) - bar.n)
            if iteration % cfg.train.checkpoint_every == 0:
                curve.write(out_dir)
        bar.close()
        run_log.update(curve, final=True)
        curve.write(out_dir)
        collector.shutdown()
        final = {"final_phi": value.module.phi.tolist()} if cfg.marl.track else {}
        return Trained(actor, curve, time.perf_counter() - started, final)

    def estimate(self, loss: ClipPPOLoss, data, iteration: int) -> None:
        """GAE over the collected batch ``data`` (with ``marl.team_advantage``, each swimmer's
        advantage then the mean over the swarm's); a non-finite value or advantage raises."""
        with torch.no_grad():
            loss.value_estimator(data)
        if self.cfg.marl.team_advantage:
            advantage = data[KEYS["advantage"]]
            data[KEYS["advantage"]] = advantage.mean(-2, keepdim=True).expand_as(advantage).clone()
        for key in ("value", "advantage"):
            if not torch.isfinite(data[KEYS[key]]).all():
                raise FloatingPointError(f"iteration {iteration}: the batch's {KEYS[key]!r} is not finite")

    def optimise(self, loss: ClipPPOLoss, optim, params: list, data, iteration: int) -> None:
        """GAE over the batch, then ``marl.epochs`` passes in ``marl.minibatches`` random minibatches."""
        self.estimate(loss, data, iteration)
        flat = data.reshape(-1)
        marl = self.cfg.marl
        for _ in range(marl.epochs):
            for frames in torch.randperm(flat.numel()).chunk(marl.minibatches):
                _step(loss, optim, params, flat[frames], self.cfg.optim.max_grad_norm, iteration)
