r"""The swarm's agents (the Hydra ``marl`` group of ``python -m pirl.swarm``) and their evaluation.

``marl=pc`` is prescribed control at two gains, :math:`a_i = φ_∥ s̄ + φ_⊥ (s_i − s̄)`, by
default the stationary optimum's, :math:`φ^*(β)` and :math:`φ^*(β + λ)` of the flow's
:math:`\tilde D = D(d+2)(d−1)`; ``marl=optimal`` the team optimum of white BK,
:math:`φ_∥(t) = P(t; β)`, :math:`φ_⊥(t) = P(t; β + λ)` (Riccati); ``marl=ppo`` learns
(:mod:`pirl.agents.swarm_ppo`). Each is a config dataclass and a :class:`SwarmAgent`
registered in :data:`MARL_AGENTS`.

``eval.json`` has the layout of :mod:`pirl.agents.evaluation` where it applies, each
return per swimmer (the mean over the M swimmers of the swimmer's return, then
:func:`pirl.stats.summary` over the episodes): ``return_paper`` (the paper's undiscounted
sum of the step rewards), ``return_discounted`` (Σ γ^k r_k, γ = e^{−νΔ}),
``return_paper_completed`` (null: no physicist completes a swarm's cut episode),
``episodes``, ``cut_episodes`` (a swarm's episode is cut when any |s_i| passes
``flow.max_separation``; its returns count until the cut), ``flow``, ``agent`` (the
``marl`` option), ``baseline`` (ppo's value, else null), ``phi`` (the gains (φ_∥, φ_⊥),
null for the optimum), ``seed``, ``swimmers``, ``cohesion``; on a flow whose optimum is
known (white BK), ``regret``: :math:`(J^* − J)/|J^*|` of the discounted return J, with
the optimum's :math:`J^*` measured by Monte Carlo on the same evaluation episodes (the
same initial separations and noise: a paired difference, its standard error from the
per-episode differences), and ``optimum``, the optimum's own figures.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from pirl.agents.base import Trained
from pirl.agents.evaluation import EVAL_SEED_OFFSET
from pirl.curve import LearningCurve, plot_learning_curve
from pirl.envs.swarm import SwarmEnv
from pirl.io import write_json
from pirl.modules.swarm import SwarmOptimal, SwarmPrescribed
from pirl.physics.config import FlowConfig, check_action_gain
from pirl.physics.flows import FLOWS
from pirl.physics.flows.registry import check_known_optimum
from pirl.physics.swarm import SwarmConfig
from pirl.physics.swarm_theory import flow_stationary_gains
from pirl.stats import mean_se, summary
from pirl.validation import check_option


@dataclass
class MarlConfig:
    """Common to every swarm agent."""

    name: str = ""

    def validate(self, prefix: str = "marl") -> MarlConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        check_option(prefix, self)
        return self


def check_gains(name: str, gains: list[float] | None) -> list[float] | None:
    """``gains`` as two gains (φ_∥, φ_⊥) within the action bounds, or None."""
    if gains is None:
        return None
    if len(gains) != 2:
        raise ValueError(f"{name} must be two gains [phi_par, phi_perp], got {list(gains)!r}")
    return [check_action_gain(f"{name}[{i}]", g) for i, g in enumerate(gains)]


def default_gains(flow: FlowConfig, swarm: SwarmConfig, gains: list[float] | None, name: str) -> list[float]:
    """``gains``, or (None) the stationary optimum's (φ*(β), φ*(β + λ)) of the flow's D̃,
    checked within the action bounds (``name``: the key that gave them)."""
    if gains is not None:
        return [float(g) for g in gains]
    optimum = flow_stationary_gains(flow, swarm.cohesion)
    return check_gains(f"{name} (null: the stationary optimal gains)", list(optimum))


class SwarmAgent:
    """One swarm run's agent, from the composed config, the flow and the swarm."""

    config_class: ClassVar[type[MarlConfig]]
    #: whether it trains an actor
    learns: ClassVar[bool] = False

    def __init__(self, cfg: DictConfig, flow: FlowConfig, swarm: SwarmConfig):
        self.cfg, self.flow, self.swarm = cfg, flow, swarm

    @classmethod
    def option(cls) -> str:
        """The agent's name (its config's and its YAML's)."""
        return cls.config_class.__dataclass_fields__["name"].default

    def check(self) -> None:
        """The rules that join the agent to the flow and the swarm; none by default."""

    @property
    def gains(self) -> list[float] | None:
        """The gains (φ_∥, φ_⊥) ``eval.json`` reports as ``phi`` (None: none)."""
        return None

    @property
    def baseline(self) -> str | None:
        """The value a learner's advantage uses (``eval.json``'s ``baseline``)."""
        return None

    def policy(self, env: SwarmEnv, trained: TensorDictModuleBase | None = None) -> TensorDictModuleBase:
        """The evaluated policy on ``env``: a fixed control, or the ``trained`` actor."""
        raise NotImplementedError

    @classmethod
    def population_policy(cls, agents: Sequence[SwarmAgent], env: SwarmEnv, rows: int) -> TensorDictModuleBase:
        """The fixed control of a population's ``agents`` on ``env`` (member-major, ``rows``
        swarms each): the first's, which holds nothing of its member's (the optimum)."""
        return agents[0].policy(env)

    def train(self, out_dir: Path, progress: bool = True) -> Trained:
        """Train into ``out_dir``; learning agents only."""
        raise NotImplementedError(f"marl={self.option()} learns nothing")


#: Every swarm agent by name, and its config dataclass (the ``marl`` group's schemas).
MARL_AGENTS: dict[str, type[SwarmAgent]] = {}
MARL_CONFIGS: dict[str, type[MarlConfig]] = {}


def register_marl(agent: type[SwarmAgent]) -> type[SwarmAgent]:
    """Register ``agent`` under its config's name; a class decorator."""
    MARL_AGENTS[agent.option()] = agent
    MARL_CONFIGS[agent.option()] = agent.config_class
    return agent


@dataclass
class SwarmPCConfig(MarlConfig):
    """Prescribed control at two gains, a_i = φ_∥ s̄ + φ_⊥ (s_i − s̄)."""

    name: str = "pc"
    #: the gains [φ_∥, φ_⊥]; null: the stationary optimum's, φ*(β) and φ*(β + λ)
    gains: list[float] | None = None

    def validate(self, prefix: str = "marl") -> SwarmPCConfig:
        check_gains(f"{prefix}.gains", self.gains)
        return super().validate(prefix)


@register_marl
class SwarmPC(SwarmAgent):
    """The constant gains ``marl.gains`` (null: the stationary optimum's)."""

    config_class = SwarmPCConfig

    @property
    def gains(self) -> list[float]:
        return default_gains(self.flow, self.swarm, self.cfg.marl.gains, "marl.gains")

    def check(self) -> None:
        default_gains(self.flow, self.swarm, self.cfg.marl.gains, "marl.gains")

    def policy(self, env, trained=None):
        return SwarmPrescribed.from_env(env, self.gains)

    @classmethod
    def population_policy(cls, agents, env, rows):
        return SwarmPrescribed.stack([agent.policy(env) for agent in agents], rows)


@dataclass
class SwarmOptimalConfig(MarlConfig):
    """The team optimum of white BK: φ_∥(t) = P(t; β), φ_⊥(t) = P(t; β + λ)."""

    name: str = "optimal"


@register_marl
class SwarmOptimalControl(SwarmAgent):
    """The Riccati gains of white BK (a flow whose optimum is known)."""

    config_class = SwarmOptimalConfig

    def check(self) -> None:
        check_known_optimum(self.flow, who="marl=optimal")

    def policy(self, env, trained=None):
        return SwarmOptimal.from_env(env)


def evaluation_env(
    cfg: DictConfig, flow: FlowConfig, swarm: SwarmConfig, seeds: Sequence[int] | None = None
) -> SwarmEnv:
    """``min(eval.episodes, eval.num_envs)`` swarms seeded with ``seed + EVAL_SEED_OFFSET``
    (never the training noise), or as many for each of a population's members, block i
    seeded with ``seeds[i] + EVAL_SEED_OFFSET``; a new one replays the same episodes."""
    seeds = [int(cfg.seed)] if seeds is None else [int(s) for s in seeds]
    offset = [s + EVAL_SEED_OFFSET for s in seeds]
    return SwarmEnv(
        flow,
        swarm=swarm,
        num_envs=len(seeds) * min(cfg.eval.episodes, cfg.eval.num_envs),
        device=cfg.device,
        dtype=cfg.dtype,
        seed=offset[0] if len(offset) == 1 else offset,
        compile_flow=cfg.compile,
    )


@torch.no_grad()
def swarm_returns(
    env: SwarmEnv,
    policy: TensorDictModuleBase,
    episodes: int,
    *,
    deterministic: bool = True,
    progress: bool = True,
    members: int = 1,
) -> list[dict[str, torch.Tensor]]:
    r"""The first episode of each of ``env``'s swarms, ``env.num_envs`` at a time, until
    ``episodes`` of each of ``members`` (the env's P equal blocks of swarms, member-major):
    per member and episode, ``paper`` :math:`\frac1M\sum_i\sum_k r_{ik}`, ``discounted``
    :math:`\frac1M\sum_i\sum_k γ^k r_{ik}` and ``cut`` (float64 [episodes]; a cut
    episode's rewards count until its cut)."""
    n, flow = env.batch_size[0] // members, env.config
    steps = flow.n_steps
    discount = flow.gamma ** torch.arange(steps, dtype=torch.float64)
    parts: dict[str, list[torch.Tensor]] = {"paper": [], "discounted": [], "cut": []}
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    bar = tqdm(total=episodes, desc="episodes", unit="ep", disable=not progress)
    with set_exploration_type(exploration):
        for _ in range(math.ceil(episodes / n)):
            rollout = env.rollout(steps, policy, break_when_any_done=False)
            reward = rollout["next", *env.reward_key].squeeze(-1).double().mean(-1).cpu()  # [P·n, K]
            done = rollout["next", "done"].squeeze(-1).cpu()
            # the steps of the first episode: up to its first done (a cut resets the swarm)
            first = (done.long().cumsum(-1) - done.long()) == 0
            parts["paper"].append((reward * first).sum(-1).view(members, n))
            parts["discounted"].append((reward * first * discount).sum(-1).view(members, n))
            parts["cut"].append((rollout["next", "cut"].squeeze(-1).cpu() & first).any(-1).view(members, n))
            bar.update(min(n, episodes - bar.n))
    bar.close()
    joined = {key: torch.cat(value, 1)[:, :episodes] for key, value in parts.items()}
    return [{key: value[i] for key, value in joined.items()} for i in range(members)]


def regret(returns: dict[str, torch.Tensor], optimum: dict[str, torch.Tensor]) -> dict[str, float]:
    r""":math:`(J^* − J)/|J^*|` of the discounted return over paired episodes: the mean and
    standard error of the per-episode difference, over :math:`|\bar J^*|`."""
    scale = abs(optimum["discounted"].mean().item())
    mean, sem = mean_se(optimum["discounted"] - returns["discounted"])
    return {"mean": mean / scale, "sem": sem / scale}


def figures(returns: dict[str, torch.Tensor]) -> dict:
    """``eval.json``'s figures of an evaluation's :func:`swarm_returns`."""
    return {
        "return_paper": summary(returns["paper"]),
        "return_discounted": summary(returns["discounted"]),
        "return_paper_completed": None,
        "episodes": int(returns["paper"].numel()),
        "cut_episodes": int(returns["cut"].sum()),
    }


def swarm_evaluation(
    cfg: DictConfig, agent: SwarmAgent, policy, seeds: Sequence[int], progress: bool = True
) -> list[tuple[dict, dict | None]]:
    """Per member of ``seeds`` (one: a run's own), its returns over ``eval.episodes``
    episodes of ``policy(env)`` on :func:`evaluation_env` and, on a flow whose optimum is
    known, the optimum's on the same episodes (else None)."""
    flow, swarm, episodes, members = agent.flow, agent.swarm, int(cfg.eval.episodes), len(seeds)
    kwargs = {"progress": progress, "members": members}
    env = evaluation_env(cfg, flow, swarm, seeds)
    returns = swarm_returns(env, policy(env), episodes, deterministic=bool(cfg.eval.deterministic), **kwargs)
    optima = [None] * members
    if FLOWS[flow.name].has_known_optimum and not isinstance(agent, SwarmOptimalControl):
        env = evaluation_env(cfg, flow, swarm, seeds)
        optima = swarm_returns(env, SwarmOptimal.from_env(env), episodes, **kwargs)
    return list(zip(returns, optima, strict=True))


def write_swarm_result(
    cfg: DictConfig, agent: SwarmAgent, out_dir: Path, returns: dict, optimum: dict | None, **extra
) -> dict:
    """Write ``eval.json`` (the module doc) of a run's :func:`swarm_evaluation` atomically; return it."""
    result = figures(returns)
    if optimum is not None:
        result |= {"regret": regret(returns, optimum), "optimum": figures(optimum)}
    result |= {
        "flow": agent.flow.name,
        "agent": agent.option(),
        "baseline": agent.baseline,
        "phi": agent.gains,
        "seed": int(cfg.seed),
        "swimmers": agent.swarm.swimmers,
        "cohesion": agent.swarm.cohesion,
        **extra,
    }
    write_json(out_dir / "eval.json", result)
    return result


def evaluate_swarm(
    cfg: DictConfig, agent: SwarmAgent, out_dir: Path, trained=None, progress: bool = True, **extra
) -> dict:
    """Evaluate ``agent``'s policy (or the ``trained`` actor) over ``eval.episodes``
    episodes and, on a flow whose optimum is known, the optimum on the same episodes;
    write ``eval.json`` (see the module doc) atomically and return it."""
    ((returns, optimum),) = swarm_evaluation(cfg, agent, lambda env: agent.policy(env, trained), [cfg.seed], progress)
    return write_swarm_result(cfg, agent, out_dir, returns, optimum, **extra)


def plot_swarm_curve(cfg: DictConfig, agent: SwarmAgent, curve: LearningCurve, out_dir: Path) -> None:
    """A learner's ``learning_curve.png`` of its ``curve``."""
    flow, swarm = agent.flow, agent.swarm
    title = f"marl={cfg.marl.name} ({cfg.marl.value}), M = {swarm.swimmers}, λ = {swarm.cohesion:g} on {flow.name}"
    plot_learning_curve(curve, out_dir / "learning_curve.png", title)
