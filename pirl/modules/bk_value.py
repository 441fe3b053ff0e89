r"""The physicist's core: :math:`V_φ(t, \mathbf s) = −(B(τ)|\mathbf s|^2 + C(τ))` on tensors,
with its input checks and the table of B_k and C_k on the env's step grid (see
:class:`pirl.modules.physicist.PhysicistValue`, the TorchRL module that holds it).
"""

from __future__ import annotations

import math

import torch
from tensordict.utils import NestedKey
from torch import Tensor, nn

from pirl.physics import theory

#: Slack above the horizon for a time t = kΔ computed in float32: Δ and the product are
#: each rounded (unit roundoff u = 2⁻²⁴), so kΔ ≤ T(1 + u)² < T(1 + 2ε), ε = 2u.
_HORIZON_SLACK = 2 * torch.finfo(torch.float32).eps


def key_name(key: NestedKey) -> str:
    """A tensordict key as the error messages name it."""
    return repr(key if isinstance(key, str) else tuple(key))


def _physical(x: Tensor) -> Tensor:
    """``x`` itself, or under ``torch.vmap`` the tensor it batches: TorchRL's estimators
    evaluate the critic under vmap (over the stacked s_k and s_{k+1}), where a batched
    tensor cannot decide a Python branch. Its batch dimensions sit anywhere, so only
    all-entries tests may read it. (torch._C._functorch is what tensordict's own vmap
    support calls; an ``autograd.Function`` with a vmap rule, the public route, costs
    several times the whole check per call.)"""
    while torch._C._functorch.is_batchedtensor(x):
        x = torch._C._functorch.get_unwrapped(x)
    return x


class BKValue(nn.Module):
    r""":math:`V_φ(t, s)` from the separation (``observation[..., separation]``) and the
    time, after checking both (see :class:`PhysicistValue` for the contract)."""

    def __init__(
        self,
        phi: Tensor,
        beta: float,
        kappa: Tensor,
        nu: float,
        horizon: float,
        delta: float,
        dtilde: Tensor,
        d: int,
        separation: slice,
        width: int,
        keys: tuple[NestedKey, NestedKey],
        dtype: torch.dtype,
    ):
        super().__init__()
        self.d, self.separation, self.width = d, separation, width
        self.observation_key, self.time_key = map(key_name, keys)
        self.latest_time = horizon * (1 + _HORIZON_SLACK)
        self.delta, self.n_grid = float(delta), math.floor(self.latest_time / delta)
        self._table: tuple[Tensor, Tensor, Tensor, Tensor] | None = None
        self._table_key: tuple | None = None
        self.register_buffer("phi", phi.to(dtype))
        self.register_buffer("dtilde", dtilde.to(dtype))
        self.register_buffer("kappa", kappa.to(dtype))
        for name, value in (("beta", beta), ("nu", nu), ("horizon", horizon)):
            self.register_buffer(name, torch.tensor(float(value), dtype=dtype))

    def check_horizon_values(
        self, phi: Tensor, dtilde: Tensor | None = None, kappa: Tensor | None = None, name: str = "phi"
    ) -> None:
        """Raise ``ValueError`` (naming ``name``, the constant being set) unless B(T) and
        C(T) at the gains ``phi`` and the rates ``dtilde`` and noises ``kappa`` (default:
        the module's) are finite in the module's dtype: where 2φ + ν < D̃ they grow as
        e^{(D̃ − 2φ − ν)T} (both are ≥ 0 and grow with τ, so t = 0 is the worst case)."""
        f64 = torch.float64
        dtilde = (self.dtilde if dtilde is None else dtilde).to(f64)
        kappa = (self.kappa if kappa is None else kappa).to(f64)
        B, C = self.coefficients(self.horizon.to(f64), phi.to(f64), dtilde, kappa)
        worst = torch.maximum(B, C).max()
        if not worst < torch.finfo(self.phi.dtype).max:
            g = (2 * phi.to(f64) + self.nu.to(f64) - dtilde).min().item()
            raise ValueError(
                f"{name}: V_phi overflows {self.phi.dtype} over the horizon T = {self.horizon.item():g} "
                f"(2*phi + nu - dtilde = {g:g}: V_phi grows as exp({-g:g}*T)); use a larger phi or a shorter horizon"
            )

    def check_shapes(self, observation: Tensor, time: Tensor) -> None:
        """Raise ``ValueError`` unless observation is [*batch, width], time [*batch, 1]
        and the gains broadcast with the batch (Python on shapes alone: no compute)."""
        if observation.ndim == 0 or observation.shape[-1] != self.width:
            sep = self.separation
            raise ValueError(
                f"{self.observation_key} must have shape [..., {self.width}] ({self.width} components, the "
                f"{self.d}-dimensional separation at [{sep.start}:{sep.stop}]), got {list(observation.shape)}"
            )
        expected = torch.Size((*observation.shape[:-1], 1))
        if time.shape != expected:
            raise ValueError(
                f"{self.time_key} must have shape {list(expected)} (the batch shape of {self.observation_key}, "
                f"then 1), got {list(time.shape)}"
            )
        if self.phi.ndim:
            try:
                broadcast = torch.broadcast_shapes(self.phi.shape, expected)
            except RuntimeError:
                broadcast = None
            if broadcast != expected:
                raise ValueError(
                    f"phi of shape {list(self.phi.shape[:-1])} (one gain per batch element) must broadcast with "
                    f"the batch shape {list(expected[:-1])} of {self.observation_key}"
                )

    def check_values(self, observation: Tensor, time: Tensor, on_grid: Tensor) -> bool:
        """Raise ``ValueError`` unless every entry is finite and 0 ≤ t ≤ T (up to the
        float32 rounding of kΔ), ``time`` in float64; return whether every time is on the
        step grid (``on_grid``, elementwise). Four all-entries reductions and one host read,
        so that it reads the physical tensors under vmap alike: the observation's float64
        sum, finite iff every entry is (a float32 input cannot overflow it), the least and
        greatest time (NaN propagates through both) and whether all are on the grid."""
        if time.numel() == 0:
            return True
        checks = torch.stack([observation.sum(dtype=torch.float64), *torch.aminmax(time), on_grid.all().double()])
        total, earliest, latest, all_on_grid = checks.tolist()
        if not (math.isfinite(total) and earliest >= 0.0 and latest <= self.latest_time):
            raise ValueError(self.describe_invalid(observation, time))
        return all_on_grid == 1.0

    def describe_invalid(self, observation: Tensor, time: Tensor) -> str:
        """What is wrong with inputs that failed :meth:`check_values` (on failure only)."""
        bad = ~torch.isfinite(observation)
        if bad.any():
            return (
                f"{self.observation_key} must be finite, got {int(bad.sum())} non-finite of {bad.numel()} "
                f"entries (first: {observation[bad][0].item()})"
            )
        if not torch.isfinite(observation.sum(dtype=torch.float64)):
            return (
                f"{self.observation_key} must be finite in float64 sums, got entries as large as "
                f"{observation.abs().max().item():g}"
            )
        bad = ~torch.isfinite(time)
        if bad.any():
            return f"{self.time_key} must be finite, got {int(bad.sum())} non-finite of {bad.numel()} entries"
        bad, side, worst = time < 0, "before 0", time.min()
        if not bad.any():
            bad, side, worst = time > self.latest_time, "past T", time.max()
        return (
            f"{self.time_key} must be in [0, T] with T = {self.horizon.item():g} the horizon, got "
            f"{worst.item()!r} ({int(bad.sum())} of {bad.numel()} entries {side})"
        )

    def coefficients(self, tau: Tensor, phi: Tensor, dtilde: Tensor, kappa: Tensor) -> tuple[Tensor, Tensor]:
        """B(τ) and C(τ) in float64 at the gains ``phi``, growth rates ``dtilde`` and noises
        ``kappa`` (the closed form)."""
        f64 = torch.float64
        return theory.value_coefficients_unchecked(tau, phi, self.beta.to(f64), kappa, self.nu.to(f64), dtilde, self.d)

    def table(self, time_dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The step grid t_k = kΔ, k = 0…T/Δ, computed in ``time_dtype`` as the env computes
        its time (the step count in that dtype times Δ), as float64 [K]; B_k and C_k at
        τ = T − t_k, float64 [G, K], for each of the G distinct triples (φ, D̃, κ); and each
        element's triple (the elements' shape). Rebuilt when a buffer changes (``phi`` set
        in place, ``load_state_dict``, ``.to``): a population's physicist holds a triple per
        env but few distinct ones, so the table has G rows."""
        # the buffers themselves (held, so that a new tensor cannot reuse an old one's id),
        # which TorchRL's functional losses swap in and out, and their in-place versions
        buffers = list(self.buffers())
        key, old = (time_dtype, buffers, [b._version for b in buffers]), self._table_key
        built = old is not None and old[0] == key[0] and old[2] == key[2]
        if not (built and all(a is b for a, b in zip(old[1], buffers, strict=True))):
            f64 = torch.float64
            phi, dtilde, kappa = torch.broadcast_tensors(self.phi.to(f64), self.dtilde.to(f64), self.kappa.to(f64))
            triples = torch.stack([phi.flatten(), dtilde.flatten(), kappa.flatten()], -1)
            triples, index = torch.unique(triples, dim=0, return_inverse=True)
            steps = torch.arange(self.n_grid + 1, device=phi.device)
            grid = (steps.to(time_dtype) * self.delta).to(f64)
            tau = (self.horizon.to(f64) - grid).clamp_min(0.0)
            B, C = self.coefficients(tau, triples[:, :1], triples[:, 1:2], triples[:, 2:])
            self._table, self._table_key = (grid, B, C, index.reshape(phi.shape)), key
        return self._table

    def forward(self, observation: Tensor, time: Tensor) -> Tensor:
        self.check_shapes(observation, time)
        f64 = torch.float64
        t = time.to(f64)
        s2 = observation[..., self.separation].to(f64).square().sum(-1, keepdim=True)
        if any(torch._C._functorch.is_batchedtensor(b) for b in self.buffers()):
            # the buffers batched by a vmap over parameter sets (TorchRL's functional
            # losses): no table can be built under that vmap, so the closed form throughout
            self.check_values(_physical(observation), _physical(t), torch.ones((), dtype=torch.bool))
            B, C = self.closed_form(t)
            return (-(B * s2 + C)).to(self.phi.dtype)
        grid, B_k, C_k, pair = self.table(time.dtype)
        # the nearest grid step (NaN and ±inf mapped into range: check_values rejects them)
        step = (t / self.delta).round().nan_to_num(0.0).clamp(0, self.n_grid).long()
        exact = t == grid[step]
        on_grid = self.check_values(_physical(observation), _physical(t), _physical(exact))
        B, C = B_k[pair, step], C_k[pair, step]
        if not on_grid:  # the closed form where t is off the grid
            B_t, C_t = self.closed_form(t)
            B, C = torch.where(exact, B, B_t), torch.where(exact, C, C_t)
        return (-(B * s2 + C)).to(self.phi.dtype)

    def closed_form(self, t: Tensor) -> tuple[Tensor, Tensor]:
        """B and C at the float64 times ``t`` by the closed form, at the module's gains."""
        # τ ≥ −(slack)·T: clamped, the float32 rounding of t = T gives V = 0 exactly
        tau = (self.horizon.to(torch.float64) - t).clamp_min(0.0)
        f64 = torch.float64
        return self.coefficients(tau, self.phi.to(f64), self.dtilde.to(f64), self.kappa.to(f64))
