"""The config groups every agent shares: evaluation, collection, optimiser, loss, logger
and the training budget, each a dataclass that checks its own fields."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from typing import Any

from pirl.validation import check_choice, check_int, check_real


@dataclass
class EvalConfig:
    """How a policy is evaluated."""

    episodes: int = 1000
    #: environments stepped at once (episodes are run in batches of this size).
    num_envs: int = 1000
    #: act with the policy's deterministic action (the mode), not a sample
    deterministic: bool = True
    #: after training, also evaluate prescribed control at the run's gain on the same
    #: episodes (eval.json's ``reference``, the learning curve's reference line)
    reference: bool = True

    def validate(self, prefix: str = "eval") -> EvalConfig:
        check_int(f"{prefix}.episodes", self.episodes, low=2, high=10_000_000)  # 2 for a standard error
        check_int(f"{prefix}.num_envs", self.num_envs, low=1, high=10_000_000)
        return self


@dataclass
class CollectorConfig:
    """``torchrl.collectors.Collector`` over one batched env."""

    num_envs: int = 64
    #: env steps per environment in each collected batch
    rollout_steps: int = 10
    #: cut each env's first episode at a random step so that batches cover all times
    desynchronize: bool = True

    def validate(self, prefix: str = "collector") -> CollectorConfig:
        check_int(f"{prefix}.num_envs", self.num_envs, low=1, high=1_000_000)
        check_int(f"{prefix}.rollout_steps", self.rollout_steps, low=1, high=1_000_000)
        return self


@dataclass
class OptimConfig:
    """Adam."""

    #: learning rate
    lr: float = 3e-3
    #: gradients are clipped to this global norm
    max_grad_norm: float = 1.0
    #: decay the learning rate linearly from ``lr`` towards 0 over the run's iterations
    #: (the ``anneal_lr`` of TorchRL's PPO and A2C scripts): fast early, settled at the end
    anneal_lr: bool = False

    def validate(self, prefix: str = "optim") -> OptimConfig:
        check_real(f"{prefix}.lr", self.lr, low=0.0, high=1.0, low_open=True)
        check_real(f"{prefix}.max_grad_norm", self.max_grad_norm, low=0.0, low_open=True)
        return self


def lr_scale(optim: OptimConfig, iteration: int, iterations: int) -> float:
    """The factor on ``optim.lr`` of the updates after collecting batch ``iteration`` (1, 2, …)
    of ``iterations``: a function of the iteration alone, so a resumed run continues it."""
    return 1.0 - (iteration - 1) / iterations if optim.anneal_lr else 1.0


@dataclass
class LossConfig:
    """Value estimator and loss weights. An option that the run's agent and baseline do
    not read must stay at its default (:func:`pirl.agents.check_run` says which)."""

    #: discount per env step; null is e^{−νΔ}. The default 1 optimises the paper's
    #: metric, the undiscounted sum of the (internally discounted) step rewards.
    gamma: float | None = 1.0
    #: GAE λ (0 is TD(0), the one-step improvement of the physicist's policy; 1, the
    #: default, is the Monte-Carlo return over the collected batch, the value
    #: bootstrapping only at its end)
    lmbda: float = 1.0
    #: weight of the policy's entropy bonus (0: none)
    entropy_coeff: float = 0.0
    #: standardise each minibatch's advantage (ClipPPOLoss's option: agent=ppo only)
    normalize_advantage: bool = False
    #: divide the advantage by |s|² (a scale-free advantage: each state weighs the same
    #: whatever its separation; a2c, ppo, hybrid)
    relative_advantage: bool = False

    def validate(self, prefix: str = "loss") -> LossConfig:
        if self.gamma is not None:
            check_real(f"{prefix}.gamma", self.gamma, low=0.0, high=1.0, low_open=True)
        check_real(f"{prefix}.lmbda", self.lmbda, low=0.0, high=1.0)
        check_real(f"{prefix}.entropy_coeff", self.entropy_coeff, low=0.0)
        return self


#: The logger backends (TorchRL's ``get_logger`` names, and ``none``).
LOGGER_BACKENDS = ("csv", "tensorboard", "wandb", "none")
#: The module each optional backend needs, installed with ``pip install 'pirl[<backend>]'``.
LOGGER_EXTRAS = {"tensorboard": "tensorboard", "wandb": "wandb"}


@dataclass
class LoggerConfig:
    """TorchRL logger: ``csv`` (default), ``tensorboard``, ``wandb`` or ``none``."""

    backend: str = "csv"
    #: send the learning curve's new rows to the logger every this many iterations
    log_every: int = 10

    def validate(self, prefix: str = "logger") -> LoggerConfig:
        check_choice(f"{prefix}.backend", self.backend, LOGGER_BACKENDS)
        check_int(f"{prefix}.log_every", self.log_every, low=1, high=1_000_000)
        module = LOGGER_EXTRAS.get(self.backend)
        if module is not None and importlib.util.find_spec(module) is None:
            raise ValueError(
                f"{prefix}.backend={self.backend} needs the {module} package, which is not installed: "
                f"pip install 'pirl[{self.backend}]' (or {prefix}=csv)"
            )
        return self


#: The values of ``train.resume``.
RESUME_MODES = (False, True, "auto")


@dataclass
class TrainConfig:
    """The training budget and checkpointing."""

    #: the budget, in episodes' worth of env steps (T/Δ steps each)
    episodes: int = 250
    #: rewrite checkpoint.pt (and curve.csv) every this many iterations
    checkpoint_every: int = 10
    #: continue from the run directory's checkpoint.pt (give it: hydra.run.dir=<dir>):
    #: true (it must be there), auto (start from scratch where there is none) or false
    resume: Any = False

    def validate(self, prefix: str = "train") -> TrainConfig:
        check_choice(f"{prefix}.resume", self.resume, RESUME_MODES)
        check_int(f"{prefix}.episodes", self.episodes, low=1, high=10_000_000)
        check_int(f"{prefix}.checkpoint_every", self.checkpoint_every, low=1, high=10_000_000)
        return self
