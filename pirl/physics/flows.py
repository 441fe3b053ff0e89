r"""Batched Euler–Maruyama steppers of the separation s = x_passive − x_active.

Plain torch, no TorchRL. A flow holds its validated :class:`FlowConfig`; its state is
a ``dict`` of tensors with a leading batch dimension N. :meth:`Flow.step` advances
one environment step Δ in Δ/dt substeps and returns the step's cost

.. math::  c_k = \sum_{j=1}^{Δ/dt} dt\, e^{-ν j\, dt}\,\bigl(|a_j|^2 + β |s_j|^2\bigr),

the right-endpoint sum of :math:`\int_{t_k}^{t_k+Δ} (|a|^2 + β|s|^2) e^{-ν(t'-t_k)} dt'`.
The force is ``a = φ s`` in ``gain`` mode (φ held over the step, s the current
separation) and a constant vector in ``vector`` mode; it enters as ``ds = … − a dt``.
Every step draws its noise in one ``normal_`` call (the normals scaled by the flow's
``noise_std`` in the same pass) from the generator passed in, so a seeded generator
gives a bit-reproducible trajectory. The normals are drawn into one buffer that the
flow keeps and the next step overwrites, so a flow's increments and substeps must
return new tensors, never views of them.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import torch
from torch import Tensor

from pirl.physics.config import ABCConfig, BKConfig, FlowConfig, flow_config

State = dict[str, Tensor]


def random_directions(n: int, dim: int, generator: torch.Generator, device, dtype) -> Tensor:
    """``n`` unit vectors uniform on the sphere S^{dim−1}, shape [n, dim]."""
    v = torch.randn((n, dim), generator=generator, device=device, dtype=dtype)
    return v / v.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(dtype).tiny)


class Flow(ABC):
    """A batched SDE for the separation and whatever else the flow carries.

    The state stores each vector component-first (separation shape [d, N], the
    gradient [d, d, N]) so that every elementwise op runs over contiguous rows of
    N; :meth:`separation` and :meth:`relative_velocity` return batch-first [N, d].
    """

    #: Normals each substep draws per environment.
    normals_per_substep: int
    #: True where the relative velocity has no pointwise value (white noise), so the
    #: observed one is the mean over the last step.
    velocity_from_steps = False

    def __init__(self, config: FlowConfig):
        self.config = config.validate()
        self.dim = config.dim
        # dt e^{-ν j dt}, j = 1..Δ/dt: the right-endpoint weights of the step's cost.
        self.cost_weights = [config.dt * math.exp(-config.nu * (j + 1) * config.dt) for j in range(config.n_substeps)]
        self.gain_mode = config.action_mode == "gain"
        self.action_dim = 1 if self.gain_mode else config.dim
        self.mean_velocity = "relative_velocity" in config.observe and self.velocity_from_steps
        self._noise: Tensor | None = None

    def initial_state(self, n: int, generator: torch.Generator, device=None, dtype=torch.float32) -> State:
        """A fresh state for ``n`` environments: |s| = s0 in a uniform direction."""
        s = (self.config.s0 * random_directions(n, self.dim, generator, device, dtype)).T.contiguous()
        state = {"separation": s, **self._initial_extra(s, generator)}
        if self.mean_velocity:
            state["mean_velocity"] = torch.zeros_like(s)
        return state

    def _initial_extra(self, separation: Tensor, generator: torch.Generator) -> State:
        """Flow-specific state besides the separation [d, N] (none by default)."""
        return {}

    @property
    @abstractmethod
    def noise_std(self) -> float:
        """The standard deviation the step's normals are drawn with (a scale common to
        all of them, folded into the draw instead of a pass over the noise)."""

    @abstractmethod
    def _increments(self, noise: Tensor) -> tuple[Tensor, ...]:
        """Turn the step's normals [n_sub, normals_per_substep, N], of standard deviation
        :attr:`noise_std`, into per-substep increments."""

    @abstractmethod
    def _substep(self, state: State, control: Tensor, increments: tuple[Tensor, ...]) -> tuple[State, Tensor]:
        """One Euler–Maruyama substep with the swimmer's displacement ``control`` = −a dt.

        Returns the new state and the flow's relative displacement of the pair.
        """

    def _end_step(self, state: State) -> State:
        """Hook applied once per environment step (none by default)."""
        return state

    def compile(self, **options) -> Flow:
        """Compile the deterministic part of :meth:`step` with ``torch.compile`` (the
        noise stays outside, drawn by torch's own generator, so a seed gives the same
        normals; results agree with eager to float rounding). The first step then
        costs the compile, seconds to tens of seconds."""
        self._advance = torch.compile(self._advance, dynamic=False, **options)
        return self

    def separation(self, state: State) -> Tensor:
        """The separation s = x_passive − x_active, shape [N, d]."""
        return state["separation"].T

    def relative_velocity(self, state: State) -> Tensor:
        """Relative flow velocity v(x_passive) − v(x_active), shape [N, d]."""
        return state["mean_velocity"].T

    def step(self, state: State, action: Tensor, generator: torch.Generator) -> tuple[State, Tensor]:
        """Advance every environment by Δ under ``action`` [N, 1] (gain) or [N, d]
        (force); return the new state and the step's cost, shape [N]."""
        s = state["separation"]
        shape = (len(self.cost_weights), self.normals_per_substep, s.shape[-1])
        noise = self._noise_buffer(shape, s).normal_(0.0, self.noise_std, generator=generator)
        return self._advance(state, action, noise)

    def _noise_buffer(self, shape: tuple[int, ...], like: Tensor) -> Tensor:
        """The buffer the step's normals are drawn into, kept from step to step (a fresh
        4 MB one per step cost the env a quarter of its speed at 16384 colored-BK envs);
        a new one when the shape, device or dtype changes."""
        noise = self._noise
        if noise is None or noise.shape != shape or noise.device != like.device or noise.dtype != like.dtype:
            noise = self._noise = like.new_empty(shape)
        return noise

    def _advance(self, state: State, action: Tensor, noise: Tensor) -> tuple[State, Tensor]:
        """The deterministic part of :meth:`step`, given the step's normals."""
        s = state["separation"]
        dt = self.config.dt
        increments = self._increments(noise)
        if self.gain_mode:
            minus_gain_dt = action.squeeze(-1) * -dt
        else:
            control = action.T * -dt
        weighted_s2 = torch.zeros_like(s)
        displacement = torch.zeros_like(s) if self.mean_velocity else None
        # each substep's slices of the increments, taken in one unbind per increment
        per_substep = zip(*(x.unbind(0) for x in increments), strict=True)
        for weight, substep_increments in zip(self.cost_weights, per_substep, strict=True):
            if self.gain_mode:
                control = state["separation"] * minus_gain_dt
            state, moved = self._substep(state, control, substep_increments)
            sep = state["separation"]
            weighted_s2.addcmul_(sep, sep, value=weight)  # in place: these are this call's own
            if displacement is not None:
                displacement.add_(moved)
        beta = self.config.beta
        weighted_s2 = weighted_s2.sum(0)
        if self.gain_mode:
            cost = (action.squeeze(-1).square() + beta) * weighted_s2
        else:
            cost = beta * weighted_s2 + sum(self.cost_weights) * action.square().sum(-1)
        if displacement is not None:
            state["mean_velocity"] = displacement / self.config.delta
        return self._end_step(state), cost


def _gradient_increments(G: Tensor, D: float, scale: float = 1.0) -> Tensor:
    r"""BK velocity-gradient increments from iid normal matrices ``G`` [..., d, d, N],
    times ``scale`` (folded into the coefficients: no pass of its own).

    :math:`dΣ = a G + b G^\top - \sqrt{D/d}\,\mathrm{tr}(G) I`, with
    :math:`a, b = (\sqrt{Dd} \pm \sqrt{D(d+2)})/2`, so that
    :math:`E[dΣ_{ij} dΣ_{kl}] = D[(d+1)δ_{ik}δ_{jl} − δ_{ij}δ_{kl} − δ_{il}δ_{jk}]\,\mathrm{Var}(G)`;
    it is traceless.
    """
    d = G.shape[-2]
    a = scale * (math.sqrt(D * d) + math.sqrt(D * (d + 2))) / 2
    b = scale * (math.sqrt(D * d) - math.sqrt(D * (d + 2))) / 2
    out = torch.add(a * G, G.transpose(-2, -3), alpha=b)
    trace = G.diagonal(dim1=-3, dim2=-2).sum(-1)
    diagonal = out.diagonal(dim1=-3, dim2=-2)
    diagonal -= scale * math.sqrt(D / d) * trace.unsqueeze(-1)
    return out


def _matvec(M: Tensor, s: Tensor) -> Tensor:
    """Batched M s for component-first matrices [d, d, N] and vectors [d, N]."""
    return (M * s.unsqueeze(0)).sum(1)


class _BKBase(Flow):
    """Noise layout shared by the BK flows: d² gradient normals then d thermal ones,
    all drawn with standard deviation √dt; the gradient increments are those of
    :func:`_gradient_increments` times ``gradient_scale``."""

    #: factor on the gradient increments dΣ (1/τ for the colored flow)
    gradient_scale = 1.0

    def __init__(self, config: BKConfig):
        super().__init__(config)
        self.normals_per_substep = self.dim * self.dim + self.dim

    @property
    def noise_std(self) -> float:
        return math.sqrt(self.config.dt)

    def _increments(self, noise: Tensor) -> tuple[Tensor, Tensor]:
        d = self.dim
        G = noise[:, : d * d].unflatten(1, (d, d))
        thermal = noise[:, d * d :] * math.sqrt(self.config.kappa)
        return _gradient_increments(G, self.config.D, self.gradient_scale), thermal


class WhiteBK(_BKBase):
    r"""White-in-time Batchelor–Kraichnan flow: :math:`ds = dΣ\, s − a\, dt + \sqrt{κ}\, dW`.

    Itô and Stratonovich agree for this gradient, and
    :math:`dE|s|^2/dt = (\tilde D − 2φ) E|s|^2 + dκ` under the gain φ.
    The observed relative velocity is the mean over the last step, Σ dΣ s / Δ.
    """

    velocity_from_steps = True

    def _substep(self, state, control, increments):
        dsigma, thermal = increments
        s = state["separation"]
        moved = _matvec(dsigma, s)
        return dict(state, separation=(s + moved).add_(control).add_(thermal)), moved


class ColoredBK(_BKBase):
    r"""BK gradient through an Ornstein–Uhlenbeck filter of correlation time τ:

    :math:`dσ = −σ/τ\, dt + dΣ/τ`, :math:`ds = σ s\, dt − a\, dt + \sqrt{κ}\, dW`.
    σ starts from the stationary law of the discretised filter, covariance
    :math:`E[dΣ dΣ]/(dt (2τ − dt))`, so it is exactly stationary under the scheme.
    """

    def __init__(self, config: BKConfig):
        super().__init__(config)
        self.gradient_scale = 1.0 / config.tau

    def _initial_extra(self, separation, generator):
        cfg = self.config
        d, n = separation.shape
        G = torch.randn((d, d, n), generator=generator, device=separation.device, dtype=separation.dtype)
        return {"gradient": _gradient_increments(G, cfg.D, 1.0 / math.sqrt(2 * cfg.tau - cfg.dt))}

    def next_gradient(self, sigma: Tensor, dsigma_over_tau: Tensor) -> Tensor:
        """The filter's substep :math:`σ + (dΣ − σ dt)/τ`, from the increment dΣ/τ."""
        return torch.add(dsigma_over_tau, sigma, alpha=1 - self.config.dt / self.config.tau)

    def _substep(self, state, control, increments):
        dsigma_over_tau, thermal = increments
        s, sigma = state["separation"], state["gradient"]
        moved = _matvec(sigma, s) * self.config.dt
        state = dict(
            state,
            separation=(s + moved).add_(control).add_(thermal),
            gradient=self.next_gradient(sigma, dsigma_over_tau),
        )
        return state, moved

    def relative_velocity(self, state):
        """σ s at the current time."""
        return _matvec(state["gradient"], state["separation"]).T


class ABCFlow(Flow):
    r"""Arnold–Beltrami–Childress flow with both particles advected:

    :math:`dx_p = v(x_p) dt + \sqrt{κ} dW_p`, :math:`dx_a = v(x_a) dt + a\,dt + \sqrt{κ} dW_a`,
    :math:`v = (A \sin z + C \cos y,\; B \sin x + A \cos z,\; C \sin y + B \cos x)`.
    The state keeps x_p (wrapped to [−π, π) each step, v being 2π-periodic) and s,
    with x_a = x_p − s, so s keeps full precision however far the pair drifts.
    """

    normals_per_substep = 6

    def __init__(self, config: ABCConfig):
        super().__init__(config)
        self._amplitudes = (config.A, config.B, config.C)

    def velocity(self, x: Tensor, scale: float = 1.0, out: Tensor | None = None) -> Tensor:
        """``scale`` times the ABC velocity at component-first positions ``x`` [3, ...];
        with ``out`` (of ``x``'s shape, not differentiable) written into it, without
        the copy that stacking the three components costs."""
        A, B, C = (scale * amp for amp in self._amplitudes)
        # component k = w_i sin(x_i) + w_j cos(x_j), i = k + 2 and j = k + 1 (mod 3), where
        # each coordinate's sine and cosine share one amplitude w = (B, C, A): one pass
        # scales the three sines
        weights = (B, C, A)
        sin = x.sin().mul_(x.new_tensor(weights).view(3, *(1,) * (x.ndim - 1))).unbind(0)
        cos = x.cos().unbind(0)
        rows = [(sin[(k + 2) % 3], cos[(k + 1) % 3], weights[(k + 1) % 3]) for k in range(3)]
        if out is None:
            return torch.stack([torch.add(sin_i, cos_j, alpha=w) for sin_i, cos_j, w in rows])
        for out_k, (sin_i, cos_j, w) in zip(out.unbind(0), rows, strict=True):
            torch.add(sin_i, cos_j, alpha=w, out=out_k)
        return out

    def velocity_gradient(self, x: Tensor, scale: float = 1.0) -> Tensor:
        r"""``scale`` times :math:`∂v_i/∂x_j` at component-first positions ``x`` [3, ...],
        shape [3, 3, ...] (traceless):

        .. math::  ∇v = \begin{pmatrix} 0 & −C\sin y & A\cos z \\ B\cos x & 0 & −A\sin z \\
                   −B\sin x & C\cos y & 0 \end{pmatrix}.
        """
        A, B, C = (scale * amp for amp in self._amplitudes)
        sin, cos = x.sin(), x.cos()
        zero = torch.zeros_like(x[0])
        return torch.stack(
            (
                torch.stack((zero, -C * sin[1], A * cos[2])),
                torch.stack((B * cos[0], zero, -A * sin[2])),
                torch.stack((-B * sin[0], C * cos[1], zero)),
            )
        )

    def _pair_velocity(self, state: State, scale: float = 1.0) -> tuple[Tensor, Tensor]:
        """``scale`` times v(x_p) − v(x_a) and v(x_p), component-first [3, N] each."""
        xp = state["passive"]
        if torch.compiler.is_compiling():  # the compiler fuses the stacks away; out= would hinder it
            v = self.velocity(torch.stack((xp, xp - state["separation"]), dim=1), scale)
        else:  # eager: (x_p, x_a) and the velocity written in place, without the stacks' copies
            x = xp.new_empty((3, 2, *xp.shape[1:]))
            x_passive, x_active = x.unbind(1)
            x_passive.copy_(xp)
            torch.sub(xp, state["separation"], out=x_active)
            v = self.velocity(x, scale, out=torch.empty_like(x))
        vp, va = v.unbind(1)
        return vp - va, vp

    def _initial_extra(self, separation, generator):
        xp = torch.rand(separation.shape, generator=generator, device=separation.device, dtype=separation.dtype)
        return {"passive": (2 * xp - 1) * math.pi}

    @property
    def noise_std(self) -> float:
        return math.sqrt(self.config.kappa * self.config.dt)

    def _increments(self, noise):
        passive = noise[:, :3]
        return passive, passive - noise[:, 3:]

    def _substep(self, state, control, increments):
        passive_noise, separation_noise = increments
        moved, passive_moved = self._pair_velocity(state, scale=self.config.dt)
        state = dict(
            state,
            passive=(state["passive"] + passive_moved).add_(passive_noise),
            separation=(state["separation"] + moved).add_(control).add_(separation_noise),
        )
        return state, moved

    def _end_step(self, state):
        state["passive"] = torch.remainder(state["passive"] + math.pi, 2 * math.pi) - math.pi
        return state

    def relative_velocity(self, state):
        """v(x_p) − v(x_a) at the current time."""
        return self._pair_velocity(state)[0].T


FLOWS: dict[str, type[Flow]] = {"bk": WhiteBK, "bk_colored": ColoredBK, "abc": ABCFlow}


def make_flow(flow: str | FlowConfig = "bk_colored", **overrides) -> Flow:
    """Build a flow from its name (with parameter overrides) or from a config."""
    if isinstance(flow, str):
        flow = flow_config(flow, **overrides)
    elif overrides:
        flow = flow.replace(**overrides)
    return FLOWS[flow.name](flow)


__all__ = ["FLOWS", "ABCFlow", "ColoredBK", "Flow", "WhiteBK", "make_flow", "random_directions"]
