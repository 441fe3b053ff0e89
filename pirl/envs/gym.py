"""Gymnasium environments over :class:`~pirl.envs.swimmer.SwimmerEnv`.

Both classes below drive one :class:`SwimmerEnv` (and so the one flow stepper of
:mod:`pirl.physics.flows`) and only translate at the boundary: numpy in and out,
torch inside.

- :class:`SwimmerGymEnv` is one ``gymnasium.Env``: a ``SwimmerEnv`` with
  ``num_envs=1`` that seeds it and draws its starts, stepped by the flow's scalar step
  (:attr:`~pirl.physics.flows.base.Flow.scalar_step`, what ``SwimmerEnv.step`` runs for
  one env) on a state kept as Python floats, with the same checks, the same normals from
  the same generator and the same rounding to the env's dtype each step, so its episodes
  are those of ``SwimmerEnv(num_envs=1)``; the torch tensors and TorchRL's per-step
  tensordicts would cost one env several times its physics. With ``compile_flow`` it
  steps through :meth:`SwimmerEnv.advance` and its compiled torch loop instead.
- :class:`SwimmerVectorEnv` is a ``gymnasium.vector.VectorEnv`` natively batched: a
  ``SwimmerEnv`` with ``num_envs=n``, stepped in one call, with gymnasium's
  next-step autoreset.

Importing :mod:`pirl` registers every flow's id, ``pirl/BK-v0``, ``pirl/BKColored-v0``,
``pirl/ABC-v0``, … (:func:`register_gym_envs`), so that ``gymnasium.make("pirl:pirl/ABC-v0")``
works in a fresh interpreter and ``gymnasium.make_vec(id, num_envs=n)`` builds the
native vector env. Constructor keyword arguments are the fields of the flow's
:class:`~pirl.physics.config.FlowConfig`, validated by it (errors name ``flow.<field>``),
plus ``observe_time``, ``dtype``, ``device`` and ``compile_flow``.

Seeding: ``reset(seed=s)`` seeds the ``torch.Generator`` of the underlying
``SwimmerEnv`` with ``s``, so the single env's episode is that of
``SwimmerEnv(num_envs=1, seed=s)`` and the vector env's batch is that of
``SwimmerEnv(num_envs=n, seed=s)`` (one generator for all n: sub-env ``i`` is *not*
the single env seeded ``s + i``; ``make_vec(..., vectorization_mode="sync")`` gives
that, at the single-env speed).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from tensordict import TensorDict, TensorDictBase

from pirl.envs.swimmer import SwimmerEnv, action_range_error, is_cut, resolve_dtype
from pirl.physics.config import ACTION_BOUND, FlowConfig
from pirl.physics.flows import FLOWS, flow_config
from pirl.physics.flows.base import ScalarState
from pirl.validation import check_int


def gym_ids() -> dict[str, str]:
    """Every flow's gymnasium id (the flow's ``gym_id``) and the flow it builds."""
    return {flow.gym_id: name for name, flow in FLOWS.items()}


def register_gym_envs() -> None:
    """Register every flow's gymnasium id with gymnasium; a no-op for ids already there."""
    for env_id, flow in gym_ids().items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point=f"{__name__}:SwimmerGymEnv",
                vector_entry_point=f"{__name__}:SwimmerVectorEnv",
                kwargs={"flow": flow},
            )


def _flow_config(owner: str, flow: str | FlowConfig, overrides: dict[str, Any]) -> FlowConfig:
    """The validated config of ``flow`` with ``overrides``: ``ValueError`` naming
    ``flow.<field>`` for a bad value, ``TypeError`` (Python's own, which TorchRL's
    ``GymEnv`` relies on to drop ``frameskip``) for a name that is no field."""
    if not isinstance(flow, (str, FlowConfig)):
        raise ValueError(f"flow must be a flow name or a FlowConfig, got {flow!r}")
    base = flow_config(flow) if isinstance(flow, str) else flow.validate()
    fields = sorted(f.name for f in dataclasses.fields(base))
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise TypeError(
            f"{owner}.__init__() got an unexpected keyword argument {unknown[0]!r}; "
            f"the {base.name!r} flow takes {fields}, besides observe_time, dtype, device and compile_flow"
        )
    return base.replace(**overrides)


def _check_seed(seed: Any) -> int | None:
    return None if seed is None else check_int("seed", seed, low=0, high=2**63 - 1)


def _check_options(options: dict[str, Any] | None) -> None:
    if options:
        raise ValueError(f"options: reset takes no options, got {sorted(options)}")


def _action_array(action: Any, space: spaces.Box) -> np.ndarray:
    """``action`` as an array of the space's shape and dtype."""
    array = np.asarray(action, dtype=space.dtype)
    if array.shape != space.shape:
        raise ValueError(f"action must have shape {space.shape}, got {array.shape}")
    return array


def _check_action(action: Any, space: spaces.Box) -> torch.Tensor:
    """``action`` as a float tensor of the space's shape (the range is checked by SwimmerEnv)."""
    # a tensor of its own, without torch.tensor's slower path
    return torch.from_numpy(_action_array(action, space).copy())


class _Batch:
    """A :class:`SwimmerEnv` of ``num_envs`` with the numpy boundary both gymnasium envs share.

    Observation: the SwimmerEnv ``observation`` with the time appended when
    ``observe_time``; info: ``time`` [N] and ``separation`` [N, d] after the step, and
    ``cut`` [N] (the step truncated the episode at ``max_separation``; False after a reset).
    """

    def __init__(
        self,
        owner: str,
        flow: str | FlowConfig,
        num_envs: int,
        observe_time: bool,
        dtype: str | torch.dtype,
        device: torch.device | str | None,
        compile_flow: bool,
        overrides: dict[str, Any],
    ):
        if not isinstance(observe_time, bool):
            raise ValueError(f"observe_time must be True or False, got {observe_time!r}")
        self.observe_time = observe_time
        config = _flow_config(owner, flow, overrides)
        self.env = SwimmerEnv(config, num_envs=num_envs, device=device, dtype=dtype, compile_flow=compile_flow)
        self._action = TensorDict(batch_size=self.env.batch_size, device=self.env.device)
        self._last: TensorDictBase | None = None
        cfg = self.env.config
        np_dtype = torch.empty((), dtype=resolve_dtype(dtype)).numpy().dtype
        width = cfg.dim * len(cfg.observe) + observe_time
        low, high = np.full(width, -np.inf, dtype=np_dtype), np.full(width, np.inf, dtype=np_dtype)
        if observe_time:
            low[-1], high[-1] = 0.0, cfg.horizon
        self.observation_space = spaces.Box(low, high, dtype=np_dtype)
        self.action_space = spaces.Box(-ACTION_BOUND, ACTION_BOUND, (self.env.flow.action_dim,), dtype=np_dtype)

    def _outputs(
        self, observation: torch.Tensor, time: torch.Tensor, cut: torch.Tensor | None = None
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        if self.observe_time:
            observation = torch.cat((observation, time), -1)
        separation = self.env.flow.separation(self.env._state)
        info = {
            "time": time.squeeze(-1).numpy(force=True),
            "separation": separation.numpy(force=True).copy(),
            "cut": np.zeros(len(time), dtype=bool) if cut is None else cut.squeeze(-1).numpy(force=True),
        }
        return observation.numpy(force=True), info

    def reset(self, seed: int | None = None, mask: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
        """Reseed (if ``seed`` is given) and reset every environment, or those where ``mask``
        (after a step: TorchRL's partial reset fills the others in from that step's output)."""
        if seed is not None:
            self.env.set_seed(seed)
        if mask is None:
            self._last = self.env.reset()
        else:
            td = self._last.clone()
            td["_reset"] = torch.as_tensor(mask, device=self.env.device).unsqueeze(-1)
            self._last = self.env.reset(td)
        return self._outputs(self._last["observation"], self._last["time"])

    def step(self, action: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step every environment under ``action`` [N, 1] or [N, d] through ``SwimmerEnv.step``
        (whose output a later partial reset reads)."""
        if self._last is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        self._action["action"] = action.to(self.env.device)
        td = self._last = self.env.step(self._action)["next"]
        obs, info = self._outputs(td["observation"], td["time"], td["cut"])
        reward = td["reward"].squeeze(-1).numpy(force=True).astype(np.float64)
        terminated = td["terminated"].squeeze(-1).numpy(force=True)
        truncated = td["truncated"].squeeze(-1).numpy(force=True)
        return obs, reward, terminated, truncated, info

    def advance(self, action: torch.Tensor) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Step the one environment under ``action`` [1, ·] through ``SwimmerEnv.advance``:
        the same step as :meth:`step` without TorchRL's per-step tensordicts and checks,
        which cost a single env more than its physics."""
        if self._last is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        step = self.env.advance(action.to(self.env.device))
        obs, info = self._outputs(step.observation, step.time, step.cut)
        return obs, float(step.reward), bool(step.terminated), bool(step.truncated), info


class SwimmerGymEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """One swimmer as a ``gymnasium.Env``: a :class:`SwimmerEnv` with ``num_envs=1``.

    Spaces: observation ``Box(-inf, inf, (d·len(observe),))`` (the separation, and the
    relative velocity if ``observe`` asks), with the time ``k Δ ∈ [0, T]`` appended when
    ``observe_time``; action ``Box(-5, 5, (1,))`` for the gain φ or ``Box(-5, 5, (d,))``
    for the force. ``reward`` = −cost of the step; ``truncated`` at the horizon T (the
    env's own step counter, so no ``TimeLimit`` is registered) and when |s| exceeds
    ``max_separation`` (the cut: ``info["cut"]`` is True), ``terminated`` never (the
    problem has no terminal state: bootstrap at a truncation). ``info``: ``time`` (float),
    ``separation`` ([d], after the step) and ``cut`` (bool).

    Args:
        flow: ``bk``, ``bk_colored``, ``abc`` or a :class:`FlowConfig`.
        observe_time: append the time to the observation.
        dtype: ``float32`` (default) or ``float64``, of the physics and of the spaces.
        device: where the physics runs (observations are copied to numpy each step).
        compile_flow: step through ``SwimmerEnv.advance`` and the ``torch.compile``-d
            substep loop (off by default: one env steps faster through the flow's scalar
            step, and the first compiled step pays the compile, seconds), its trajectories
            equal to the default's to float rounding, not bit for bit.
        **overrides: flow parameters, the fields of :class:`FlowConfig` (``kappa=0.0``,
            ``action_mode="vector"``, …), validated as the Hydra ``flow`` config is.

    Attributes:
        swimmer: the :class:`SwimmerEnv` underneath (its ``config``, ``flow``, …): its
            generator draws the env's starts and noise; between resets its state is that
            of the start unless ``compile_flow`` steps it.

    Example:
        >>> env = gymnasium.make("pirl/ABC-v0", kappa=0.0)
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(np.array([1.1], dtype=np.float32))
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        flow: str | FlowConfig = "bk_colored",
        *,
        observe_time: bool = False,
        dtype: str | torch.dtype = "float32",
        device: torch.device | str | None = None,
        compile_flow: bool = False,
        **overrides: Any,
    ):
        self._batch = _Batch(type(self).__name__, flow, 1, observe_time, dtype, device, compile_flow, overrides)
        self.swimmer = self._batch.env
        self.observation_space = self._batch.observation_space
        self.action_space = self._batch.action_space
        swimmer = self.swimmer
        self._scalar = not compile_flow and swimmer.flow.scalar_step is not None and swimmer.device.type == "cpu"
        # the buffer of a step's normals, drawn as SwimmerEnv's flow draws them (the same numbers)
        self._noise = torch.empty((swimmer.config.n_substeps, swimmer.flow.normals_per_substep), dtype=swimmer._float)
        self._state: ScalarState | None = None
        self._steps = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset; a ``seed`` reseeds the physics' generator (as ``SwimmerEnv(seed=seed)``)."""
        _check_options(options)
        super().reset(seed=_check_seed(seed))
        obs, info = self._batch.reset(seed)
        if self._scalar:
            self._state = {key: value[..., 0].tolist() for key, value in self.swimmer._state.items()}
            self._steps = 0
        return obs[0], self._info(info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one step Δ under ``action`` (shape ``action_space.shape``, within [-5, 5])."""
        if self._scalar:
            return self._scalar_step(_action_array(action, self.action_space))
        obs, reward, terminated, truncated, info = self._batch.advance(_check_action(action, self.action_space)[None])
        return obs[0], reward, terminated, truncated, self._info(info)

    def _scalar_step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """:meth:`SwimmerEnv.advance` of one env in scalar math: the same checks, the flow's
        scalar step on the same normals, the state rounded to the env's dtype, the same
        observation, reward, flags and time, bit for bit."""
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        values = action.tolist()
        if not all(abs(a) <= ACTION_BOUND for a in values):  # NaN fails the comparison
            raise action_range_error()
        swimmer, dtype = self.swimmer, self.observation_space.dtype
        flow, config = swimmer.flow, swimmer.config
        noise = self._noise.normal_(0.0, flow.noise_std, generator=swimmer.rng).tolist()
        cost = flow.scalar_step(self._state, values, noise)
        arrays = {key: np.asarray(value, dtype) for key, value in self._state.items()}
        self._state = {key: value.tolist() for key, value in arrays.items()}
        self._steps += 1
        separation = arrays["separation"]
        parts = [separation]
        if "relative_velocity" in config.observe:  # the flow's own, from the state as SwimmerEnv holds it
            state = {key: torch.from_numpy(value).unsqueeze(-1) for key, value in arrays.items()}
            parts.append(flow.relative_velocity(state)[0].numpy())
        time = dtype.type(self._steps) * dtype.type(config.delta)  # k Δ in the env's dtype, as SwimmerEnv's
        if self._batch.observe_time:
            parts.append(np.array([time], dtype))
        cut = bool(is_cut(separation, config.max_separation))
        truncated = self._steps >= config.n_steps or cut
        reward = float(dtype.type(-cost))
        info = {"time": float(time), "separation": separation, "cut": cut}
        return np.concatenate(parts), reward, False, truncated, info

    @staticmethod
    def _info(info: dict[str, np.ndarray]) -> dict[str, Any]:
        return {"time": float(info["time"][0]), "separation": info["separation"][0], "cut": bool(info["cut"][0])}


class SwimmerVectorEnv(VectorEnv):
    """``num_envs`` swimmers as one natively batched ``gymnasium.vector.VectorEnv``.

    A :class:`SwimmerEnv` of ``num_envs`` stepped in one call; spaces, rewards and
    flags as :class:`SwimmerGymEnv`, batched (rewards float64 and infos with ``_time``,
    ``_separation`` and ``_cut`` masks, as gymnasium's own vector envs give them).
    Autoreset is gymnasium's next-step mode: the call after a sub-env's episode
    ends resets it (its action is ignored, its reward 0, its flags False). When every
    sub-env ended on the same step (all reach T together when none is cut) that
    call is a plain full reset, so seeded consecutive episodes equal those of
    ``SwimmerEnv(num_envs=n, seed=s)`` reset after each one.

    Args:
        flow, observe_time, dtype, device, compile_flow, **overrides: as :class:`SwimmerGymEnv`.
        num_envs: the batch size n.

    Attributes:
        swimmer: the :class:`SwimmerEnv` of ``num_envs`` underneath.

    Example:
        >>> envs = gymnasium.make_vec("pirl/ABC-v0", num_envs=64)
        >>> obs, info = envs.reset(seed=0)
        >>> obs, rewards, terminated, truncated, info = envs.step(np.full((64, 1), 1.1, dtype=np.float32))
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        flow: str | FlowConfig = "bk_colored",
        *,
        num_envs: int = 1,
        observe_time: bool = False,
        dtype: str | torch.dtype = "float32",
        device: torch.device | str | None = None,
        compile_flow: bool = False,
        **overrides: Any,
    ):
        check_int("num_envs", num_envs, low=1)
        self._batch = _Batch(type(self).__name__, flow, num_envs, observe_time, dtype, device, compile_flow, overrides)
        self.swimmer = self._batch.env
        self.num_envs = num_envs
        self.single_observation_space = self._batch.observation_space
        self.single_action_space = self._batch.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._autoreset = np.zeros(num_envs, dtype=bool)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every sub-env; an int ``seed`` seeds the one generator of the whole batch."""
        _check_options(options)
        if isinstance(seed, (list, tuple, np.ndarray)):
            raise ValueError(
                f"seed must be one int for all {self.num_envs} sub-envs (they share one generator; "
                f"per-env seeds need make_vec(..., vectorization_mode='sync')), got {seed!r}"
            )
        super().reset(seed=_check_seed(seed))
        obs, info = self._batch.reset(seed)
        self._autoreset[:] = False
        return obs, self._info(info)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env under ``actions`` [n, 1] or [n, d]; autoreset those that ended."""
        action = _check_action(actions, self.action_space)
        if self._autoreset.all():
            obs, info = self._batch.reset()
            rewards = np.zeros(self.num_envs)
            terminated, truncated = np.zeros(self.num_envs, dtype=bool), np.zeros(self.num_envs, dtype=bool)
        else:
            obs, rewards, terminated, truncated, info = self._batch.step(action)
            if self._autoreset.any():
                cut = info["cut"]
                obs, info = self._batch.reset(mask=self._autoreset)
                info["cut"] = cut & ~self._autoreset
                rewards[self._autoreset] = 0.0
                terminated[self._autoreset] = False
                truncated[self._autoreset] = False
        self._autoreset = terminated | truncated
        return obs, rewards, terminated, truncated, self._info(info)

    def _info(self, info: dict[str, np.ndarray]) -> dict[str, Any]:
        present = np.ones(self.num_envs, dtype=bool)
        return {**info, "_time": present, "_separation": present.copy(), "_cut": present.copy()}
