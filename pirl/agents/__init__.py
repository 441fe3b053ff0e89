"""The agents: from a composed config to TorchRL modules, training and evaluation.

``agent`` picks the algorithm (``a2c``, ``ppo``, ``hybrid``, ``ap_paper`` learn;
``pc``, ``optimal`` do not), ``baseline`` the value in the advantage (``physicist``,
``critic``, ``none``): ``agent=a2c baseline=physicist`` is the actor-physicist. Each
agent is one module here (its config and an :class:`~pirl.agents.base.Agent`
registered in :data:`AGENTS`), each baseline a :class:`~pirl.agents.baselines.Baseline`
of :data:`BASELINES`; a new agent is its module, its YAML under ``conf/agent/`` and
its name on the import line below (or a ``register_agent`` call from another package).
"""

from omegaconf import DictConfig

from pirl.agents.base import AGENT_CONFIGS, AGENTS, Agent, AgentConfig, Trained, register_agent
from pirl.agents.baselines import BASELINE_CONFIGS, BASELINES, Baseline, BaselineConfig, register_baseline
from pirl.agents.options import LossConfig
from pirl.physics.config import FlowConfig
from pirl.physics.flows.registry import check_known_optimum

# importing an agent's module registers it
from pirl.agents import a2c, ap_paper, hybrid, optimal, pc, ppo  # noqa: F401  isort: skip
from pirl.agents import baseline_residual  # noqa: F401  isort: skip


def make_agent(cfg: DictConfig, flow: FlowConfig) -> Agent:
    """The agent of ``cfg.agent.name`` for this run."""
    return AGENTS[cfg.agent.name](cfg, flow)


def check_run(cfg: DictConfig, flow: FlowConfig, training: bool = True) -> Agent:
    """The rules that join config groups, in one place: what the agent states it needs
    (a baseline, the flow's known optimum, gain actions, the ``loss`` options it reads:
    the others must stay at their defaults when ``training``) against what the flow and
    the baseline answer, then the agent's and the baseline's own cross-group rules.
    Raise ``ValueError`` naming the conflict; return the run's agent."""
    agent_class, baseline = AGENTS[cfg.agent.name], cfg.baseline.name
    name = f"agent={cfg.agent.name}"
    if flow.observe[0] != "separation":
        raise ValueError(
            f"flow.observe must include 'separation': every agent and baseline reads it from the observation, "
            f"got {list(flow.observe)}"
        )
    if agent_class.baselines is not None and baseline not in agent_class.baselines:
        reason = agent_class.baselines_reason.format(baseline=baseline)
        allowed = "|".join(agent_class.baselines)
        raise ValueError(f"{name} {reason}: use baseline={allowed}, got baseline={baseline}")
    if agent_class.needs_known_optimum:
        check_known_optimum(flow, who=name)
    if agent_class.needs_gain_actions and flow.action_mode != "gain":
        raise ValueError(f"{name} acts with the scalar gain: flow.action_mode must be 'gain', got {flow.action_mode!r}")
    for switch, what in (
        ("track", "moves the physicist's gain with a learned actor's"),
        ("calibrate", "refits the physicist's constants after each update of a learned actor"),
    ):
        if cfg.baseline.get(switch) and not agent_class.tracks_physicist:
            tracking = "|".join(n for n, a in AGENTS.items() if a.tracks_physicist)
            raise ValueError(f"baseline.{switch}=true {what}: use agent={tracking}, got {name}")
    if training:
        _check_loss_options(cfg, agent_class, BASELINES[baseline])
        if cfg.optim.anneal_lr and not agent_class.uses_optim:
            users = "|".join(n for n, a in AGENTS.items() if a.uses_optim)
            raise ValueError(f"optim.anneal_lr=true anneals the optim group's Adam: use agent={users}, got {name}")
    agent = agent_class(cfg, flow)
    agent.check()
    agent.baseline.check(agent.learns)
    return agent


def _check_loss_options(cfg: DictConfig, agent: type[Agent], baseline: type[Baseline]) -> None:
    """A ``loss`` option that the agent or the baseline does not read is an error, not a no-op."""
    for key, default in LossConfig().__dict__.items():
        value = cfg.loss[key]
        if value == default:
            continue
        if key not in agent.loss_options:
            reason = agent.loss_options_reason if agent.learns else "it learns nothing"
            raise ValueError(f"loss.{key} is not read by agent={cfg.agent.name} ({reason}), got {value}")
        if key in baseline.unread_loss_options:
            reason = baseline.unread_loss_options[key]
            raise ValueError(f"loss.{key} is not read with baseline={cfg.baseline.name} ({reason}), got {value}")


__all__ = [
    "AGENTS",
    "AGENT_CONFIGS",
    "BASELINES",
    "BASELINE_CONFIGS",
    "Agent",
    "AgentConfig",
    "Baseline",
    "BaselineConfig",
    "Trained",
    "check_run",
    "make_agent",
    "register_agent",
    "register_baseline",
]
