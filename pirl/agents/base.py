"""What pirl needs of an agent, and the registry of agents by name.

An agent is one module of :mod:`pirl.agents`: its config dataclass (the schema of
``conf/agent/<name>.yaml``) and an :class:`Agent` subclass registered with
:func:`register_agent`. The class states what it needs (the baselines it works with,
the flow's known optimum, gain actions, the ``loss`` options it reads), which the one
function of cross-group rules, :func:`pirl.agents.check_run`, checks for every agent
alike; it builds the policy that is evaluated, and, if it learns, trains.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase

from pirl.agents.baselines import BASELINES, Baseline
from pirl.agents.evaluation import evaluate_policy, write_evaluation
from pirl.curve import LearningCurve
from pirl.physics.config import FlowConfig
from pirl.validation import check_option


@dataclass
class AgentConfig:
    """Common to every agent."""

    name: str = ""

    def validate(self, prefix: str = "agent") -> AgentConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        check_option(prefix, self)
        return self


@dataclass
class Trained:
    """What a training run leaves for its evaluation."""

    actor: TensorDictModuleBase  #: the trained actor (one module, or the learners stacked)
    curve: LearningCurve  #: its learning curve (``curve.csv``)
    seconds: float  #: training seconds, over every session of a resumed run
    #: ``eval.json``'s ``final_phi`` (a tracking physicist's gain at the end) and
    #: ``final_dtilde``, ``final_kappa`` (a calibrated one's constants), where they apply
    final: dict[str, float] = field(default_factory=dict)


class Agent:
    """One run's agent, built from the composed config and the flow.

    Subclasses set the class attributes below and implement :meth:`policy` (and, for a
    learning agent, :meth:`train`).
    """

    config_class: ClassVar[type[AgentConfig]]
    #: whether the agent trains an actor
    learns: ClassVar[bool] = False
    #: the baselines it works with (None: every one), and why where it is restricted
    baselines: ClassVar[tuple[str, ...] | None] = None
    baselines_reason: ClassVar[str] = ""
    #: it needs a flow whose optimal control is known (``Flow.has_known_optimum``)
    needs_known_optimum: ClassVar[bool] = False
    #: it acts with the scalar gain (``flow.action_mode=gain``)
    needs_gain_actions: ClassVar[bool] = False
    #: the ``loss`` options it reads (the others must stay at their defaults), and why
    #: it reads no others
    loss_options: ClassVar[frozenset[str]] = frozenset()
    loss_options_reason: ClassVar[str] = ""
    #: whether runs of it train (or evaluate) as a population (:mod:`pirl.agents.population`)
    joins_populations: ClassVar[bool] = False
    #: whether its training moves the physicist's gain with its actor's (``baseline.track``)
    tracks_physicist: ClassVar[bool] = False
    #: whether it trains with the ``optim`` group's Adam (``optim.anneal_lr`` anneals it)
    uses_optim: ClassVar[bool] = False

    def __init__(self, cfg: DictConfig, flow: FlowConfig):
        self.cfg, self.flow = cfg, flow
        self.baseline: Baseline = BASELINES[cfg.baseline.name](cfg, flow)

    @classmethod
    def option(cls) -> str:
        """The agent's name (its config's and its YAML's)."""
        return cls.config_class.__dataclass_fields__["name"].default

    @classmethod
    def loads_checkpoints_of(cls) -> tuple[str, ...]:
        """The agents whose checkpoints this one evaluates (its own by default)."""
        return (cls.option(),)

    def check(self) -> None:
        """The agent's own rules that join other groups (the flow, the collector, the
        baseline), called by :func:`pirl.agents.check_run`; none by default."""

    @property
    def phi(self) -> float | list[float] | None:
        """The gain ``eval.json`` reports: the physicist baseline's by default."""
        return self.baseline.phi

    def reference_gain(self) -> float | None:
        """The gain of the prescribed control a learning curve is drawn against (None: none)."""
        return self.phi

    def policy(self, trained: TensorDictModuleBase | None = None, cache_dir: Path | None = None):
        """The policy that is evaluated: a fixed control, or the ``trained`` actor (or the
        one ``agent.checkpoint`` holds)."""
        raise NotImplementedError

    def train(self, out_dir: Path, progress: bool = True) -> Trained:
        """Train into ``out_dir`` (checkpoints, curve, log); learning agents only."""
        raise NotImplementedError(f"agent={self.option()} learns nothing")

    def evaluate(self, policy, out_dir: Path, progress: bool = True, **extra) -> dict:
        """Evaluate ``policy`` and write ``eval.json`` (:func:`pirl.agents.evaluation.evaluate_policy`)."""
        return evaluate_policy(self.cfg, self.flow, policy, out_dir, progress, phi=self.phi, **extra)

    def write_evaluation(self, result: dict, out_dir: Path, **extra) -> dict:
        """Write ``eval.json`` of the evaluation figures ``result`` (an evaluation made
        elsewhere, e.g. a population's) with this run's identity."""
        return write_evaluation(self.cfg, self.flow, result, out_dir, phi=self.phi, **extra)

    @classmethod
    def population_policy(cls, agents: list[Agent], rows: int, actor=None):
        """The evaluation policy of a population of ``agents`` over a member-major batch of
        ``rows`` envs per member (``actor``: their stacked actor, for a learning agent)."""
        raise NotImplementedError(f"agent={cls.option()} does not join populations")


#: Every agent by name.
AGENTS: dict[str, type[Agent]] = {}
#: Every agent's config dataclass by name (the Hydra ``agent`` group's schemas).
AGENT_CONFIGS: dict[str, type[AgentConfig]] = {}


def register_agent(agent: type[Agent]) -> type[Agent]:
    """Register ``agent`` under its config's name; a class decorator."""
    AGENTS[agent.option()] = agent
    AGENT_CONFIGS[agent.option()] = agent.config_class
    return agent
