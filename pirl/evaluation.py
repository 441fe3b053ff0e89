"""Monte-Carlo evaluation of a policy: the paper's metric and the discounted return."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from pirl.envs.swimmer import SwimmerEnv


@dataclass
class EpisodeReturns:
    """Per-episode results of an evaluation, each of shape [episodes]."""

    paper: torch.Tensor  #: undiscounted sum of the step rewards (the paper's Table II metric)
    discounted: torch.Tensor  #: Σ_k γ^k r_k with γ = e^{−νΔ}
    terminated: torch.Tensor  #: whether the episode ended at max_separation


def summary(x: torch.Tensor) -> dict[str, float]:
    """Mean, standard error of the mean and median of a sample."""
    x = x.double()
    sem = x.std(unbiased=True).item() / math.sqrt(x.numel()) if x.numel() > 1 else float("nan")
    return {"mean": x.mean().item(), "sem": sem, "median": x.median().item()}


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
    n, gamma, n_steps = env.num_envs, env.config.gamma, env.config.n_steps
    batches = math.ceil(episodes / n)
    paper, discounted, terminated = [], [], []
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    bar = tqdm(total=episodes, desc="episodes", unit="ep", disable=not progress)
    with set_exploration_type(exploration):
        for _ in range(batches):
            td = env.reset()
            alive = torch.ones(n, dtype=torch.bool, device=env.device)
            ended = torch.zeros(n, dtype=torch.bool, device=env.device)
            total = torch.zeros(n, dtype=torch.float64, device=env.device)
            total_discounted = torch.zeros_like(total)
            for k in range(n_steps):
                td, td_next = env.step_and_maybe_reset(policy(td))
                reward = td["next", "reward"].squeeze(-1).double()
                total = total + torch.where(alive, reward, 0.0)
                total_discounted = total_discounted + torch.where(alive, gamma**k * reward, 0.0)
                ended = ended | (alive & td["next", "terminated"].squeeze(-1))
                alive = alive & ~td["next", "done"].squeeze(-1)
                td = td_next
            paper.append(total)
            discounted.append(total_discounted)
            terminated.append(ended)
            bar.update(min(n, episodes - bar.n))
    bar.close()
    return EpisodeReturns(
        torch.cat(paper)[:episodes].cpu(),
        torch.cat(discounted)[:episodes].cpu(),
        torch.cat(terminated)[:episodes].cpu(),
    )
