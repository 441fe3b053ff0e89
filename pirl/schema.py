"""Structured configs: the schemas behind the YAML files under ``conf/``.

Hydra checks every key and type against these dataclasses at start-up (a typo or a
wrong type is Hydra's own error); :func:`flow_from` and :func:`validate_common` then
check the ranges, each group with its dataclass's ``validate(prefix)``, and raise
``ValueError`` naming the full key, the value and the allowed range, before any compute.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from hydra import compose, initialize_config_module
from hydra.core.config_store import ConfigStore
from hydra.core.global_hydra import GlobalHydra
from omegaconf import MISSING, DictConfig, OmegaConf

from pirl.modules.actor import ACTIVATIONS
from pirl.physics.config import ACTION_BOUND, FLOW_CONFIGS, FlowConfig
from pirl.validation import check_choice, check_int, check_layers, check_real

#: Where Hydra finds pirl's configs in every install: the package ``pirl.conf``
#: (the repository's top-level ``conf/``, installed as package data).
CONFIG_PATH = "pkg://pirl.conf"


@dataclass
class EvalConfig:
    """How a policy is evaluated."""

    episodes: int = 1000
    #: environments stepped at once (episodes are run in batches of this size).
    num_envs: int = 1000
    deterministic: bool = True

    def validate(self, prefix: str = "eval") -> EvalConfig:
        check_int(f"{prefix}.episodes", self.episodes, low=2, high=10_000_000)  # 2 for a standard error
        check_int(f"{prefix}.num_envs", self.num_envs, low=1, high=10_000_000)
        return self


def _check_optional_gain(name: str, value: float | None) -> None:
    if value is not None:
        check_real(name, value, low=-ACTION_BOUND, high=ACTION_BOUND)


def _check_schema(group: str, node: Any, schemas: dict[str, type]) -> None:
    """Raise unless ``node.name`` is the option whose schema ``node`` is (a changed
    ``<group>.name`` would run one agent with another's parameters)."""
    check_choice(f"{group}.name", node.name, schemas)
    if type(node) is not schemas[node.name]:
        raise ValueError(
            f"{group}.name={node.name!r} does not match the {type(node).__name__} parameters: "
            f"choose the option with {group}={node.name}, not {group}.name"
        )


@dataclass
class AgentConfig:
    """Common to every agent."""

    name: str = MISSING

    def validate(self, prefix: str = "agent") -> AgentConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        _check_schema(prefix, self, AGENT_CONFIGS)
        return self


@dataclass
class PrescribedAgentConfig(AgentConfig):
    """Prescribed control a = φ s at a fixed gain (``phi: null`` is the flow's φ*)."""

    name: str = "pc"
    phi: float | None = None

    def validate(self, prefix: str = "agent") -> PrescribedAgentConfig:
        _check_optional_gain(f"{prefix}.phi", self.phi)
        return super().validate(prefix)


@dataclass
class OptimalAgentConfig(AgentConfig):
    """The optimal linear control of white BK, a = P(t) s (Riccati)."""

    name: str = "optimal"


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
            # strictly inside the TanhNormal's (−5, 5): its mean starts at atanh(init_gain/5)
            check_real(f"{prefix}.init_gain", self.init_gain, low=-4.99, high=4.99)
        # a smaller scale is a deterministic policy whose log-probabilities overflow float32
        check_real(f"{prefix}.init_std", self.init_std, low=1e-3, high=ACTION_BOUND)
        return self


@dataclass
class A2CAgentConfig(AgentConfig):
    """Advantage actor-critic (TorchRL ``A2CLoss``); ``baseline`` picks the critic."""

    name: str = "a2c"
    actor: ActorConfig = field(default_factory=ActorConfig)
    #: gradient steps on each collected batch
    updates_per_batch: int = 1
    #: path of a checkpoint to load the actor from (``pirl.evaluate``)
    checkpoint: str | None = None

    def validate(self, prefix: str = "agent") -> A2CAgentConfig:
        self.actor.validate(f"{prefix}.actor")
        check_int(f"{prefix}.updates_per_batch", self.updates_per_batch, low=1, high=1000)
        return super().validate(prefix)


@dataclass
class PPOAgentConfig(A2CAgentConfig):
    """Clipped PPO (TorchRL ``ClipPPOLoss``)."""

    name: str = "ppo"
    clip_epsilon: float = 0.2
    epochs: int = 4
    minibatches: int = 4

    def validate(self, prefix: str = "agent") -> PPOAgentConfig:
        check_real(f"{prefix}.clip_epsilon", self.clip_epsilon, low=0.0, high=1.0, low_open=True)
        check_int(f"{prefix}.epochs", self.epochs, low=1, high=1000)
        check_int(f"{prefix}.minibatches", self.minibatches, low=1, high=1_000_000)
        return super().validate(prefix)


@dataclass
class HybridAgentConfig(A2CAgentConfig):
    """The trained actor with a fallback to fixed-φ control while the mean physicist
    advantage over the last ``window`` steps is below ``threshold``."""

    name: str = "hybrid"
    window: int = 10
    threshold: float = 0.0
    #: fallback gain; null is the baseline's φ
    phi: float | None = None

    def validate(self, prefix: str = "agent") -> HybridAgentConfig:
        check_int(f"{prefix}.window", self.window, low=1, high=1_000_000)
        check_real(f"{prefix}.threshold", self.threshold)
        _check_optional_gain(f"{prefix}.phi", self.phi)
        return super().validate(prefix)


@dataclass
class APPaperAgentConfig(AgentConfig):
    """The authors' actor-physicist: one env per learner, actor 3×32 ReLU on the raw
    observation, Adam at ``lr``, one update per env step over the episode so far,
    advantage r + V(s') − V(s) with the physicist at a fixed φ.

    ``learners`` independent learners (the seeds) train per physicist gain of
    ``phis`` (null: ``[baseline.phi]``), all in one process (:mod:`pirl.agents.ap_paper`)."""

    name: str = "ap_paper"
    hidden: list[int] = field(default_factory=lambda: [32, 32, 32])
    lr: float = 1e-5
    checkpoint: str | None = None
    #: independent learners per physicist gain
    learners: int = 1
    #: the physicists' gains, one group of ``learners`` learners each; null: [baseline.phi]
    phis: list[float] | None = None

    def validate(self, prefix: str = "agent") -> APPaperAgentConfig:
        check_int(f"{prefix}.learners", self.learners, low=1, high=100_000)
        if self.phis is not None:
            if not self.phis:
                raise ValueError(f"{prefix}.phis must be null or a non-empty list of gains, got []")
            for j, phi in enumerate(self.phis):
                _check_optional_gain(f"{prefix}.phis[{j}]", phi)
        return super().validate(prefix)


AGENT_CONFIGS: dict[str, type[AgentConfig]] = {
    "pc": PrescribedAgentConfig,
    "optimal": OptimalAgentConfig,
    "a2c": A2CAgentConfig,
    "ppo": PPOAgentConfig,
    "hybrid": HybridAgentConfig,
    "ap_paper": APPaperAgentConfig,
}
#: Agents whose actor is trained (the others have nothing to learn).
LEARNING_AGENTS = ("a2c", "ppo", "hybrid", "ap_paper")


@dataclass
class BaselineConfig:
    """The value used for the advantage."""

    name: str = MISSING

    def validate(self, prefix: str = "baseline") -> BaselineConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        _check_schema(prefix, self, BASELINE_CONFIGS)
        return self


@dataclass
class PhysicistBaselineConfig(BaselineConfig):
    """The BK closed form V_φ at a fixed φ (null: the flow's φ*). ``dtilde``: ``auto``
    (default) is 2λ̄₁(1 + 2/d) from the flow's own finite-time Lyapunov exponent
    (cached in the run directory; 0.29 on bk_colored, 0.45 on abc), null the flow's
    D(d+2)(d−1) (the paper's choice: 0.4 and 1.0), a number is taken as given."""

    name: str = "physicist"
    phi: float | None = None
    dtilde: Any = "auto"
    #: where ``dtilde=auto`` caches its estimate (null: the run directory); a sweep
    #: that shares one directory estimates D̃ once per flow and seed
    cache_dir: str | None = None

    def validate(self, prefix: str = "baseline") -> PhysicistBaselineConfig:
        _check_optional_gain(f"{prefix}.phi", self.phi)
        if self.dtilde is not None and self.dtilde != "auto":
            allowed = "'auto', null or a real number in (0, 100]"
            if isinstance(self.dtilde, bool) or not isinstance(self.dtilde, (int, float)):
                raise ValueError(f"{prefix}.dtilde must be {allowed}, got {self.dtilde!r}")
            check_real(f"{prefix}.dtilde", self.dtilde, low=0.0, high=100.0, low_open=True)
        return super().validate(prefix)


@dataclass
class CriticBaselineConfig(BaselineConfig):
    """An MLP critic (TorchRL ``ValueOperator``) trained by the loss."""

    name: str = "critic"
    hidden: list[int] = field(default_factory=lambda: [64, 64])
    coeff: float = 1.0

    def validate(self, prefix: str = "baseline") -> CriticBaselineConfig:
        check_layers(f"{prefix}.hidden", self.hidden)
        check_real(f"{prefix}.coeff", self.coeff, low=0.0, low_open=True)
        return super().validate(prefix)


@dataclass
class NoBaselineConfig(BaselineConfig):
    """A zero value: the advantage is the return-to-go (REINFORCE)."""

    name: str = "none"


BASELINE_CONFIGS: dict[str, type[BaselineConfig]] = {
    "physicist": PhysicistBaselineConfig,
    "critic": CriticBaselineConfig,
    "none": NoBaselineConfig,
}


@dataclass
class CollectorConfig:
    """``torchrl.collectors.Collector`` over one batched env."""

    num_envs: int = 64
    #: env steps per environment in each collected batch
    rollout_steps: int = 10
    #: cut each env's first episode at a random step so that batches cover all times
    desynchronize: bool = True

    def validate(self, prefix: str = "collector") -> CollectorConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        check_int(f"{prefix}.num_envs", self.num_envs, low=1, high=1_000_000)
        check_int(f"{prefix}.rollout_steps", self.rollout_steps, low=1, high=1_000_000)
        return self


@dataclass
class OptimConfig:
    """Adam."""

    lr: float = 3e-3
    max_grad_norm: float = 1.0

    def validate(self, prefix: str = "optim") -> OptimConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        check_real(f"{prefix}.lr", self.lr, low=0.0, high=1.0, low_open=True)
        check_real(f"{prefix}.max_grad_norm", self.max_grad_norm, low=0.0, low_open=True)
        return self


@dataclass
class LossConfig:
    """Value estimator and loss weights."""

    #: discount per env step; null is e^{−νΔ}. The default 1 optimises the paper's
    #: metric, the undiscounted sum of the (internally discounted) step rewards.
    gamma: float | None = 1.0
    #: GAE λ (0 is TD(0), the one-step improvement of the physicist's policy; 1, the
    #: default, is the Monte-Carlo return over the collected batch, the value
    #: bootstrapping only at its end)
    lmbda: float = 1.0
    entropy_coeff: float = 0.0
    #: standardise each minibatch's advantage (ClipPPOLoss's option: agent=ppo only)
    normalize_advantage: bool = False
    #: with the physicist baseline, divide the advantage by |V_φ(s)| (a scale-free
    #: advantage: each state weighs the same whatever its separation; a2c, ppo, hybrid)
    relative_advantage: bool = False

    def validate(self, prefix: str = "loss") -> LossConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        if self.gamma is not None:
            check_real(f"{prefix}.gamma", self.gamma, low=0.0, high=1.0, low_open=True)
        check_real(f"{prefix}.lmbda", self.lmbda, low=0.0, high=1.0)
        check_real(f"{prefix}.entropy_coeff", self.entropy_coeff, low=0.0)
        return self


@dataclass
class LoggerConfig:
    """TorchRL logger: ``csv`` (default), ``tensorboard``, ``wandb`` or ``none``."""

    backend: str = "csv"

    def validate(self, prefix: str = "logger") -> LoggerConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        check_choice(f"{prefix}.backend", self.backend, ("csv", "tensorboard", "wandb", "none"))
        return self


@dataclass
class TrainConfig:
    """The training budget and checkpointing."""

    episodes: int = 250
    checkpoint_every: int = 10
    #: continue from the run directory's checkpoint.pt (give it: hydra.run.dir=<dir>)
    resume: bool = False


@dataclass
class RunConfig:
    """The schema of ``python -m pirl.train`` and ``python -m pirl.evaluate``."""

    flow: Any = MISSING
    agent: Any = MISSING
    baseline: Any = MISSING
    eval: EvalConfig = field(default_factory=EvalConfig)
    seed: int = 0
    device: str = "cpu"
    dtype: str = "float32"
    #: torch intra-op threads (small batches run fastest on one; null keeps torch's)
    threads: int | None = 1
    #: torch.compile the flows' substep loop (pays off at thousands of envs)
    compile: bool = False
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def register_configs() -> None:
    """Register the schemas: ``base_<name>`` in every group, and ``run_schema``."""
    cs = ConfigStore.instance()
    for name, node in FLOW_CONFIGS.items():
        cs.store(group="flow", name=f"base_{name}", node=node)
    for name, node in AGENT_CONFIGS.items():
        cs.store(group="agent", name=f"base_{name}", node=node)
    for name, node in BASELINE_CONFIGS.items():
        cs.store(group="baseline", name=f"base_{name}", node=node)
    groups = {"eval": EvalConfig, "collector": CollectorConfig, "optim": OptimConfig, "loss": LossConfig}
    groups |= {"logger": LoggerConfig, "train": TrainConfig}
    for group, node in groups.items():
        cs.store(group=group, name=f"base_{group}", node=node)
    cs.store(name="run_schema", node=RunConfig)


def flow_from(cfg: DictConfig) -> FlowConfig:
    """The validated :class:`FlowConfig` of a composed config."""
    flow = OmegaConf.to_object(cfg.flow)
    if not isinstance(flow, FlowConfig):
        raise ValueError(f"flow must be one of {list(FLOW_CONFIGS)}, got {cfg.flow!r}")
    return flow.validate("flow")


#: The groups whose dataclass checks itself with ``validate(prefix)``.
VALIDATED_GROUPS = ("agent", "baseline", "collector", "optim", "loss", "logger", "eval")


def validate_common(cfg: DictConfig) -> None:
    """Range checks of every key but the flow's (:func:`flow_from`): the run's own
    keys, then every group; the cross-group ones are ``pirl.agents.check_combination``."""
    check_int("seed", cfg.seed, low=0, high=2**63 - 1)
    check_choice("dtype", cfg.dtype, ("float32", "float64"))
    if not str(cfg.device).startswith(("cpu", "cuda")):
        raise ValueError(f"device must be 'cpu' or 'cuda[:N]', got {cfg.device!r}")
    for group in VALIDATED_GROUPS:
        OmegaConf.to_object(cfg[group]).validate(group)
    if cfg.agent.name == "ap_paper":
        check_layers("agent.hidden", cfg.agent.hidden)
        check_real("agent.lr", cfg.agent.lr, low=0.0, high=1.0, low_open=True)
    check_int("train.episodes", cfg.train.episodes, low=1, high=10_000_000)
    check_int("train.checkpoint_every", cfg.train.checkpoint_every, low=1, high=10_000_000)
    if cfg.threads is not None:
        torch.set_num_threads(check_int("threads", cfg.threads, low=1, high=1024))


def compose_config(config_name: str, overrides: list[str] | tuple[str, ...] = ()) -> DictConfig:
    """The composed ``conf/<config_name>.yaml`` with ``overrides``, outside a Hydra app
    (tests, the bench, the report's figures); inside a running one, from its search path."""
    register_configs()
    if GlobalHydra.instance().is_initialized():
        return compose(config_name, overrides=list(overrides))
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        return compose(config_name, overrides=list(overrides))
