"""A PettingZoo ``ParallelEnv`` over one swarm of :class:`~pirl.envs.swarm.SwarmEnv`.

:class:`SwarmParallelEnv` drives a ``SwarmEnv`` with ``num_envs=1`` (the one physics of
:mod:`pirl.physics.swarm`) and only translates at the boundary: a dict of numpy actions
in, dicts of numpy observations, float rewards and bool flags out, one entry per agent
``swimmer_0`` … ``swimmer_{M-1}``. Its episodes are those of ``SwarmEnv(num_envs=1, seed=s)``
under the same actions.

Episodes end together: the swarm is truncated at the horizon T, or when any |s_i| passes
``max_separation`` (the cut, ``infos[agent]["cut"]``), and terminated never, so every
agent leaves :attr:`SwarmParallelEnv.agents` on the same step, as the API requires.

:func:`parallel_env` is the factory PettingZoo's own environments offer.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv
from torchrl.data import Bounded, TensorSpec

from pirl.envs.gym import _check_seed
from pirl.envs.swarm import SwarmEnv
from pirl.physics.config import FlowConfig

# what the API's calls return, one entry per agent
Observations = dict[str, np.ndarray]
Rewards = dict[str, float]
Flags = dict[str, bool]
Infos = dict[str, dict[str, Any]]


def _box(spec: TensorSpec, agent: int) -> spaces.Box:
    """Agent ``agent``'s Box of a group spec [1, M, k]: its bounds if ``Bounded``, else ±inf."""
    dtype = torch.empty((), dtype=spec.dtype).numpy().dtype
    if isinstance(spec, Bounded):
        low, high = (bound[0, agent].numpy(force=True).astype(dtype) for bound in (spec.space.low, spec.space.high))
        return spaces.Box(low, high, dtype=dtype)
    return spaces.Box(-np.inf, np.inf, spec.shape[-1:], dtype=dtype)


class SwarmParallelEnv(ParallelEnv[str, np.ndarray, np.ndarray]):
    """M swimmers after one target in one flow, as a PettingZoo ``ParallelEnv``.

    Agents ``swimmer_i``, i = 0 … M − 1, each the swimmer i of the swarm. Spaces, from the
    ``SwarmEnv``'s specs: observation ``Box(-inf, inf, (obs_dim,))`` (s_i, then the pair's
    relative velocity if ``observe`` asks, then s̄ if ``observe_mean``, then the k nearest
    swimmers' x_j − x_i); action ``Box(-5, 5, (2,))`` for the gains (φ_∥, φ_⊥), the force
    a_i = φ_∥ s̄ + φ_⊥ (s_i − s̄), or ``Box(-5, 5, (d,))`` for a force with
    ``action_mode="vector"``. ``rewards[agent]`` = −(the swimmer's cost of the step),
    Σ_j w_j (|a_ij|² + β|s_ij|² + λ|s_ij − s̄_j|²). ``truncations`` at the horizon and at the
    cut, ``terminations`` never; ``infos[agent]``: ``time`` (k Δ, float) and ``cut`` (bool).

    Args:
        flow: ``bk``, ``bk_colored``, ``abc``, ``taylor_green`` or a :class:`FlowConfig`.
        **kwargs: :class:`SwarmEnv`'s keywords but ``num_envs`` and ``seed``: the swarm
            (``swarm=`` a :class:`~pirl.physics.swarm.SwarmConfig`, or its fields ``swimmers``,
            ``cohesion``, ``target_noise``, ``observe_mean``, ``neighbours``), ``dtype``
            (``float32`` by default, of the physics and of the spaces), ``device`` (where the
            physics runs; observations are copied to numpy each step) and the flow's
            parameters (``kappa=0.0``, ``action_mode="vector"``, …).

    Attributes:
        swarm_env: the :class:`SwarmEnv` underneath; its generator draws the starts and noise.

    Example:
        >>> env = parallel_env("abc", swimmers=4, cohesion=0.1)
        >>> obs, infos = env.reset(seed=0)
        >>> while env.agents:
        ...     actions = {agent: np.array([1.0, 2.0], np.float32) for agent in env.agents}
        ...     obs, rewards, terminations, truncations, infos = env.step(actions)
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "pirl_swarm_v0", "render_modes": [], "is_parallelizable": True}
    render_mode = None

    def __init__(self, flow: str | FlowConfig = "bk", **kwargs: Any):
        for name, instead in (("num_envs", "it is one swarm"), ("seed", "seed it with reset(seed=...)")):
            if name in kwargs:
                raise ValueError(f"{name}: {type(self).__name__} takes no {name} ({instead})")
        self.swarm_env = env = SwarmEnv(flow, num_envs=1, **kwargs)
        self.possible_agents = [f"swimmer_{i}" for i in range(env.swimmers)]
        self.agents: list[str] = []
        observation = env.observation_spec[env.group, "observation"]
        action = env.full_action_spec[env.action_key]
        self.observation_spaces = {a: _box(observation, i) for i, a in enumerate(self.possible_agents)}
        self.action_spaces = {a: _box(action, i) for i, a in enumerate(self.possible_agents)}
        self._action_shape = tuple(action.shape)

    def observation_space(self, agent: str) -> spaces.Box:
        """The agent's observation Box (the same object at every call)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """The agent's action Box (the same object at every call)."""
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Observations, Infos]:
        """Start an episode; a ``seed`` reseeds the physics' generator (as ``SwarmEnv(seed=seed)``).
        ``options`` is taken for the API and unused: the swarm has no per-episode options."""
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options must be a dict or None, got {options!r}")
        if seed is not None:
            self.swarm_env.set_seed(_check_seed(seed))
        td = self.swarm_env.reset()
        self.agents = self.possible_agents[:]
        return self._outputs(td[self.swarm_env.group, "observation"], td["time"], td["cut"])

    def step(self, actions: dict[str, np.ndarray]) -> tuple[Observations, Rewards, Flags, Flags, Infos]:
        """Advance one step Δ under ``actions``, one per live agent (shape its ``action_space``'s,
        within [-5, 5]); at the episode's end every agent leaves ``agents``."""
        if not self.agents:
            raise gymnasium.error.ResetNeeded("call reset() before step() (the episode has ended)")
        # advance, not TorchRL's step: its per-step tensordicts and checks cost one swarm more than its physics
        step = self.swarm_env.advance(self._stack(actions))
        obs, infos = self._outputs(step.observation, step.time, step.cut)
        reward = step.reward.numpy(force=True).reshape(-1).tolist()
        terminated, truncated = bool(step.terminated), bool(step.truncated)
        agents = self.agents
        rewards = dict(zip(agents, reward, strict=True))
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        if terminated or truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _stack(self, actions: dict[str, np.ndarray]) -> torch.Tensor:
        """The agents' actions as one tensor [1, M, a] in the agents' order, after checking that
        there is one per live agent and that each has its space's shape (the range is the env's)."""
        if not isinstance(actions, dict) or actions.keys() != set(self.agents):
            given = sorted(actions) if isinstance(actions, dict) else f"a {type(actions).__name__}"
            raise ValueError(f"actions must be a dict with one action per agent of {self.agents}, got {given}")
        dtype = self.action_spaces[self.agents[0]].dtype
        stacked = []
        for agent in self.agents:
            array = np.asarray(actions[agent], dtype=dtype)
            if array.shape != self._action_shape[-1:]:
                raise ValueError(f"actions[{agent!r}] must have shape {self._action_shape[-1:]}, got {array.shape}")
            stacked.append(array)
        return torch.from_numpy(np.stack(stacked)).reshape(self._action_shape).to(self.swarm_env.device)

    def _outputs(self, observation: torch.Tensor, time: torch.Tensor, cut: torch.Tensor) -> tuple[Observations, Infos]:
        rows = observation[0].numpy(force=True)
        info = {"time": float(time), "cut": bool(cut)}
        obs = {agent: rows[i] for i, agent in enumerate(self.possible_agents)}
        return obs, {agent: dict(info) for agent in self.possible_agents}


def parallel_env(flow: str | FlowConfig = "bk", **kwargs: Any) -> SwarmParallelEnv:
    """A :class:`SwarmParallelEnv` (the factory PettingZoo's environments offer); the
    keyword arguments are its constructor's."""
    return SwarmParallelEnv(flow, **kwargs)
