"""The learned actor: an MLP over swimmer features → TanhNormal over the action,
or ``L`` independent such actors in one module (one per env of a batched env)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

from pirl.physics.config import ACTION_BOUND, FlowConfig
from pirl.validation import check_int

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
#: Largest initial mean gain: strictly inside the TanhNormal's (−5, 5), whose mean starts
#: at ACTION_BOUND · tanh(atanh(init_gain / ACTION_BOUND)).
MAX_INITIAL_GAIN = 0.998 * ACTION_BOUND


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


class _StackedLinear(nn.Module):
    """L affine maps at once: ``weight`` [L, out, in], ``bias`` [L, out]; [L, B, in] → [L, B, out]."""

    def __init__(self, layers: Sequence[nn.Linear]):
        super().__init__()
        self.weight = nn.Parameter(torch.stack([layer.weight.detach() for layer in layers]))
        self.bias = nn.Parameter(torch.stack([layer.bias.detach() for layer in layers]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias.unsqueeze(-2), x, self.weight.transpose(-1, -2))


class StackedMLP(nn.Sequential):
    """L independent MLPs of one architecture, evaluated at once: ``[..., L, in]`` →
    ``[..., L, out]``, MLP i on the slice i of the last batch dimension.

    Built from L MLPs of ``Linear`` and parameter-free layers (TorchRL's ``MLP``): each
    ``Linear`` becomes one with stacked parameters (a batched matmul over the L, its
    state-dict keys the MLP's with a leading dimension L), so one optimiser over it is
    L optimisers of the L MLPs when the optimiser is elementwise (Adam).
    """

    def __init__(self, mlps: Sequence[nn.Sequential]):
        first = mlps[0]
        layers = []
        for j, layer in enumerate(first):
            if isinstance(layer, nn.Linear):
                layers.append(_StackedLinear([mlp[j] for mlp in mlps]))
            elif next(layer.parameters(), None) is None:
                layers.append(layer)
            else:
                raise ValueError(f"StackedMLP stacks Linear and parameter-free layers, got {type(layer).__name__}")
        super().__init__(*layers)
        self.learners = len(mlps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim < 2 or x.shape[-2] != self.learners:
            raise ValueError(f"input must be of shape [..., {self.learners}, features], got {tuple(x.shape)}")
        batch = x.shape[:-2]
        h = self.learner_major(x.reshape(-1, self.learners, x.shape[-1]).transpose(0, 1))
        return h.transpose(0, 1).reshape(*batch, self.learners, h.shape[-1])

    def learner_major(self, h: torch.Tensor) -> torch.Tensor:
        """The MLPs on a learner-major input ``[L, B, in]`` → ``[L, B, out]``: MLP i on
        ``h[i]``, with no reshaping (what a training loop that keeps its data learner-major calls)."""
        for layer in self:
            h = layer(h)
        return h

    def learner_state_dict(self, learner: int) -> dict[str, torch.Tensor]:
        """The state dict of MLP ``learner`` (the keys of the MLPs it was built from)."""
        check_int("learner", learner, low=0, high=self.learners - 1)
        return {key: value[learner].clone() for key, value in self.state_dict().items()}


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
    learners: int | None = None,
    return_log_prob: bool = True,
) -> ProbabilisticActor:
    """A stochastic actor over φ ∈ [−5, 5] (or the force in [−5, 5]^d).

    The last layer starts at zero weight, so the initial policy is the gain
    ``init_gain`` (the force ``init_gain · s`` is not representable in vector mode:
    there the mean force starts at 0) with standard deviation about ``init_std``.
    ``raw_inputs=True`` feeds the observation (and time) unchanged, as the paper does.
    ``learn_scale=False`` keeps the exploration scale fixed at its initial value, so
    the deterministic policy (the TanhNormal's ``ACTION_BOUND · tanh(loc)``) is the
    policy that was trained, rather than a loc left behind by a widening scale.

    ``learners=L`` makes L independent actors in one module (a :class:`StackedMLP`),
    the last batch dimension being the learner's: inputs of batch ``[..., L]`` give
    one TanhNormal per learner, learner i acting on env i. Learner i starts as the
    i-th of L successive single actors would (they draw from torch's generator in
    turn); :func:`learner_actor` takes one out as a single actor.

    ``return_log_prob`` writes ``action_log_prob``, the log-probability of the sampled
    action that ``ClipPPOLoss`` reads; A2C recomputes it and an evaluation needs none
    (without it the actor's call at 64 envs took 0.84 ms instead of 1.34 ms sampling,
    0.67 ms instead of 1.43 ms deterministic).
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"agent.actor.activation must be one of {list(ACTIVATIONS)}, got {activation!r}")
    action_dim = 1 if config.action_mode == "gain" else config.dim
    if raw_inputs:
        features = _RawInputs(config, observe_time)
    else:
        features = SwimmerFeatures(config, observe_time, observe_separation)
    mlps = [
        MLP(
            in_features=features.size,
            out_features=(2 if learn_scale else 1) * action_dim,
            num_cells=list(hidden),
            activation_class=ACTIVATIONS[activation],
        )
        for _ in range(1 if learners is None else check_int("learners", learners, low=1))
    ]
    mean = init_gain / ACTION_BOUND if action_dim == 1 else 0.0
    if not -1 < mean < 1:
        raise ValueError(f"initial gain must be in (-{ACTION_BOUND:g}, {ACTION_BOUND:g}), got {init_gain!r}")
    # TanhNormal(loc, scale) maps to ACTION_BOUND · tanh(x): the gain's std is about
    # ACTION_BOUND (1 − mean²) scale at small scale.
    scale = init_std / (ACTION_BOUND * (1 - mean**2))
    with torch.no_grad():
        for mlp in mlps:
            nn.init.zeros_(mlp[-1].weight)
            mlp[-1].bias[:action_dim] = math.atanh(mean)
            mlp[-1].bias[action_dim:] = 0.0
    mlp = mlps[0] if learners is None else StackedMLP(mlps)
    extractor = NormalParamExtractor(scale_mapping=f"biased_softplus_{scale:.6g}_1e-4") if learn_scale else None
    net = _ActorNet(features, mlp, extractor, scale)
    module = TensorDictModule(net, in_keys=["observation", "time"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -ACTION_BOUND, "high": ACTION_BOUND},
        return_log_prob=return_log_prob,
    )


def learner_actor(actor: ProbabilisticActor, learner: int, into: ProbabilisticActor) -> ProbabilisticActor:
    """Copy learner ``learner`` of ``actor`` (a ``gain_actor(..., learners=L)`` or a
    ``paper_actor(..., learners=L)``) into ``into``, the single actor of the same
    arguments without ``learners`` (its MLP, and the buffers of the net around it); return it."""
    net, single = actor.module[0].module, into.module[0].module
    if not isinstance(net.mlp, StackedMLP):
        raise ValueError("actor must hold stacked learners (an actor built with learners=L)")
    single.mlp.load_state_dict(net.mlp.learner_state_dict(learner))
    for name, buffer in net.named_buffers(recurse=False):
        single.get_buffer(name).copy_(buffer)
    return into


class LearnerPool(TensorDictModuleBase):
    """The L learners of ``actor`` (a ``gain_actor(..., learners=L)``) as one policy
    over any batch of envs ``[..., N]``, N a multiple of L: env j acts with learner
    j mod L (a pooled evaluation of all learners)."""

    def __init__(self, actor: ProbabilisticActor):
        super().__init__()
        mlp = actor.module[0].module.mlp
        if not isinstance(mlp, StackedMLP):
            raise ValueError("actor must hold stacked learners (an actor built with learners=L)")
        self.actor, self.learners = actor, mlp.learners
        self.in_keys, self.out_keys = actor.in_keys, actor.out_keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = tensordict.shape
        if not shape or shape[-1] % self.learners:
            raise ValueError(f"the batch {tuple(shape)} is not of a multiple of {self.learners} envs (one per learner)")
        return self.actor(tensordict.reshape(*shape[:-1], -1, self.learners)).reshape(shape)


class _RawInputs(nn.Module):
    """The observation, then the time if asked: the paper's actor inputs."""

    def __init__(self, config: FlowConfig, observe_time: bool):
        super().__init__()
        self.observe_time = observe_time
        self.size = config.dim * len(config.observe) + observe_time

    def forward(self, observation: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        return torch.cat([observation, time], -1) if self.observe_time else observation
