"""One batched TorchRL environment over any flow of :mod:`pirl.physics`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from pirl.physics.config import ACTION_BOUND, FlowConfig
from pirl.physics.flows import Flow, make_flow
from pirl.validation import check_device, check_int

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def resolve_dtype(dtype: str | torch.dtype) -> torch.dtype:
    """``torch.float32``/``torch.float64`` from a dtype or its name."""
    if isinstance(dtype, str):
        if dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {list(_DTYPES)}, got {dtype!r}")
        return _DTYPES[dtype]
    if dtype not in _DTYPES.values():
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype!r}")
    return dtype


def action_range_error() -> ValueError:
    """The error of an action that is not finite or outside [−5, 5], worded once for
    every env that checks one (:meth:`SwimmerEnv.advance`, the gymnasium single env)."""
    return ValueError(f"action must be finite and within [-{ACTION_BOUND:g}, {ACTION_BOUND:g}]")


def is_cut(separation, max_separation: float):
    """Whether the episode is cut: |s| > ``max_separation`` over the last axis of ``separation``
    (a torch tensor [N, d] gives [N], a numpy array [d] a numpy bool). The one test of the cut,
    for every env (:meth:`SwimmerEnv.advance`, the gymnasium single env's scalar step)."""
    return (separation * separation).sum(-1) > max_separation**2


class Transition(NamedTuple):
    """One step of :meth:`SwimmerEnv.advance`: the keys of its ``step`` output but ``done``, [N, ·] each."""

    observation: torch.Tensor
    time: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    cut: torch.Tensor


class SwimmerEnv(EnvBase):
    """An active particle swimming after a passive one, ``num_envs`` at a time.

    Keys: ``observation`` (the separation s = x_passive − x_active, then the relative
    flow velocity if ``observe`` asks for it, shape [N, d·len(observe)]), ``time``
    ([N, 1], k Δ from an integer step counter), ``action`` (the gain φ ∈ [−5, 5],
    shape [N, 1], or a force in [−5, 5]^d with ``action_mode="vector"``),
    ``reward`` = −cost of the step ([N, 1]); the done entries, [N, 1] each: ``truncated``
    at the horizon T and when |s| exceeds ``max_separation``, ``cut`` in the latter case
    alone, ``terminated`` never (the problem has no terminal state).

    The cut at ``max_separation`` keeps the numbers finite; the paper's problem has none,
    so it is a truncation (gymnasium's "out of bounds"): TorchRL's estimators bootstrap
    there with the critic's value of the cut state, as at the horizon. ``cut`` is a leaf
    of the done spec, so collectors, ``step_mdp`` and partial resets carry it (resetting
    on it as on any done leaf, which changes nothing: a cut step is truncated), and
    evaluation counts the cut episodes and training curves keep them (a truncation short
    of T that is no cut is ``collector.desynchronize``'s).

    Args:
        flow: a flow name (``bk``, ``bk_colored``, ``abc``), a :class:`FlowConfig`
            or a built :class:`~pirl.physics.flows.Flow`.
        num_envs: the batch size N.
        device: where the state lives and the noise is drawn.
        dtype: ``float32`` (default) or ``float64``.
        seed: seed of the environment's own ``torch.Generator``; or a list of B seeds
            (``num_envs`` a multiple of B): B blocks of ``num_envs/B`` consecutive envs, block b
            drawing everything (starts, noise, truncation limits) from a generator seeded
            ``seed[b]``, as ``SwimmerEnv(num_envs=num_envs/B, seed=seed[b])`` alone would (a
            population of runs in one env).
        compile_flow: ``torch.compile`` the flow's substep loop (faster at large
            batches; the first step pays the compile). Not ``compile=``: that is
            TorchRL's own keyword of every ``EnvBase``, which its metaclass takes
            before ``__init__`` to compile ``step_and_maybe_reset``.
        **overrides: flow parameters (``kappa=0.0``, ``observe=[...]``, …).

    Example:
        >>> env = SwimmerEnv("abc", num_envs=1024, seed=0)
        >>> rollout = env.rollout(200)
    """

    batch_locked = True
    #: Check every action (finite, within the bounds) before the step: one host read per
    #: step off the CPU. A trainer whose actor is bounded by construction and whose batches
    #: are checked finite before any update turns it off (see docs/gpu.md).
    check_actions = True

    def __init__(
        self,
        flow: str | FlowConfig | Flow = "bk_colored",
        *,
        num_envs: int = 1,
        device: torch.device | str | None = None,
        dtype: str | torch.dtype = torch.float32,
        seed: int | Sequence[int] | None = None,
        compile_flow: bool = False,
        **overrides,
    ):
        check_int("num_envs", num_envs, low=1)
        if isinstance(seed, Sequence) and (not seed or num_envs % len(seed)):
            raise ValueError(f"seed must be one seed or a list of B > 0 seeds, num_envs={num_envs} a multiple of B")
        check_device(torch.device("cpu") if device is None else device)
        pair = (
            flow
            if isinstance(flow, Flow) and not overrides
            else make_flow(flow.config if isinstance(flow, Flow) else flow, **overrides)
        )
        self.config = pair.config
        # compiled, a stepper of its own: the flow passed in stays as it was
        self.flow = self._stepper(make_flow(self.config)).compile() if compile_flow else self._stepper(pair)
        self.num_envs = num_envs
        self._float = resolve_dtype(dtype)
        super().__init__(device=device if device is not None else "cpu", batch_size=torch.Size([num_envs]))
        self._make_specs()
        self._action_shape = tuple(self.full_action_spec[self.action_key].shape)
        self._state: dict[str, torch.Tensor] | None = None
        self._steps = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self._limits = torch.full_like(self._steps, self.config.n_steps)
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        if isinstance(seed, Sequence):
            self._set_seed(list(seed))
        else:
            self.set_seed(seed)

    def _stepper(self, pair: Flow) -> Flow:
        """What steps the env's state: the pair's flow itself (a swarm's wraps it)."""
        return pair

    def _make_specs(self) -> None:
        n, cfg, dtype = self.num_envs, self.config, self._float
        obs_dim = cfg.dim * len(cfg.observe)
        self.observation_spec = Composite(
            observation=Unbounded((n, obs_dim), dtype=dtype, device=self.device),
            time=Bounded(0.0, cfg.horizon, (n, 1), dtype=dtype, device=self.device),
            shape=(n,),
        )
        self.action_spec = Bounded(
            -ACTION_BOUND, ACTION_BOUND, (n, self.flow.action_dim), dtype=dtype, device=self.device
        )
        self.reward_spec = Unbounded((n, 1), dtype=dtype, device=self.device)
        flag = Categorical(2, (n, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), cut=flag.clone(), shape=(n,)
        )

    # ------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | list[int] | None) -> None:
        seeds = seed if isinstance(seed, list) else [seed]
        name = "seed[]" if isinstance(seed, list) else "seed"
        self._seeds = [check_int(name, s, low=0, high=2**63 - 1) for s in seeds]
        self._rngs = [torch.Generator(device=self.device).manual_seed(s) for s in self._seeds]

    @property
    def rng(self) -> torch.Generator | list[torch.Generator]:
        """The env's generator, or its blocks' (one per seed of a list)."""
        return self._rngs[0] if len(self._rngs) == 1 else self._rngs

    @property
    def blocks(self) -> int:
        """The number of blocks of envs with generators of their own (1 for one seed)."""
        return len(self._rngs)

    def to(self, device) -> SwimmerEnv:
        """Move the specs, the state and the generator (reseeded: a CPU generator's
        state does not transfer to another device)."""
        device = torch.device(device)
        super().to(device)
        if self._state is not None:
            self._state = {k: v.to(device) for k, v in self._state.items()}
        self._steps = self._steps.to(device)
        self._limits = self._limits.to(device)
        self._set_seed(self._seeds if self.blocks > 1 else self._seeds[0])
        return self

    def desynchronize(self) -> None:
        """Truncate the current episode of each env after a uniform random number of
        steps in [1, T/Δ] (from the env's generator), so that the batch's later
        episodes are spread over the horizon instead of starting together: a
        training batch of consecutive steps then covers all times. The truncated
        episodes stay valid data (truncation bootstraps); later ones run to T."""
        n_steps, size = self.config.n_steps, self.num_envs // self.blocks
        self._limits = torch.cat(
            [torch.randint(1, n_steps + 1, (size,), generator=g, device=self.device) for g in self._rngs]
        )

    # ------------------------------------------------------------------ state
    def get_extra_state(self) -> dict:
        """What ``state_dict()`` carries (``nn.Module``'s extra-state hook): the flow
        state, the step counters, the per-env truncation limits and the generator, so
        that an env given ``load_state_dict`` of it continues bit for bit."""
        return {
            "flow_state": None if self._state is None else {k: v.clone() for k, v in self._state.items()},
            "steps": self._steps.clone(),
            "limits": self._limits.clone(),
            "seed": self._seeds[0] if self.blocks == 1 else list(self._seeds),
            "rng": self._rngs[0].get_state() if self.blocks == 1 else [g.get_state() for g in self._rngs],
        }

    def set_extra_state(self, state: dict) -> None:
        """Restore what :meth:`get_extra_state` saved (same ``num_envs``, same flow)."""
        saved = tuple(state["steps"].shape)
        if saved != (self.num_envs,):
            raise ValueError(f"the saved env state is of {saved[0]} envs, this env has num_envs={self.num_envs}")
        flow_state = state["flow_state"]
        if flow_state is not None and self._state is not None and set(flow_state) != set(self._state):
            raise ValueError(f"the saved flow state has {sorted(flow_state)}, this flow has {sorted(self._state)}")
        self._state = None if flow_state is None else {k: v.to(self.device) for k, v in flow_state.items()}
        self._steps = state["steps"].to(self.device)
        self._limits = state["limits"].to(self.device)
        self._set_seed(state["seed"])
        for g, rng in zip(self._rngs, state["rng"] if self.blocks > 1 else [state["rng"]], strict=True):
            g.set_state(rng)

    # ------------------------------------------------------------------ dynamics
    def _observation(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``observation`` [N, d·len(observe)] and ``time`` [N, 1] of the current state."""
        parts = {
            "separation": self.flow.separation,
            "relative_velocity": self.flow.relative_velocity,
        }
        # the parts are transposed views of the flow's component-first [d, N] state: their
        # columns are contiguous rows, which one stack copies faster than a transposed
        # .contiguous() or cat does
        columns = [column for name in self.config.observe for column in parts[name](self._state).unbind(-1)]
        time = self._steps.unsqueeze(-1).to(self._float) * self.config.delta  # k Δ in the env's dtype
        return torch.stack(columns, -1), time

    def _observe(self) -> TensorDict:
        observation, time = self._observation()
        return TensorDict({"observation": observation, "time": time}, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if self._state is None or mask is None:
            mask = torch.ones_like(self._steps, dtype=torch.bool)
            self._state = self.flow.initial_state(self.num_envs, self.rng, self.device, self._float)
        else:  # each block draws the starts of its resetting envs only, in one call, as it would alone
            mask = mask.reshape(self.num_envs)
            counts = mask.view(self.blocks, -1).sum(1).tolist()
            draws = [
                self.flow.start_normals(count, g, self.device, self._float)
                for count, g in zip(counts, self._rngs, strict=True)
                if count
            ]
            if draws:
                fresh = self.flow.start_from_normals(torch.cat(draws))
                rows = mask.nonzero().squeeze(-1)  # block-major, as the draws
                for key, value in self._state.items():
                    value[..., rows] = fresh[key]
        self._steps = torch.where(mask, 0, self._steps)
        self._limits = torch.where(mask, self.config.n_steps, self._limits)
        out = self._observe()
        flag = torch.zeros((self.num_envs, 1), dtype=torch.bool, device=self.device)
        out.update({"done": flag, "terminated": flag.clone(), "truncated": flag.clone(), "cut": flag.clone()})
        return out

    def advance(self, action: torch.Tensor) -> Transition:
        """One step Δ of every env under ``action`` (its spec's shape), checked as :meth:`step`
        checks it, without TorchRL's step machinery (no tensordict, no spec checks): what a
        single-env loop (the gymnasium env) needs, the same step as :meth:`step`'s."""
        expected = self._action_shape
        if action.shape != expected:
            raise ValueError(f"action must have shape {tuple(expected)}, got {tuple(action.shape)}")
        action = action.to(self._float)
        if self.check_actions and not action.abs().le(ACTION_BOUND).all():  # NaN fails the comparison
            raise action_range_error()
        self._state, cost = self.flow.step(self._state, action, self.rng)
        self._steps = self._steps + 1
        observation, time = self._observation()
        cut = self._cut()
        truncated = (self._steps >= self._limits).unsqueeze(-1) | cut
        return Transition(observation, time, (-cost).unsqueeze(-1), torch.zeros_like(cut), truncated, cut)

    def _cut(self) -> torch.Tensor:
        """Whether each env's state is past ``max_separation``, [N, 1]."""
        return is_cut(self.flow.separation(self._state), self.config.max_separation).unsqueeze(-1)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        step = self.advance(tensordict.get("action"))
        return TensorDict(
            {**step._asdict(), "done": step.terminated | step.truncated}, batch_size=self.batch_size, device=self.device
        )
