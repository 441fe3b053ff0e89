"""A swarm of swimmers after one target in one flow, in TorchRL's multi-agent layout."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded

from pirl.envs.swimmer import SwimmerEnv, is_cut
from pirl.physics.config import ACTION_BOUND, FlowConfig
from pirl.physics.flows import Flow
from pirl.physics.swarm import SwarmConfig, SwarmFlow

#: The group key of the swimmers' entries.
GROUP = "agents"
_AGENT_FLAGS = ("done", "terminated", "truncated")


def neighbour_positions(separation: torch.Tensor, k: int) -> torch.Tensor:
    """Each swimmer's k nearest swimmers' positions relative to its own, x_j − x_i = s_i − s_j,
    nearest first: [..., M, k·d] from the separations [..., M, d]."""
    relative = separation.unsqueeze(-2) - separation.unsqueeze(-3)  # [..., i, j, d] = s_i − s_j
    distance = relative.square().sum(-1)
    distance.diagonal(dim1=-2, dim2=-1).fill_(float("inf"))  # never its own neighbour
    nearest = distance.topk(k, dim=-1, largest=False).indices
    index = nearest.unsqueeze(-1).expand(*nearest.shape, separation.shape[-1])
    return relative.gather(-2, index).flatten(-2)


class SwarmEnv(SwimmerEnv):
    """M active swimmers after one passive target in one realisation of the flow,
    ``num_envs`` swarms at a time (:mod:`pirl.physics.swarm` for the dynamics and the cost).

    TorchRL's multi-agent layout (VMAS's, BenchMARL's): the swimmers' entries sit under the
    group ``"agents"`` with batch shape [N, M]: ``("agents", "observation")`` [N, M, ·]
    (s_i, then its pair's relative flow velocity if ``observe`` has it, then s̄ with
    ``observe_mean``, then the ``neighbours`` nearest swimmers' relative positions
    s_i − s_j), ``("agents", "action")`` (two gains (φ_∥, φ_⊥) in ``gain`` mode, the force
    a_i = φ_∥ s̄ + φ_⊥ (s_i − s̄); a force in R^d in ``vector`` mode), ``("agents", "reward")``
    [N, M, 1] and the group's ``done``, ``terminated``, ``truncated`` (the root's, expanded).
    The root holds what the swarm shares: ``time`` [N, 1] and the done entries, [N, 1]
    each: ``truncated`` at the horizon and when any swimmer's |s_i| exceeds
    ``max_separation`` (``cut`` then too), ``terminated`` never. The swarm's episode is one:
    every swimmer resets together, through the root's ``_reset``.

    Everything else is :class:`SwimmerEnv`'s: seeding (one seed, or a list of blocks each
    drawing as its own run), ``desynchronize``, ``state_dict``, ``to``, partial resets.

    Args:
        flow: a flow name, a :class:`FlowConfig` or a built pair flow.
        swimmers, cohesion, target_noise, observe_mean, neighbours: the
            :class:`~pirl.physics.swarm.SwarmConfig` fields (or ``swarm=`` one).
        num_envs, device, dtype, seed, compile_flow, **overrides: as :class:`SwimmerEnv`.

    Example:
        >>> env = SwarmEnv("bk", swimmers=8, cohesion=0.1, num_envs=1024, seed=0)
        >>> rollout = env.rollout(200)  # ("agents", "reward") of shape [1024, 200, 8, 1]
    """

    group = GROUP

    def __init__(
        self,
        flow: str | FlowConfig | Flow = "bk",
        *,
        swarm: SwarmConfig | None = None,
        swimmers: int | None = None,
        cohesion: float | None = None,
        target_noise: float | None = None,
        observe_mean: bool | None = None,
        neighbours: int | None = None,
        num_envs: int = 1,
        device: torch.device | str | None = None,
        dtype: str | torch.dtype = torch.float32,
        seed: int | Sequence[int] | None = None,
        compile_flow: bool = False,
        **overrides,
    ):
        given = {
            "swimmers": swimmers,
            "cohesion": cohesion,
            "target_noise": target_noise,
            "observe_mean": observe_mean,
            "neighbours": neighbours,
        }
        given = {key: value for key, value in given.items() if value is not None}
        if swarm is not None and given:
            raise ValueError(f"give the swarm as swarm= or as its fields, not both (got swarm= and {sorted(given)})")
        self.swarm = (swarm if swarm is not None else SwarmConfig(**given)).validate()
        self.swimmers = self.swarm.swimmers
        super().__init__(
            flow, num_envs=num_envs, device=device, dtype=dtype, seed=seed, compile_flow=compile_flow, **overrides
        )

    def _stepper(self, pair: Flow) -> Flow:
        return SwarmFlow(pair, self.swarm)

    def _make_specs(self) -> None:
        n, m, cfg, dtype, device = self.num_envs, self.swimmers, self.config, self._float, self.device
        agents = (n, m)
        self.observation_spec = Composite(
            time=Bounded(0.0, cfg.horizon, (n, 1), dtype=dtype, device=device),
            **{
                GROUP: Composite(
                    observation=Unbounded((*agents, self.swarm.observation_dim(cfg)), dtype=dtype, device=device),
                    shape=agents,
                )
            },
            shape=(n,),
        )
        action = Bounded(-ACTION_BOUND, ACTION_BOUND, (*agents, self.flow.action_dim), dtype=dtype, device=device)
        self.action_spec = Composite({GROUP: Composite(action=action, shape=agents)}, shape=(n,))
        reward = Unbounded((*agents, 1), dtype=dtype, device=device)
        self.reward_spec = Composite({GROUP: Composite(reward=reward, shape=agents)}, shape=(n,))
        flag = Categorical(2, (n, 1), dtype=torch.bool, device=device)
        agent_flag = Categorical(2, (*agents, 1), dtype=torch.bool, device=device)
        self.done_spec = Composite(
            done=flag,
            terminated=flag.clone(),
            truncated=flag.clone(),
            cut=flag.clone(),
            **{GROUP: Composite({key: agent_flag.clone() for key in _AGENT_FLAGS}, shape=agents)},
            shape=(n,),
        )

    def _cut(self) -> torch.Tensor:
        """A swarm is cut when any of its swimmers is past ``max_separation``, [N, 1]."""
        return is_cut(self.flow.separation(self._state), self.config.max_separation).any(-1, keepdim=True)

    def _observation(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The swimmers' ``observation`` [N, M, ·] and the ``time`` [N, 1]."""
        state, flow = self._state, self.flow
        separation = flow.separation(state)  # [N, M, d]
        parts = {"separation": separation, "relative_velocity": None}
        if "relative_velocity" in self.config.observe:
            parts["relative_velocity"] = flow.relative_velocity(state)
        columns = [parts[name] for name in self.config.observe]
        if self.swarm.observe_mean:
            columns.append(separation.mean(-2, keepdim=True).expand_as(separation))
        if self.swarm.neighbours:
            columns.append(neighbour_positions(separation, self.swarm.neighbours))
        time = self._steps.unsqueeze(-1).to(self._float) * self.config.delta
        return torch.cat(columns, -1), time

    def _group(self, observation: torch.Tensor, **entries: torch.Tensor) -> TensorDict:
        return TensorDict(
            {"observation": observation, **entries},
            batch_size=(self.num_envs, self.swimmers),
            device=self.device,
        )

    def _agent_flags(self, flags: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The group's done entries: the root's [N, 1] over the swimmers, [N, M, 1]."""
        return {key: flags[key].unsqueeze(1).expand(self.num_envs, self.swimmers, 1) for key in _AGENT_FLAGS}

    def _observe(self) -> TensorDict:
        observation, time = self._observation()
        return TensorDict(
            {"time": time, GROUP: self._group(observation)}, batch_size=self.batch_size, device=self.device
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        out = super()._reset(tensordict, **kwargs)
        out.get(GROUP).update(self._agent_flags(out))
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        step = self.advance(tensordict.get((GROUP, "action")))
        flags = {
            "done": step.terminated | step.truncated,
            "terminated": step.terminated,
            "truncated": step.truncated,
            "cut": step.cut,
        }
        group = self._group(step.observation, reward=step.reward, **self._agent_flags(flags))
        return TensorDict({"time": step.time, GROUP: group, **flags}, batch_size=self.batch_size, device=self.device)
