r"""The physicist with a learned residual: :math:`V(t, \mathbf s) = V_φ(t, \mathbf s) + f_θ(t, \mathbf s)`.

:math:`V_φ` is a :class:`~pirl.modules.PhysicistValue` (its buffers, its input contract),
:math:`f_θ` a small TorchRL ``MLP`` over scale-free features of the state
(:class:`~pirl.modules.actor.SwimmerFeatures`: :math:`\log(|\mathbf s|/s_0)`, the time
to go (T − t)/T, and the velocity rates where the flow observes them), times a fixed
scale σ. Its last layer starts at zero, so that before any update V is the physicist to
the bit; the loss's critic term then trains :math:`f_θ` on the value targets (TD(0): the
TD error), so that the residual learns what the closed form misses in a flow where it is
only a model.

Why these inputs: V_φ depends on |s| over decades (from s₀ = 2π/10 down to the
controlled stationary scale and up to the cut at ``max_separation``); the logarithm keeps
that range within the tanh units' working range, and the separation s = 0 gives a finite
input (|s|² is clamped at the dtype's smallest normal). With tanh hidden units (the
default) the residual is bounded at every state, |f_θ| ≤ σ(‖w‖₁ + |b|) for the last
layer's w and b, so it never makes V non-finite where V_φ is finite.

Why σ: Adam moves each weight by about its learning rate per step, whatever the
gradient's size, so σ (in units of the value) is how fast f_θ can move against V_φ. A
residual that outruns its targets is what the actor climbs (with σ = 1 an A2C run on
bk_colored at φ = 0.9 ended far below prescribed control; docs/residual.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import Tensor, nn
from torchrl.envs import EnvBase

from pirl.modules.actor import ACTIVATIONS
from pirl.modules.baselines import mlp_critic
from pirl.modules.physicist import PhysicistValue, env_transforms
from pirl.physics.config import FlowConfig
from pirl.physics.flows import flow_config
from pirl.validation import check_choice, check_int, check_layers, check_real


class _ResidualNet(nn.Module):
    """V_φ(observation, time) + f_θ(observation, time): the physicist first (its input
    checks raise before the residual computes). With ``members`` (P) the batch is
    member-major (its leading dimension P equal blocks) and the physicist holds one gain
    per member: it values the batch viewed as [P, rest, ...], so any layout of a member's
    block (a collected [P·k, T] batch or its flattened frames) meets its member's gain."""

    def __init__(self, physicist: PhysicistValue, residual: TensorDictModuleBase, members: int | None):
        super().__init__()
        self.physicist, self.residual, self.members = physicist, residual, members

    def forward(self, observation: Tensor, time: Tensor) -> Tensor:
        if self.members is None:
            value = self.physicist.module(observation, time)
        else:
            shape, width = observation.shape[:-1], observation.shape[-1]
            blocks = observation.reshape(self.members, -1, width), time.reshape(self.members, -1, 1)
            value = self.physicist.module(*blocks).reshape(*shape, 1)
        return value + self.residual.module(observation, time)


class _Scale(nn.Module):
    """x ↦ σx, σ fixed (no parameter: a population stacks it as it is)."""

    def __init__(self, scale: float):
        super().__init__()
        self.scale = scale

    def forward(self, x: Tensor) -> Tensor:
        return x * self.scale

    def extra_repr(self) -> str:
        return f"scale={self.scale:g}"


def residual_mlp(
    flow: FlowConfig, hidden: Sequence[int] = (32, 32), activation: str = "tanh", scale: float = 0.01
) -> TensorDictModuleBase:
    """The residual f_θ = σ·MLP_θ: :func:`~pirl.modules.baselines.mlp_critic` over the
    swimmer features and the time to go, its last ``Linear`` zeroed (f_θ ≡ 0 until trained),
    its output times ``scale`` σ > 0. Adam moves each weight by about its learning rate per
    step whatever the gradient's size, so σ, in units of the value, sets how fast f_θ can
    move against V_φ (an actor exploits a residual that outruns its targets). The hidden
    layers are drawn from torch's global RNG, as the critic's are."""
    check_layers("hidden", list(hidden))
    check_choice("activation", activation, ACTIVATIONS)
    check_real("scale", scale, low=0.0, low_open=True)
    residual = mlp_critic(flow, list(hidden), activation)
    mlp = residual.module.mlp
    nn.init.zeros_(mlp[-1].weight)
    nn.init.zeros_(mlp[-1].bias)
    mlp.append(_Scale(float(scale)))
    return residual


class PhysicistResidualValue(TensorDictModule):
    r"""The critic :math:`V = V_φ + f_θ`: the physicist plus a learned residual.

    Reads the physicist's ``in_keys`` (observation and time) and writes its ``out_keys``
    (``state_value``, [..., 1]), under the physicist's input contract (checked first, a
    ``ValueError`` before any compute). The physicist's gains and D̃ are buffers (no
    gradient); the residual's weights are the critic's trainable parameters.

    Use it as ``value_network`` of :class:`~torchrl.objectives.value.GAE` or
    :class:`~torchrl.objectives.value.TD0Estimator`, and as ``critic_network`` of
    ``A2CLoss`` / ``ClipPPOLoss`` with the critic loss *on* (``critic_coeff > 0``), at the
    discount :attr:`gamma`; :class:`~pirl.objectives.ResidualA2CLoss` and
    :class:`~pirl.objectives.ResidualPPOLoss` preset both.

    Args:
        physicist: V_φ.
        residual: f_θ, a ``TensorDictModule`` over the physicist's ``in_keys`` writing one
            value per state (e.g. :func:`residual_mlp`, or a population's stacked ones),
            in the physicist's dtype.
        members: P for a population's member-major batches (their leading dimension P
            equal blocks, block i member i's): the physicist then holds one gain (and D̃)
            per member, of shape [P, 1], whatever the batch's layout.

    Example:
        >>> value = PhysicistResidualValue.from_config("abc", phi=1.1, dtilde=1.0)
        >>> value(SwimmerEnv("abc", num_envs=8).reset())["state_value"].shape
        torch.Size([8, 1])
    """

    def __init__(self, physicist: PhysicistValue, residual: TensorDictModuleBase, members: int | None = None):
        if not isinstance(physicist, PhysicistValue):
            raise ValueError(f"physicist must be a pirl PhysicistValue, got {type(physicist).__name__}")
        if members is not None:
            check_int("members", members, low=1)
            gains = physicist.module.phi.shape
            if gains != (members, 1, 1):
                raise ValueError(
                    f"physicist: with members={members} its phi must hold one gain per member, of shape "
                    f"[{members}, 1], got {list(gains[:-1])}"
                )
        if list(residual.in_keys) != list(physicist.in_keys) or len(residual.out_keys) != 1:
            raise ValueError(
                f"residual must read the physicist's in_keys {list(physicist.in_keys)} and write one value, "
                f"got in_keys {list(residual.in_keys)} and out_keys {list(residual.out_keys)}"
            )
        dtypes = {p.dtype for p in residual.parameters()} | {physicist.module.phi.dtype}
        if len(dtypes) != 1:
            raise ValueError(f"residual and physicist must share one dtype, got {sorted(map(str, dtypes))}")
        super().__init__(
            _ResidualNet(physicist, residual, members), in_keys=physicist.in_keys, out_keys=physicist.out_keys
        )
        #: the per-step discount γ = e^{−νΔ} of the physicist
        self.gamma = physicist.gamma

    @classmethod
    def from_config(
        cls,
        flow: str | FlowConfig,
        phi: float | Sequence[float] | Tensor | None = None,
        dtilde: float | Sequence[float] | Tensor | None = None,
        *,
        hidden: Sequence[int] = (32, 32),
        activation: str = "tanh",
        scale: float = 0.01,
        nu: float | None = None,
        dtype: torch.dtype | None = None,
    ) -> PhysicistResidualValue:
        """:meth:`PhysicistValue.from_config` (``flow``, ``phi``, ``dtilde``, ``nu``,
        ``dtype``) plus :func:`residual_mlp` (``hidden``, ``activation``, ``scale``) of the flow."""
        physicist = PhysicistValue.from_config(flow, phi, dtilde, nu=nu, dtype=dtype)
        config = flow_config(flow) if isinstance(flow, str) else flow
        return cls(physicist, residual_mlp(config, hidden, activation, scale).to(physicist.module.phi.dtype))

    @classmethod
    def from_env(
        cls,
        env: EnvBase,
        phi: float | Sequence[float] | Tensor | None = None,
        dtilde: float | Sequence[float] | Tensor | None = None,
        *,
        hidden: Sequence[int] = (32, 32),
        activation: str = "tanh",
        scale: float = 0.01,
        **kwargs,
    ) -> PhysicistResidualValue:
        """:meth:`PhysicistValue.from_env` (its checks of the env's transforms: the residual
        reads the same keys) plus :func:`residual_mlp` of the env's flow, on its device."""
        physicist = PhysicistValue.from_env(env, phi, dtilde, **kwargs)
        residual = residual_mlp(env_transforms(env)[0].config, hidden, activation, scale)
        return cls(physicist, residual.to(physicist.module.phi))

    @property
    def physicist(self) -> PhysicistValue:
        """V_φ."""
        return self.module.physicist

    @property
    def residual(self) -> TensorDictModuleBase:
        """f_θ."""
        return self.module.residual
