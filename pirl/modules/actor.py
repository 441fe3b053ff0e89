"""The learned actor: an MLP over swimmer features → TanhNormal over the action."""

from __future__ import annotations

import math

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

from pirl.physics.config import ACTION_BOUND, FlowConfig

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


class SwimmerFeatures(nn.Module):
    r"""Features of the observation a gain policy can use at any scale.

    Gain mode (rotation-invariant): :math:`\log(|s|/s_0)`, then for an observed
    relative velocity u the stretching rate :math:`s·u/|s|^2` and :math:`|u|/|s|`.
    Vector mode: the raw observation scaled by 1/s0 and :math:`\log(|s|/s_0)`.
    With ``observe_time``, the time to go (T − t)/T is appended; without
    ``observe_separation`` (gain mode) the log-separation is left out, and the gain
    is a function of time (and of the velocity features), the form of the optimal
    control a = P(t) s of white BK.
    """

    def __init__(self, config: FlowConfig, observe_time: bool, observe_separation: bool = True):
        super().__init__()
        self.dim, self.s0, self.horizon = config.dim, config.s0, config.horizon
        self.velocity = "relative_velocity" in config.observe
        self.vector = config.action_mode == "vector"
        self.observe_time = observe_time
        self.observe_separation = observe_separation or self.vector
        observed = config.dim * len(config.observe) if self.vector else 2 * self.velocity
        self.size = observed + self.observe_separation + observe_time
        if self.size == 0:
            raise ValueError("the actor observes nothing: set agent.actor.observe_time or observe_separation")

    def forward(self, observation: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        s = observation[..., : self.dim]
        s2 = s.square().sum(-1, keepdim=True).clamp_min(torch.finfo(s.dtype).tiny)
        parts = [0.5 * torch.log(s2 / self.s0**2)] if self.observe_separation else []
        if self.vector:
            parts.insert(0, observation / self.s0)
        elif self.velocity:
            u = observation[..., self.dim : 2 * self.dim]
            parts += [(s * u).sum(-1, keepdim=True) / s2, (u.square().sum(-1, keepdim=True) / s2).sqrt()]
        if self.observe_time:
            parts.append((self.horizon - time) / self.horizon)
        return torch.cat(parts, -1)


class _ActorNet(nn.Module):
    """features → MLP → (loc, scale): the scale is learned per state, or a fixed buffer."""

    def __init__(self, features: nn.Module, mlp: nn.Module, extractor: nn.Module | None, scale: float):
        super().__init__()
        self.features, self.mlp, self.extractor = features, mlp, extractor
        self.register_buffer("scale", torch.tensor(scale))

    def forward(self, observation: torch.Tensor, time: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.mlp(self.features(observation, time))
        if self.extractor is not None:
            return self.extractor(out)
        return out, self.scale.to(out.dtype).expand_as(out)


def gain_actor(
    config: FlowConfig,
    *,
    hidden: list[int] | tuple[int, ...] = (64, 64),
    activation: str = "tanh",
    observe_time: bool = True,
    init_gain: float = 0.0,
    init_std: float = 0.5,
    raw_inputs: bool = False,
    learn_scale: bool = True,
    observe_separation: bool = True,
) -> ProbabilisticActor:
    """A stochastic actor over φ ∈ [−5, 5] (or the force in [−5, 5]^d).

    The last layer starts at zero weight, so the initial policy is the gain
    ``init_gain`` (the force ``init_gain · s`` is not representable in vector mode:
    there the mean force starts at 0) with standard deviation about ``init_std``.
    ``raw_inputs=True`` feeds the observation (and time) unchanged, as the paper does.
    ``learn_scale=False`` keeps the exploration scale fixed at its initial value, so
    the deterministic policy (the TanhNormal's ``ACTION_BOUND · tanh(loc)``) is the
    policy that was trained, rather than a loc left behind by a widening scale.
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"agent.actor.activation must be one of {list(ACTIVATIONS)}, got {activation!r}")
    action_dim = 1 if config.action_mode == "gain" else config.dim
    if raw_inputs:
        features = _RawInputs(config, observe_time)
    else:
        features = SwimmerFeatures(config, observe_time, observe_separation)
    mlp = MLP(
        in_features=features.size,
        out_features=(2 if learn_scale else 1) * action_dim,
        num_cells=list(hidden),
        activation_class=ACTIVATIONS[activation],
    )
    last = mlp[-1]
    nn.init.zeros_(last.weight)
    mean = init_gain / ACTION_BOUND if action_dim == 1 else 0.0
    if not -1 < mean < 1:
        raise ValueError(f"initial gain must be in (-{ACTION_BOUND:g}, {ACTION_BOUND:g}), got {init_gain!r}")
    # TanhNormal(loc, scale) maps to ACTION_BOUND · tanh(x): the gain's std is about
    # ACTION_BOUND (1 − mean²) scale at small scale.
    scale = init_std / (ACTION_BOUND * (1 - mean**2))
    with torch.no_grad():
        last.bias[:action_dim] = math.atanh(mean)
        last.bias[action_dim:] = 0.0
    extractor = NormalParamExtractor(scale_mapping=f"biased_softplus_{scale:.6g}_1e-4") if learn_scale else None
    net = _ActorNet(features, mlp, extractor, scale)
    module = TensorDictModule(net, in_keys=["observation", "time"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -ACTION_BOUND, "high": ACTION_BOUND},
        return_log_prob=True,
    )


class _RawInputs(nn.Module):
    """The observation, then the time if asked: the paper's actor inputs."""

    def __init__(self, config: FlowConfig, observe_time: bool):
        super().__init__()
        self.observe_time = observe_time
        self.size = config.dim * len(config.observe) + observe_time

    def forward(self, observation: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        return torch.cat([observation, time], -1) if self.observe_time else observation
