r"""Monte-Carlo evaluation of a policy: the paper's metric, the discounted return, and
recorded trajectories (separation and step rewards) for figures.

An episode whose |s| exceeds ``flow.max_separation`` is cut there (truncated: the
paper's problem has no such end). Its paper return counts the rewards until the cut;
:func:`completed_returns` adds the physicist's estimate of the cost it would still have
paid, a second figure beside the paper's metric.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.value.functional import reward2go
from tqdm.auto import tqdm

from pirl.envs.swimmer import SwimmerEnv
from pirl.modules.physicist import PhysicistValue
from pirl.physics.config import FlowConfig


@dataclass
class EpisodeReturns:
    """Per-episode results of an evaluation, each of shape [episodes]."""

    paper: torch.Tensor  #: undiscounted sum of the step rewards (the paper's Table II metric)
    discounted: torch.Tensor  #: Σ_k γ^k r_k with γ = e^{−νΔ}
    cut: torch.Tensor  #: whether the episode was cut at max_separation
    cut_observation: torch.Tensor  #: the observation of the cut state, [episodes, width] (0 if not cut)
    cut_time: torch.Tensor  #: the time of the cut, [episodes, 1] (0 if not cut)

    def rows(self, rows: slice) -> EpisodeReturns:
        """The episodes ``rows`` of each field."""
        return EpisodeReturns(*(getattr(self, f.name)[rows] for f in fields(self)))

    @staticmethod
    def cat(parts: Sequence[EpisodeReturns], episodes: int) -> EpisodeReturns:
        """The first ``episodes`` episodes of ``parts``, concatenated."""
        return EpisodeReturns(
            *(torch.cat([getattr(p, f.name) for p in parts])[:episodes] for f in fields(EpisodeReturns))
        )


@dataclass
class Trajectories:
    r"""Recorded episodes: the separation at every step and the step rewards.

    Step k runs from :math:`t_k = kΔ` to :math:`t_{k+1}`. After a cut at
    ``max_separation`` an episode's later entries belong to the next episode and are
    masked by :attr:`alive` (its rewards count as 0 in the returns).
    """

    separation: torch.Tensor  #: s(t_k), k = 0..K, [episodes, K+1, d] (unmasked)
    reward: torch.Tensor  #: r_k, [episodes, K], float64, 0 where not :attr:`alive`
    alive: torch.Tensor  #: step k belongs to the recorded episode, [episodes, K]
    cut: torch.Tensor  #: the episode was cut at max_separation, [episodes]
    cut_observation: torch.Tensor  #: the observation of the cut state, [episodes, width] (0 if not cut)
    cut_time: torch.Tensor  #: the time of the cut, [episodes, 1] (0 if not cut)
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

    def returns(self) -> EpisodeReturns:
        """The episodes' :class:`EpisodeReturns`."""
        paper, discounted = self.accumulated(discounted=False)[:, -1], self.accumulated()[:, -1]
        return EpisodeReturns(paper, discounted, self.cut, self.cut_observation, self.cut_time)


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
            cut_observation, cut_time = torch.zeros_like(td["observation"]), torch.zeros_like(td["time"])
            rewards, alives = [], []
            positions = [td["observation"][:, :d]] if separation else []
            for _ in range(config.n_steps):
                td, td_next = env.step_and_maybe_reset(policy(td))
                reward = td["next", "reward"].squeeze(-1).double()
                rewards.append(torch.where(alive, reward, 0.0))
                alives.append(alive)
                if separation:
                    positions.append(td["next", "observation"][:, :d])
                cut = alive & td["next", "cut"].squeeze(-1)
                ended = ended | cut
                cut_observation = torch.where(cut.unsqueeze(-1), td["next", "observation"], cut_observation)
                cut_time = torch.where(cut.unsqueeze(-1), td["next", "time"], cut_time)
                alive = alive & ~td["next", "done"].squeeze(-1)
                td = td_next
            yield Trajectories(
                torch.stack(positions, 1).cpu() if separation else torch.empty(n, 0, d),
                torch.stack(rewards, 1).cpu(),
                torch.stack(alives, 1).cpu(),
                ended.cpu(),
                cut_observation.cpu(),
                cut_time.cpu(),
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

    Each environment contributes its first episode of every batch; an episode cut at
    ``max_separation`` keeps the rewards it collected until then.
    """
    batches = _batches(env, policy, episodes, deterministic, progress, separation=False)
    return EpisodeReturns.cat([batch.returns() for batch in batches], episodes)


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
    parts: list[list[EpisodeReturns]] = [[] for _ in range(members)]
    for batch in _batches(env, policy, batches * env.batch_size[0], deterministic, progress, separation=False):
        returns = batch.returns()
        for i in range(members):
            parts[i].append(returns.rows(slice(i * size, (i + 1) * size)))
    return [EpisodeReturns.cat(member, episodes) for member in parts]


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
    recorded = ("separation", "reward", "alive", "cut", "cut_observation", "cut_time")
    return Trajectories(
        *(torch.cat([getattr(b, key) for b in batches])[:episodes] for key in recorded), first.delta, first.gamma
    )


def completed_returns(
    returns: EpisodeReturns, flow: FlowConfig, phi: float | Sequence[float] | None = None
) -> torch.Tensor:
    r"""Each episode's paper return, a cut one's completed with the physicist's estimate
    of what the rest of the episode would have cost:

    .. math::  G^{\rm completed} = \sum_{k < k_{\rm cut}} r_k + V_φ(t_{\rm cut}, s_{\rm cut}),
               \qquad V_φ = −\bigl(B(τ)|s|^2 + C(τ)\bigr),

    :class:`~pirl.modules.PhysicistValue` undiscounted (ν = 0: the paper's return is
    a plain sum) at the gain ``phi`` (the run's; φ* of the flow for ``None``; a list of
    L gains: episode e acted at ``phi[e mod L]``, as the pooled ``ap_paper`` evaluation
    runs them) and the flow's D̃ = D(d+2)(d−1) (:func:`pirl.physics.theory.dtilde`: one
    constant of the flow, so that every method's episodes are completed alike, whatever
    its critic learned). −V_φ is the expected cost to T of prescribed control at φ from
    the cut state, exact on white BK and a model estimate elsewhere, as is what a policy
    other than prescribed control would have paid: a figure beside the paper's, not a
    measurement. Episodes not cut keep their return.

    Raises ``ValueError`` (the physicist's) where no physicist values a cut episode's
    gain: φ < 0, V_φ overflowing float64 over the horizon, or no separation observed.
    """
    cut = returns.cut
    if not cut.any():
        return returns.paper
    if isinstance(phi, Sequence):
        gains = torch.tensor(list(phi), dtype=torch.float64)
        phi = gains[torch.arange(cut.numel()) % len(gains)][cut]
    physicist = PhysicistValue.from_config(flow, phi, nu=0.0, dtype=torch.float64)
    value = physicist.module(returns.cut_observation[cut].double(), returns.cut_time[cut].double())
    return returns.paper.index_put((cut,), returns.paper[cut] + value.squeeze(-1))
