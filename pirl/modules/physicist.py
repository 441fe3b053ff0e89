r"""The physicist: the Batchelor–Kraichnan value of prescribed control as a TorchRL critic.

For the gain φ held fixed, τ = T − t the time to go and s the separation,

.. math::  V_φ(t, \mathbf s) = −\bigl(B(τ)\,|\mathbf s|^2 + C(τ)\bigr),

with B and C from :func:`pirl.physics.theory.value_coefficients` (eq. b-BK-1 of the
paper). It is the exact expected discounted return-to-go of prescribed control on
white BK and the paper's approximation elsewhere. Nothing in it is learned: the
module holds buffers only, so it drops into TorchRL's estimators and losses as a
fixed critic. φ may differ per batch element (one physicist per env of a batch).

Times on the env's step grid t = kΔ read B_k and C_k from a table computed once per
gain (and D̃, κ) for k = 0…T/Δ, rebuilt when one changes; other times get the closed form.
φ, D̃ and κ may each be set in place (:attr:`PhysicistValue.phi`, ``.dtilde``, ``.kappa``):
the calibrated physicist (:mod:`pirl.modules.calibration`) refits D̃ and κ to its batches.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import unravel_key
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.envs import Compose, DTypeCastTransform, EnvBase, Transform, TransformedEnv

from pirl.envs.swimmer import SwimmerEnv
from pirl.modules.bk_value import BKValue, key_name
from pirl.physics import theory
from pirl.physics.config import FlowConfig
from pirl.physics.flows import FLOW_CONFIGS, flow_config
from pirl.validation import check_int, check_real


def _per_element(name: str, value: float | Sequence[float] | Tensor) -> Tensor:
    """``value`` as a float64 tensor: a scalar, or one value per batch element, each
    checked to be real and ≥ 0 (a bad one's index named)."""
    if isinstance(value, str) or not isinstance(value, (Tensor, Sequence)):
        values = torch.tensor(check_real(name, value), dtype=torch.float64)
    else:
        values = torch.as_tensor(value, dtype=torch.float64).detach().cpu()
        if values.ndim and values.numel() == 0:
            raise ValueError(f"{name} must hold at least one value, got an empty tensor")
    bad = ~(values >= 0) | ~values.isfinite()
    if bad.any():
        where = "" if values.ndim == 0 else str(bad.nonzero()[0].tolist())
        raise ValueError(f"{name}{where} must be in [0, inf), got {values[bad][0].item()!r}")
    return values


def _gains(phi: float | Sequence[float] | Tensor, **constants: float | Sequence[float] | Tensor) -> tuple[Tensor, ...]:
    """φ and the ``constants`` (D̃, κ) as float64 tensors, each a scalar or one per batch
    element (then with a trailing 1, to broadcast with the [..., 1] value), checked by
    :func:`_per_element`; a per-element constant must have phi's shape."""
    gains = _per_element("phi", phi)
    values = {name: _per_element(name, value) for name, value in constants.items()}
    for name, value in values.items():
        if value.ndim and value.shape != gains.shape:
            raise ValueError(
                f"{name} of shape {list(value.shape)} (one per batch element) must have the shape of phi, "
                f"{list(gains.shape)}"
            )
    return tuple(v.unsqueeze(-1) if v.ndim and gains.ndim else v for v in (gains, *values.values()))


def _layout(d: int, separation_slice: slice | None, observation_width: int | None) -> tuple[slice, int]:
    """The separation's components and the observation's width, checked (defaults: the
    observation is exactly the d-dimensional separation)."""
    width = d if observation_width is None else check_int("observation_width", observation_width, low=1)
    sep = slice(0, d) if separation_slice is None else separation_slice
    if (
        not isinstance(sep, slice)
        or not all(isinstance(i, int) and not isinstance(i, bool) for i in (sep.start, sep.stop))
        or sep.step not in (None, 1)
        or sep.start < 0
        or sep.stop - sep.start != d
    ):
        raise ValueError(f"separation_slice must be slice(start, start + d) with 0 <= start (d = {d}), got {sep!r}")
    if sep.stop > width:
        raise ValueError(
            f"separation_slice {sep!r} must lie within the observation_width={width} components of the observation"
        )
    return slice(sep.start, sep.stop), width


def env_transforms(env: EnvBase) -> tuple[EnvBase, list[Transform]]:
    """The env under every ``TransformedEnv`` layer, and the layers' transforms (a
    ``Compose`` opened up)."""
    found: list[Transform] = []
    while isinstance(env, TransformedEnv):
        pending = [env.transform]
        while pending:
            transform = pending.pop()
            if isinstance(transform, Compose):
                pending.extend(transform.transforms)
            else:
                found.append(transform)
        env = env.base_env
    return env, found


class PhysicistValue(TensorDictModule):
    r"""The analytic critic :math:`V_φ(t, \mathbf s) = −(B(τ)|\mathbf s|^2 + C(τ))`, τ = T − t.

    Reads the separation (``in_keys[0][..., separation_slice]``, by default all of
    the env's ``observation``) and the time (``in_keys[1]``) and writes
    ``out_keys[0]`` (``state_value``, shape [..., 1]) for any batch shape. Its
    parameters are buffers (zero trainable parameters): it follows
    ``.to(device)`` and ``.to(dtype)``, computes in float64 and returns the
    buffers' dtype.

    The input contract, checked on every call (``ValueError`` naming the key and
    what is wrong, nothing written), since a malformed input would otherwise
    broadcast or compute without complaint:

    - the observation has shape [*batch, observation_width] and the time
      [*batch, 1], the same batch; per-element gains broadcast with that batch;
    - both are finite, and 0 ≤ t ≤ T (T the horizon, up to the float32 rounding
      of t = kΔ). At t = T (the ``("next", …)`` state ending an episode, which
      TorchRL's estimators evaluate) the value is 0.

    The value checks and the test of the step grid share one host read
    (under ``torch.vmap`` too, as TorchRL's estimators call it).

    The physicist reads the *raw* separation: it cannot see a transform. A
    transform that rewrites its input keys in place (``ObservationNorm(in_keys=
    ["observation"])``) changes every value it returns; give such a transform
    distinct ``out_keys``, and build with :meth:`from_env`, which refuses an env
    whose transforms rewrite them.

    Use it as ``value_network`` of :class:`~torchrl.objectives.value.GAE`,
    :class:`~torchrl.objectives.value.TD0Estimator` or
    :class:`~torchrl.objectives.value.TDLambdaEstimator`, or as ``critic_network``
    of ``A2CLoss(critic_coeff=None)`` / ``ClipPPOLoss(critic_coeff=0.0)``, with the
    discount :attr:`gamma` = e^{−νΔ}; :mod:`pirl.objectives` presets both losses.

    Args:
        phi: the prescribed gain φ ≥ 0 (any gain at a finite horizon: 2φ < D̃, a
            separation that grows, included). A sequence or tensor gives one
            gain per batch element: its shape must broadcast with the trailing batch
            dimensions of the input (``[N]`` for a batch ``[T, N]`` of ``N`` envs);
            each gain is checked and a bad one named by its index.
        beta: weight β ≥ 0 of |s|² in the cost.
        kappa: separation diffusivity κ ≥ 0; a sequence or tensor of phi's shape gives
            one per batch element (the calibrated physicist's effective κ per member).
        nu: discount rate ν ≥ 0.
        horizon: episode length T > 0.
        delta: environment step Δ > 0 (for :attr:`gamma`).
        d: space dimension, 2 or 3.
        dtilde: growth rate D̃ ≥ 0 of E|s|² (D(d+2)(d−1) on BK); a sequence or tensor of
            phi's shape gives one per batch element (a population of flows' estimates).
        separation_slice: the components ``slice(start, start + d)`` of the
            observation that hold the separation (default ``slice(0, d)``).
        observation_width: the observation's trailing size (default d: the
            observation is exactly the separation).
        in_keys: the observation and time keys.
        out_keys: the value key.
        dtype: dtype of the buffers and of the output (default: torch's default
            dtype); build in float64 for a float64 critic, since ``.double()``
            cannot restore digits already rounded to float32.

    Example:
        >>> value = PhysicistValue.from_config("bk")  # φ* = 0.574, D̃ = 0.4
        >>> value(SwimmerEnv("bk", num_envs=8).reset())["state_value"].shape
        torch.Size([8, 1])
    """

    def __init__(
        self,
        phi: float | Sequence[float] | Tensor,
        *,
        beta: float,
        kappa: float | Sequence[float] | Tensor,
        nu: float,
        horizon: float,
        delta: float,
        d: int,
        dtilde: float | Sequence[float] | Tensor,
        separation_slice: slice | None = None,
        observation_width: int | None = None,
        in_keys: Sequence[NestedKey] = ("observation", "time"),
        out_keys: Sequence[NestedKey] = ("state_value",),
        dtype: torch.dtype | None = None,
    ):
        gains, dtildes, kappas = _gains(phi, dtilde=dtilde, kappa=kappa)
        # every gain, D̃ and κ is checked by now: the first stands for them in the other checks
        first = [float(x.flatten()[0]) for x in (gains, kappas, dtildes)]
        theory.check_physicist(first[0], beta, first[1], nu, first[2], d)
        check_real("horizon", horizon, low=0.0, low_open=True)
        check_real("delta", delta, low=0.0, low_open=True, high=horizon)
        separation, width = _layout(d, separation_slice, observation_width)
        in_keys, out_keys = list(in_keys), list(out_keys)
        if len(in_keys) != 2 or len(out_keys) != 1:
            raise ValueError(
                f"in_keys must be [observation_key, time_key] and out_keys [value_key], got {in_keys} and {out_keys}"
            )
        dtype = torch.get_default_dtype() if dtype is None else dtype
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating-point dtype, got {dtype}")
        core = BKValue(gains, beta, kappas, nu, horizon, delta, dtildes, d, separation, width, tuple(in_keys), dtype)
        core.check_horizon_values(core.phi)
        super().__init__(core, in_keys=in_keys, out_keys=out_keys)
        self.delta = float(delta)
        #: The per-step discount γ = e^{−νΔ} that matches the physicist (from the
        #: constructor's ν and Δ, so float32 buffers do not round it).
        self.gamma = math.exp(-nu * delta)

    @classmethod
    def from_config(
        cls,
        flow: str | FlowConfig,
        phi: float | Sequence[float] | Tensor | None = None,
        dtilde: float | Sequence[float] | Tensor | None = None,
        *,
        kappa: float | Sequence[float] | Tensor | None = None,
        nu: float | None = None,
        in_keys: Sequence[NestedKey] = ("observation", "time"),
        out_keys: Sequence[NestedKey] = ("state_value",),
        dtype: torch.dtype | None = None,
    ) -> PhysicistValue:
        r"""The physicist of a flow (a name, as for :class:`~pirl.envs.SwimmerEnv`, or a
        :class:`FlowConfig`): β, κ, ν, T, Δ, d and the observation layout
        (``flow.observe``: the separation's components and the width d·len(observe))
        from ``flow``, D̃ = D(d+2)(d−1) unless ``dtilde`` is given,
        :math:`φ = φ^* = (\tilde D + \sqrt{\tilde D^2 + 4β})/2` unless ``phi`` is, and
        the flow's κ unless ``kappa`` is, and the flow's ν unless ``nu`` is (the discount
        rate of the return it values)."""
        if isinstance(flow, str):
            flow = flow_config(flow)
        elif isinstance(flow, FlowConfig):
            flow = flow.validate()
        else:
            raise ValueError(f"flow must be a flow name {list(FLOW_CONFIGS)} or a FlowConfig, got {flow!r}")
        if "separation" not in flow.observe:
            raise ValueError(f"the physicist reads the separation: flow.observe must include it, got {flow.observe}")
        if dtilde is None:
            dtilde = theory.dtilde(flow.D, flow.dim)
        if phi is None:
            phi = theory.optimal_gain(dtilde, flow.beta)
        return cls(
            phi,
            beta=flow.beta,
            kappa=flow.kappa if kappa is None else kappa,
            nu=flow.nu if nu is None else nu,
            horizon=flow.horizon,
            delta=flow.delta,
            d=flow.dim,
            dtilde=dtilde,
            separation_slice=flow.separation_slice,
            observation_width=flow.dim * len(flow.observe),
            in_keys=in_keys,
            out_keys=out_keys,
            dtype=dtype,
        )

    @classmethod
    def from_env(
        cls,
        env: EnvBase,
        phi: float | Sequence[float] | Tensor | None = None,
        dtilde: float | Sequence[float] | Tensor | None = None,
        **kwargs,
    ) -> PhysicistValue:
        """The physicist of ``env``, a :class:`~pirl.envs.SwimmerEnv` or a
        ``TransformedEnv`` over one: :meth:`from_config` of its flow with ``phi``,
        ``dtilde`` and ``**kwargs``, in the env's observation dtype unless ``dtype`` is
        given, on the env's device.

        Raises ``ValueError`` if a transform of ``env`` writes one of the physicist's
        ``in_keys`` (e.g. ``ObservationNorm(in_keys=["observation"])`` without distinct
        ``out_keys``: the physicist would read the transformed values), or if the
        env's observations lack one. A dtype cast (``DoubleToFloat``) only rounds and
        is allowed.
        """
        base, transforms = env_transforms(env)
        if not isinstance(base, SwimmerEnv):
            raise ValueError(f"env must be a SwimmerEnv or a TransformedEnv over one, got {type(base).__name__}")
        kwargs.setdefault("dtype", base.observation_spec["observation"].dtype)
        value = cls.from_config(base.config, phi, dtilde, **kwargs)
        for transform in transforms:
            if isinstance(transform, DTypeCastTransform):
                continue
            written = {unravel_key(key) for key in transform.out_keys}
            for key, role in zip(value.in_keys, ("separation", "time"), strict=True):
                if unravel_key(key) in written:
                    raise ValueError(
                        f"env: its transform {type(transform).__name__} rewrites {key_name(key)} in place, where the "
                        f"physicist reads the raw {role}: give the transform distinct out_keys (e.g. "
                        f"ObservationNorm(in_keys=['observation'], out_keys=['observation_norm']))"
                    )
        observed = {unravel_key(key) for key in env.observation_spec.keys(True, True)}
        missing = [key for key in value.in_keys if unravel_key(key) not in observed]
        if missing:
            raise ValueError(f"env: its observations lack the physicist's in_keys {missing}")
        return value.to(env.device)

    def _set(self, name: str, value: float | Sequence[float] | Tensor) -> None:
        """Set the buffer ``name`` (φ, D̃ or κ) in place, in the shape given at construction,
        checked as there (the estimators and losses that hold this module see the new
        value at once)."""
        buffer = getattr(self.module, name)
        shape = buffer.shape
        values = _per_element(name, value)
        if values.ndim:
            values = values.unsqueeze(-1)
        if values.numel() != shape.numel() or values.ndim != len(shape):
            raise ValueError(
                f"{name} must have the shape {list(shape[:-1]) if shape else []} given at construction, "
                f"got {list(torch.as_tensor(value).shape)}"
            )
        values = values.reshape(shape).to(buffer)
        current = {"phi": self.module.phi, "dtilde": self.module.dtilde, "kappa": self.module.kappa}
        self.module.check_horizon_values(**(current | {name: values}), name=name)
        buffer.copy_(values)

    def _get(self, name: str) -> float | Tensor:
        value = getattr(self.module, name)
        return value.item() if value.ndim == 0 else value.squeeze(-1)

    @property
    def phi(self) -> float | Tensor:
        """The prescribed gain φ: a float, or the per-element gains in the shape given;
        settable in place (checked: finite, ≥ 0, V_φ finite over the horizon)."""
        return self._get("phi")

    @phi.setter
    def phi(self, value: float | Sequence[float] | Tensor) -> None:
        self._set("phi", value)

    @property
    def dtilde(self) -> float | Tensor:
        """The growth rate D̃ of E|s|²: a float, or the per-element values in the shape
        given; settable in place, checked as :attr:`phi`."""
        return self._get("dtilde")

    @dtilde.setter
    def dtilde(self, value: float | Sequence[float] | Tensor) -> None:
        self._set("dtilde", value)

    @property
    def kappa(self) -> float | Tensor:
        """The separation diffusivity κ in C: a float, or the per-element values in the
        shape given; settable in place, checked as :attr:`phi`."""
        return self._get("kappa")

    @kappa.setter
    def kappa(self, value: float | Sequence[float] | Tensor) -> None:
        self._set("kappa", value)

    @property
    def observation_width(self) -> int:
        """The trailing size the observation must have."""
        return self.module.width

    @property
    def separation_slice(self) -> slice:
        """The observation's components that hold the separation."""
        return self.module.separation
