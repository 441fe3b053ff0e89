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
return new tensors, never views of them. A batch of one on the CPU steps through the
flow's :attr:`Flow.scalar_step` (float64 scalar math) on the same normals instead of the
batched loop.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor

from pirl.physics.config import FlowConfig

State = dict[str, Tensor]
#: One generator, or one per block of consecutive envs (a population's members: block b
#: of n/B envs draws all its randomness from generator b, as a run of n/B envs alone would).
Generators = torch.Generator | Sequence[torch.Generator]
#: One environment's state in scalar math: the flow state's keys, each value the
#: tensor's entries without the batch axis as (nested) lists of floats.
ScalarState = dict[str, list]
#: One environment of a flow in float64 scalar math: ``step(state, action, noise)`` advances
#: ``state`` (a :data:`ScalarState`, replaced entry by entry) by Δ under the gain or force
#: ``action`` (a list) with the step's normals ``noise`` (Δ/dt rows of
#: ``normals_per_substep``, standard deviation ``noise_std``) and returns the step's cost.
ScalarStep = Callable[[ScalarState, list[float], list[list[float]]], float]
#: One environment as a plain numpy loop: ``step(action, noise)`` with numpy arrays,
#: :data:`ScalarStep` on a state of its own, ``step.state``.
NumpyStepper = Callable[[np.ndarray, np.ndarray], float]


def unit_vectors(normals: Tensor, dim: int = -1) -> Tensor:
    """iid standard ``normals`` scaled to unit length along ``dim``: uniform on the sphere."""
    return normals / normals.norm(dim=dim, keepdim=True).clamp_min(torch.finfo(normals.dtype).tiny)


def batch_first(x: Tensor) -> Tensor:
    """A component-first state tensor [d, …, N] as batch-first [N, …, d] (its axes reversed:
    a pair's [d, N] transposed, a swarm's [d, M, N] to [N, M, d])."""
    return x.permute(*range(x.ndim - 1, -1, -1))


def random_directions(n: int, dim: int, generator: torch.Generator, device, dtype) -> Tensor:
    """``n`` unit vectors uniform on the sphere S^{dim−1}, shape [n, dim]."""
    return unit_vectors(torch.randn((n, dim), generator=generator, device=device, dtype=dtype))


def float64_normals(shape: tuple[int, ...], generator: torch.Generator, device) -> Tensor:
    """Standard normals drawn in float32 (several times faster than float64 on CPU), as
    float64: the noise of the tangent dynamics (:mod:`pirl.physics.lyapunov`)."""
    return torch.randn(shape, generator=generator, device=device).to(torch.float64)


class Flow(ABC):
    """A batched SDE for the separation and whatever else the flow carries.

    The state stores each vector component-first (separation shape [d, N], the
    gradient [d, d, N]) so that every elementwise op runs over contiguous rows of
    N; :meth:`separation` and :meth:`relative_velocity` return batch-first [N, d].

    A flow is one module of :mod:`pirl.physics.flows` holding its config dataclass
    (:attr:`config_class`) and this stepper; what the rest of pirl needs to know of a
    flow is an attribute or a method here: its gym id, the separation's diffusivity,
    whether its optimal control is known, its tangent dynamics (for the Lyapunov
    estimate of D̃) and its step of one environment in scalar math (:attr:`scalar_step`).
    """

    #: The flow's parameters (a :class:`FlowConfig` subclass whose ``name`` is the flow's).
    config_class: ClassVar[type[FlowConfig]]
    #: Its gymnasium id (``pirl/<Name>-v0``).
    gym_id: ClassVar[str]
    #: Normals each substep draws per environment.
    normals_per_substep: int
    #: Normals of a fresh state besides its direction's (see :meth:`_initial_extra`).
    extra_start_normals = 0
    #: True where the relative velocity has no pointwise value (white noise), so the
    #: observed one is the mean over the last step.
    velocity_from_steps = False
    #: True where the optimal control of the flow is known in closed form (the Riccati
    #: gain of white BK, :func:`pirl.physics.theory.riccati_gain`).
    has_known_optimum: ClassVar[bool] = False
    #: Normals a substep draws for what every particle of an env shares (the BK flows'
    #: velocity gradient; none for a steady field), and None where the flow cannot carry
    #: more than a pair (see :meth:`swarm_increments` and :mod:`pirl.physics.swarm`).
    shared_normals: int | None = None
    #: One environment's step in float64 scalar math (:data:`ScalarStep`): a method of the
    #: flows that have one, which :meth:`step` takes for a batch of one on the CPU, and
    #: None for the others (a batch of one then steps as any batch does).
    scalar_step: ScalarStep | None = None

    def __init__(self, config: FlowConfig):
        self.config = config.validate()
        self.dim = config.dim
        # dt e^{-ν j dt}, j = 1..Δ/dt: the right-endpoint weights of the step's cost.
        self.cost_weights = [config.dt * math.exp(-config.nu * (j + 1) * config.dt) for j in range(config.n_substeps)]
        self._weights_sum = sum(self.cost_weights)
        self.gain_mode = config.action_mode == "gain"
        self.action_dim = 1 if self.gain_mode else config.dim
        self.mean_velocity = "relative_velocity" in config.observe and self.velocity_from_steps
        self._noise: Tensor | None = None
        self._compiled = False

    def initial_state(self, n: int, generator: Generators, device=None, dtype=torch.float32) -> State:
        """A fresh state for ``n`` environments: |s| = s0 in a uniform direction, the
        flow's own start besides (with one generator per block, each block's as its own
        run would draw it): :meth:`start_from_normals` of :meth:`start_normals`."""
        return self.start_from_normals(self.start_normals(n, generator, device, dtype))

    def start_normals(self, n: int, generator: Generators, device=None, dtype=torch.float32) -> Tensor:
        """All the randomness of ``n`` fresh starts, [n, :attr:`normals_per_start`] standard
        normals, in one draw per generator (one per block: each block's ``n/B`` rows as
        its own run draws them), so that any envs' starts cost one call."""
        if not isinstance(generator, torch.Generator):
            size = n // len(generator)
            return torch.cat([self.start_normals(size, g, device, dtype) for g in generator])
        return torch.randn((n, self.normals_per_start), generator=generator, device=device, dtype=dtype)

    @property
    def normals_per_start(self) -> int:
        """Normals one env's fresh state is made of: its direction's d, then the flow's own."""
        return self.dim + self.extra_start_normals

    def start_from_normals(self, normals: Tensor) -> State:
        """Fresh states from :meth:`start_normals`' normals [n, normals_per_start]: the
        separation s0·z/|z| from the first d, the flow's own from the rest."""
        z = normals.T.contiguous()  # component-first: each component's n in a row
        s = self.config.s0 * unit_vectors(z[: self.dim], dim=0)
        state = {"separation": s, **self._initial_extra(s, z[self.dim :])}
        if self.mean_velocity:
            state["mean_velocity"] = torch.zeros_like(s)
        return state

    def _initial_extra(self, separation: Tensor, normals: Tensor) -> State:
        """Flow-specific state besides the separation [d, N], from ``normals``
        [:attr:`extra_start_normals`, N] (none by default)."""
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

    def swarm_increments(self, shared: Tensor, target: Tensor, separation: Tensor) -> tuple[Tensor, ...]:
        """The increments :meth:`_substep` takes for a swarm (:mod:`pirl.physics.swarm`): from
        the step's :attr:`shared_normals` normals [n_sub, ·, N] (standard deviation √dt), the
        target's noise [n_sub, d, 1, N] and each separation's [n_sub, d, M, N] (scaled)."""
        raise NotImplementedError(f"flow {self.config.name!r} cannot carry a swarm")

    def _end_step(self, state: State) -> State:
        """Hook applied once per environment step (none by default)."""
        return state

    def compile(self, **options) -> Flow:
        """Compile the deterministic part of :meth:`step` with ``torch.compile`` (the
        noise stays outside, drawn by torch's own generator, so a seed gives the same
        normals; results agree with eager to float rounding). The first step then
        costs the compile, seconds to tens of seconds."""
        self._advance = torch.compile(self._advance, dynamic=False, **options)
        self._compiled = True
        return self

    @property
    def separation_diffusivity(self) -> float:
        """The diffusivity of the separation s: κ where one particle carries the noise
        (the BK flows), 2κ where both do (the advected pairs)."""
        return self.config.kappa

    def tangent_increments(self, n: int, generator: torch.Generator, device=None) -> Iterator[Tensor]:
        r"""Yield :math:`∫ ∇v\, dt'` over successive substeps along ``n`` Lagrangian paths
        from the flow's start, component-first [d, d, n] in float64: the tangent dynamics
        :math:`dW = (∫∇v)\, W` that :mod:`pirl.physics.lyapunov` integrates."""
        raise NotImplementedError(
            f"flow {self.config.name!r} has no tangent dynamics: give the physicist's D̃ (baseline.dtilde=<number>)"
        )

    def numpy_stepper(self, state: dict[str, np.ndarray]) -> NumpyStepper | None:
        """One environment of this flow as a plain numpy and Python loop: :attr:`scalar_step`
        on a state of its own, started from ``state`` (one env's arrays without their batch
        axis), the action and the step's normals given as numpy arrays (drawn by the caller
        in one call). What one env written for speed in Python does: the bench's single-env
        baseline. None where the flow has no scalar step."""
        scalar_step = self.scalar_step
        if scalar_step is None:
            return None
        own = {key: np.asarray(value).tolist() for key, value in state.items()}

        def step(action: np.ndarray, noise: np.ndarray) -> float:
            return scalar_step(own, action.tolist(), noise.tolist())

        step.state = own
        return step

    def scalar_control(self, action: list[float]) -> tuple[float, list[float]]:
        """An action as the scalar steps apply it, s ← shrink·s + push + …: in gain mode
        shrink = 1 − φ dt and no push, else shrink = 1 and push = −a dt per component."""
        dt = self.config.dt
        if self.gain_mode:
            return 1.0 - action[0] * dt, [0.0] * self.dim
        return 1.0, [-a * dt for a in action]

    def scalar_cost(self, weighted_s2: float, action: list[float]) -> float:
        """The step cost Σ_j w_j (|a_j|² + β|s_j|²) from ``weighted_s2`` = Σ_j w_j |s_j|², as
        :meth:`step` weighs it: (φ² + β) times it in gain mode (a = φ s), else β times it
        plus Σ_j w_j |a|² for the force ``action`` held over the step."""
        if self.gain_mode:
            return (action[0] * action[0] + self.config.beta) * weighted_s2
        return self.config.beta * weighted_s2 + self._weights_sum * sum(a * a for a in action)

    def separation(self, state: State) -> Tensor:
        """The separation s = x_passive − x_active, shape [N, d]."""
        return batch_first(state["separation"])

    def relative_velocity(self, state: State) -> Tensor:
        """Relative flow velocity v(x_passive) − v(x_active), shape [N, d]."""
        return batch_first(state["mean_velocity"])

    @torch.no_grad()
    def step(self, state: State, action: Tensor, generator: Generators) -> tuple[State, Tensor]:
        """Advance every environment by Δ under ``action`` [N, 1] (gain) or [N, d]
        (force); return the new state and the step's cost, shape [N]. No autograd graph
        is built through the state: an action that requires grad enters as its value.
        With one generator per block of envs, each block draws the normals it would draw alone."""
        s = state["separation"]
        shape = (len(self.cost_weights), self.normals_per_substep, s.shape[-1])
        if isinstance(generator, torch.Generator):
            noise = self._noise_buffer(shape, s).normal_(0.0, self.noise_std, generator=generator)
        else:  # block-major, each block contiguous as a run of its own would draw it
            blocks = len(generator)
            buffer = self._noise_buffer((blocks, *shape[:2], shape[2] // blocks), s)
            for block, g in zip(buffer.unbind(0), generator, strict=True):
                block.normal_(0.0, self.noise_std, generator=g)
            noise = buffer.permute(1, 2, 0, 3).reshape(shape)
        if shape[-1] == 1 and self.scalar_step is not None and not self._compiled and s.device.type == "cpu":
            return self._advance_one(state, action, noise)
        return self._advance(state, action, noise)

    def _advance_one(self, state: State, action: Tensor, noise: Tensor) -> tuple[State, Tensor]:
        """:meth:`_advance` of one environment through :attr:`scalar_step`, the same
        normals in the same order: a batch of one pays a few small torch ops per substep
        for no arithmetic, the scalar step Python's float math. It computes in float64
        and rounds the state to its dtype once a step (the batched step rounds every op),
        so a float32 env of one agrees with a batch's env to float32 rounding."""
        one = {key: value[..., 0].tolist() for key, value in state.items()}
        cost = self.scalar_step(one, action[0].tolist(), noise[..., 0].tolist())
        dtype = state["separation"].dtype
        state = {key: torch.tensor(value, dtype=dtype).unsqueeze_(-1) for key, value in one.items()}
        return state, torch.tensor([cost], dtype=dtype)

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
            cost = beta * weighted_s2 + self._weights_sum * action.square().sum(-1)
        if displacement is not None:
            state["mean_velocity"] = displacement / self.config.delta
        return self._end_step(state), cost
