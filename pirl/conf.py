"""Structured configs: the schemas behind the YAML files under ``conf/``.

Hydra checks every key and type against these dataclasses at start-up (a typo or a
wrong type is Hydra's own error); :func:`validate` then checks the ranges and raises
``ValueError`` naming the full key, before any compute.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from pirl.physics.config import FLOW_CONFIGS, FlowConfig
from pirl.validation import check_choice, check_int

#: The repository's ``conf/`` directory (Hydra's primary config path).
CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@dataclass
class EvalConfig:
    """How a policy is evaluated."""

    episodes: int = 1000
    #: environments stepped at once (episodes are run in batches of this size).
    num_envs: int = 1000
    deterministic: bool = True

    def validate(self, prefix: str = "eval") -> EvalConfig:
        check_int(f"{prefix}.episodes", self.episodes, low=1, high=10_000_000)
        check_int(f"{prefix}.num_envs", self.num_envs, low=1, high=10_000_000)
        return self


@dataclass
class AgentConfig:
    """Common to every agent."""

    name: str = MISSING


@dataclass
class PrescribedAgentConfig(AgentConfig):
    """Prescribed control a = φ s at a fixed gain (``phi: null`` is the flow's φ*)."""

    name: str = "pc"
    phi: float | None = None


@dataclass
class OptimalAgentConfig(AgentConfig):
    """The optimal linear control of white BK, a = P(t) s (Riccati)."""

    name: str = "optimal"


@dataclass
class ActorConfig:
    """The learned actor: MLP over swimmer features → TanhNormal over the action."""

    hidden: list[int] = field(default_factory=lambda: [64, 64])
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


@dataclass
class A2CAgentConfig(AgentConfig):
    """Advantage actor-critic (TorchRL ``A2CLoss``); ``baseline`` picks the critic."""

    name: str = "a2c"
    actor: ActorConfig = field(default_factory=ActorConfig)
    #: gradient steps on each collected batch
    updates_per_batch: int = 1
    #: path of a checkpoint to load the actor from (``pirl.evaluate``)
    checkpoint: str | None = None


@dataclass
class PPOAgentConfig(A2CAgentConfig):
    """Clipped PPO (TorchRL ``ClipPPOLoss``)."""

    name: str = "ppo"
    clip_epsilon: float = 0.2
    epochs: int = 4
    minibatches: int = 4


@dataclass
class HybridAgentConfig(A2CAgentConfig):
    """The trained actor with a fallback to fixed-φ control while the mean physicist
    advantage over the last ``window`` steps is below ``threshold``."""

    name: str = "hybrid"
    window: int = 10
    threshold: float = 0.0
    #: fallback gain; null is the baseline's φ
    phi: float | None = None


@dataclass
class APPaperAgentConfig(AgentConfig):
    """The authors' actor-physicist: one env, actor 3×32 ReLU on the raw observation,
    Adam at ``lr``, one update per env step over the episode so far, advantage
    r + V(s') − V(s) with the physicist at a fixed φ."""

    name: str = "ap_paper"
    hidden: list[int] = field(default_factory=lambda: [32, 32, 32])
    lr: float = 1e-5
    checkpoint: str | None = None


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


@dataclass
class CriticBaselineConfig(BaselineConfig):
    """An MLP critic (TorchRL ``ValueOperator``) trained by the loss."""

    name: str = "critic"
    hidden: list[int] = field(default_factory=lambda: [64, 64])
    coeff: float = 1.0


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


@dataclass
class OptimConfig:
    """Adam."""

    lr: float = 3e-3
    max_grad_norm: float = 1.0


@dataclass
class LossConfig:
    """Value estimator and loss weights."""

    #: discount per env step; null is e^{−νΔ}. The default 1 optimises the paper's
    #: metric, the undiscounted sum of the (internally discounted) step rewards.
    gamma: float | None = 1.0
    #: GAE λ (0 is TD(0), the one-step improvement of the physicist's policy)
    lmbda: float = 0.8
    entropy_coeff: float = 0.0
    normalize_advantage: bool = False
    #: with the physicist baseline, divide the advantage by |V_φ(s)| (a scale-free
    #: advantage: each state weighs the same whatever its separation)
    relative_advantage: bool = False


@dataclass
class LoggerConfig:
    """TorchRL logger: ``csv`` (default), ``tensorboard``, ``wandb`` or ``none``."""

    backend: str = "csv"


@dataclass
class TrainConfig:
    """The training budget and checkpointing."""

    episodes: int = 250
    checkpoint_every: int = 10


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


def validate_common(cfg: DictConfig) -> None:
    """Range checks of the keys every entry point shares."""
    check_int("seed", cfg.seed, low=0, high=2**63 - 1)
    check_choice("dtype", cfg.dtype, ("float32", "float64"))
    if not str(cfg.device).startswith(("cpu", "cuda")):
        raise ValueError(f"device must be 'cpu' or 'cuda[:N]', got {cfg.device!r}")
    OmegaConf.to_object(cfg.eval).validate("eval")
    if cfg.threads is not None:
        torch.set_num_threads(check_int("threads", cfg.threads, low=1, high=1024))
