"""Monte-Carlo evaluation of a policy: the paper's metric, the discounted return, and
recorded trajectories (separation and step rewards) for figures."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.value.functional import reward2go
from tqdm.auto import tqdm

from pirl.envs.swimmer import SwimmerEnv


@dataclass
class EpisodeReturns:
    """Per-episode results of an evaluation, each of shape [episodes]."""

    paper: torch.Tensor  #: undiscounted sum of the step rewards (the paper's Table II metric)
    discounted: torch.Tensor  #: Σ_k γ^k r_k with γ = e^{−νΔ}
    terminated: torch.Tensor  #: whether the episode ended at max_separation


@dataclass
class Trajectories:
    r"""Recorded episodes: the separation at every step and the step rewards.

    Step k runs from :math:`t_k = kΔ` to :math:`t_{k+1}`. After an early termination
    an episode's later entries belong to the next episode and are masked by
    :attr:`alive` (its rewards count as 0 in the returns).
    """

    separation: torch.Tensor  #: s(t_k), k = 0..K, [episodes, K+1, d] (unmasked)
    reward: torch.Tensor  #: r_k, [episodes, K], float64, 0 where not :attr:`alive`
    alive: torch.Tensor  #: step k belongs to the recorded episode, [episodes, K]
    terminated: torch.Tensor  #: the episode ended at max_separation, [episodes]
    delta: float  #: the env step Δ
    gamma: float  #: the per-step discount γ = e^{−νΔ}

    @property
    def time(self) -> torch.Tensor:
        """t_k = kΔ, k = 0..K, float64."""
        return torch.arange(self.separation.shape[1], dtype=torch.float64) * self.delta

    @property
    def distance(self) -> torch.Tensor:
        """|s(t_k)|, [episodes, K+1]."""
        return self.separation.norm(dim=-1)

    def accumulated(self, discounted: bool = True) -> torch.Tensor:
        r"""The return so far, :math:`G(t_{k+1}) = \sum_{j \le k} γ^j r_j` (or the
        undiscounted sum), [episodes, K]."""
        steps = self.reward.shape[1]
        weights = torch.tensor([self.gamma**k for k in range(steps)], dtype=torch.float64) if discounted else 1.0
        return (self.reward * weights).cumsum(-1)

    def return_to_go(self) -> torch.Tensor:
        r"""The discounted return-to-go from :math:`t_k`,
        :math:`G_k = \sum_{j \ge k} γ^{j−k} r_j`, [episodes, K]: what V(t_k, s_k) predicts
        (TorchRL's ``reward2go`` over each recorded episode)."""
        done = torch.zeros_like(self.alive)
        done[:, -1] = True
        return reward2go(self.reward.unsqueeze(-1), done.unsqueeze(-1), self.gamma, time_dim=-2)[..., 0]


def _batches(
    env: EnvBase, policy: TensorDictModuleBase, episodes: int, deterministic: bool, progress: bool, separation: bool
) -> Iterator[Trajectories]:
    """The first episode of each env, ``env.num_envs`` at a time, as :class:`Trajectories`
    (with an empty separation unless ``separation``)."""
    n, config = env.batch_size[0], env.config
    d = config.dim
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    bar = tqdm(total=episodes, desc="episodes", unit="ep", disable=not progress)
    with set_exploration_type(exploration):
        for _ in range(math.ceil(episodes / n)):
            td = env.reset()
            alive = torch.ones(n, dtype=torch.bool, device=env.device)
            ended = torch.zeros(n, dtype=torch.bool, device=env.device)
            rewards, alives = [], []
            positions = [td["observation"][:, :d]] if separation else []
            for _ in range(config.n_steps):
                td, td_next = env.step_and_maybe_reset(policy(td))
                reward = td["next", "reward"].squeeze(-1).double()
                rewards.append(torch.where(alive, reward, 0.0))
                alives.append(alive)
                if separation:
                    positions.append(td["next", "observation"][:, :d])
                ended = ended | (alive & td["next", "terminated"].squeeze(-1))
                alive = alive & ~td["next", "done"].squeeze(-1)
                td = td_next
            yield Trajectories(
                torch.stack(positions, 1).cpu() if separation else torch.empty(n, 0, d),
                torch.stack(rewards, 1).cpu(),
                torch.stack(alives, 1).cpu(),
                ended.cpu(),
                config.delta,
                config.gamma,
            )
            bar.update(min(n, episodes - bar.n))
    bar.close()


@torch.no_grad()
def episode_returns(
    env: SwimmerEnv,
    policy: TensorDictModuleBase,
    episodes: int,
    *,
    deterministic: bool = True,
    progress: bool = True,
) -> EpisodeReturns:
    """Run ``episodes`` episodes, ``env.num_envs`` at a time, and return their returns.

    Each environment contributes its first episode of every batch; an episode that
    terminates early keeps the rewards it collected until then.
    """
    paper, discounted, terminated = [], [], []
    for batch in _batches(env, policy, episodes, deterministic, progress, separation=False):
        paper.append(batch.accumulated(discounted=False)[:, -1])
        discounted.append(batch.accumulated()[:, -1])
        terminated.append(batch.terminated)
    return EpisodeReturns(
        torch.cat(paper)[:episodes], torch.cat(discounted)[:episodes], torch.cat(terminated)[:episodes]
    )


@torch.no_grad()
def member_returns(
    env: EnvBase,
    policy: TensorDictModuleBase,
    episodes: int,
    members: int,
    *,
    deterministic: bool = True,
    progress: bool = True,
) -> list[EpisodeReturns]:
    """:func:`episode_returns` of each of ``members`` blocks of envs (a population's env:
    block i member i's), ``episodes`` each: block i's episodes are those an env of the
    block's size alone would run, batch after batch."""
    size = env.batch_size[0] // members
    batches = math.ceil(episodes / size)
    parts: list[list[tuple[torch.Tensor, ...]]] = [[] for _ in range(members)]
    for batch in _batches(env, policy, batches * env.batch_size[0], deterministic, progress, separation=False):
        columns = (batch.accumulated(discounted=False)[:, -1], batch.accumulated()[:, -1], batch.terminated)
        for i in range(members):
            parts[i].append(tuple(column[i * size : (i + 1) * size] for column in columns))
    return [EpisodeReturns(*(torch.cat([p[k] for p in member])[:episodes] for k in range(3))) for member in parts]


@torch.no_grad()
def record_trajectories(
    env: EnvBase,
    policy: TensorDictModuleBase,
    episodes: int,
    *,
    deterministic: bool = True,
    progress: bool = False,
) -> Trajectories:
    """Run ``episodes`` episodes as :func:`episode_returns` does (the same random
    draws, so the same returns) and record their separations and step rewards.

    ``env`` is a :class:`SwimmerEnv` or a ``TransformedEnv`` over one.
    """
    batches = list(_batches(env, policy, episodes, deterministic, progress, separation=True))
    first = batches[0]
    return Trajectories(
        *(torch.cat([getattr(b, key) for b in batches])[:episodes] for key in ("separation", "reward", "alive")),
        torch.cat([b.terminated for b in batches])[:episodes],
        first.delta,
        first.gamma,
    )
