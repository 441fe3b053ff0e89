"""From a composed Hydra config to TorchRL modules.

``agent`` picks the algorithm (``a2c``, ``ppo``, ``hybrid``, ``ap_paper`` learn;
``pc``, ``optimal`` do not), ``baseline`` the value in the advantage
(``physicist``, ``critic``, ``none``): ``agent=a2c baseline=physicist`` is the
actor-physicist.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import torch
from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import A2CLoss, ClipPPOLoss, LossModule, ValueEstimators

from pirl.modules.actor import gain_actor, learner_actor
from pirl.modules.baselines import mlp_critic, zero_value
from pirl.modules.hybrid import HybridPolicy
from pirl.modules.physicist import PhysicistValue
from pirl.modules.policies import optimal_control, prescribed_control
from pirl.objectives import ActorPhysicistLoss, PhysicistPPOLoss
from pirl.physics import theory
from pirl.physics.config import ACTION_BOUND, FlowConfig
from pirl.schema import LEARNING_AGENTS, LossConfig
from pirl.validation import check_int, check_real


def check_combination(cfg: DictConfig, flow: FlowConfig) -> None:
    """Raise ``ValueError`` naming the conflict for an invalid flow × agent × baseline."""
    agent, baseline = cfg.agent.name, cfg.baseline.name
    if flow.observe[0] != "separation":
        raise ValueError(
            f"flow.observe must include 'separation': every agent and baseline reads it from the observation, "
            f"got {list(flow.observe)}"
        )
    if agent == "optimal" and flow.name != "bk":
        raise ValueError(f"agent=optimal is the known optimum of flow=bk only, got flow={flow.name!r}")
    if agent not in LEARNING_AGENTS and baseline != "physicist":
        raise ValueError(
            f"agent={agent} learns nothing, so baseline={baseline} has nothing to train; "
            f"use one of agent={list(LEARNING_AGENTS)} or baseline=physicist"
        )
    if agent in ("hybrid", "ap_paper") and baseline != "physicist":
        raise ValueError(f"agent={agent} needs the physicist's advantage: use baseline=physicist, got {baseline}")
    if agent == "ap_paper" and flow.action_mode != "gain":
        raise ValueError("agent=ap_paper acts with the scalar gain: flow.action_mode must be 'gain'")
    if agent in LEARNING_AGENTS and agent != "ap_paper":
        check_int("collector.rollout_steps", cfg.collector.rollout_steps, low=1, high=flow.n_steps)
        initial_gain(cfg, flow)
    if agent == "ppo":
        check_int("agent.minibatches", cfg.agent.minibatches, low=1, high=cfg.collector.num_envs)
    if agent == "hybrid":
        check_int("agent.window", cfg.agent.window, low=1, high=flow.n_steps)
    if agent == "pc" and cfg.agent.phi is None:  # an explicit agent.phi is checked by its schema
        check_real("agent.phi (null: the phi*)", prescribed_gain(cfg, flow), low=-ACTION_BOUND, high=ACTION_BOUND)
    if agent == "hybrid" and cfg.agent.phi is None:
        check_real("agent.phi (null: the baseline phi)", fallback_gain(cfg, flow), low=-ACTION_BOUND, high=ACTION_BOUND)
    if baseline == "physicist" and agent in LEARNING_AGENTS and cfg.baseline.dtilde != "auto":
        # with dtilde=auto the bound is known after the Lyapunov estimate only
        theory.check_gain(baseline_phi(cfg, flow), _dtilde(cfg, flow, None), name="baseline.phi")
    _check_loss_options(cfg)


def _check_loss_options(cfg: DictConfig) -> None:
    """A ``loss`` option that the agent and baseline do not read is an error, not a no-op."""
    agent, baseline, loss = cfg.agent.name, cfg.baseline.name, cfg.loss
    if loss.normalize_advantage and agent != "ppo":
        raise ValueError(f"loss.normalize_advantage is read by agent=ppo's ClipPPOLoss only, got agent={agent}")
    if loss.relative_advantage and (baseline != "physicist" or agent not in ("a2c", "ppo", "hybrid")):
        raise ValueError(
            "loss.relative_advantage divides the advantage by the physicist's |V_phi(s)| in agent=a2c, ppo or "
            f"hybrid with baseline=physicist, got agent={agent} baseline={baseline}"
        )
    if baseline == "none" and loss.lmbda != 1:
        raise ValueError(
            f"baseline=none learns from the batch's returns (lambda = 1): loss.lmbda is not read, got {loss.lmbda}"
        )
    if agent == "ap_paper":
        for key in ("gamma", "lmbda"):
            if loss[key] != getattr(LossConfig, key):  # set away from its default
                raise ValueError(
                    "agent=ap_paper's advantage is the authors' r + V(s') - V(s), the physicist at the flow's nu: "
                    f"loss.{key} is not read, got {loss[key]}"
                )


def resolve_gamma(cfg: DictConfig, flow: FlowConfig) -> float:
    """The per-step discount of the value estimator: ``loss.gamma`` or e^{−νΔ}."""
    return flow.gamma if cfg.loss.gamma is None else float(cfg.loss.gamma)


def _dtilde(cfg: DictConfig, flow: FlowConfig, cache_dir: Path | None) -> float:
    value = cfg.baseline.get("dtilde")
    if value is None:
        return theory.dtilde(flow.D, flow.dim)
    if value == "auto":
        from pirl.physics.lyapunov import estimate_dtilde

        return estimate_dtilde(flow, seed=int(cfg.seed), cache_dir=cfg.baseline.get("cache_dir") or cache_dir)
    return float(value)  # checked by PhysicistBaselineConfig.validate


def fallback_gain(cfg: DictConfig, flow: FlowConfig) -> float:
    """The hybrid's fixed-φ control: ``agent.phi``, null → the baseline's φ."""
    return baseline_phi(cfg, flow) if cfg.agent.phi is None else cfg.agent.phi


def initial_gain(cfg: DictConfig, flow: FlowConfig) -> float:
    """The actor's initial mean gain: ``agent.actor.init_gain``, null → the baseline's φ
    (φ* without a physicist), strictly inside the action bounds."""
    init, name = cfg.agent.actor.init_gain, "agent.actor.init_gain"
    if init is None:
        init, name = baseline_phi(cfg, flow) or flow_optimal_gain(flow), f"{name} (null: the baseline phi or phi*)"
    return check_real(name, init, low=-4.99, high=4.99)


def flow_optimal_gain(flow: FlowConfig) -> float:
    """φ* of the flow, from its own D̃ = D(d+2)(d−1) and β."""
    return theory.optimal_gain(theory.dtilde(flow.D, flow.dim), flow.beta)


def prescribed_gain(cfg: DictConfig, flow: FlowConfig) -> float | None:
    """The gain reported in eval.json: ``agent.phi`` of ``pc`` (null → φ*), the
    physicist baseline's φ for the learning agents, None for ``optimal``."""
    if cfg.agent.name == "pc":
        return flow_optimal_gain(flow) if cfg.agent.phi is None else cfg.agent.phi
    if cfg.agent.name == "optimal":
        return None
    return baseline_phi(cfg, flow)


def baseline_phi(cfg: DictConfig, flow: FlowConfig) -> float | None:
    """φ of the physicist baseline (``baseline.phi``, null → φ* of the flow); None otherwise."""
    if cfg.baseline.name != "physicist":
        return None
    if cfg.baseline.phi is None:
        return flow_optimal_gain(flow)
    return check_real("baseline.phi", cfg.baseline.phi, low=-5.0, high=5.0)


def build_value(
    cfg: DictConfig,
    flow: FlowConfig,
    gamma: float,
    cache_dir: Path | None = None,
    phi: Sequence[float] | None = None,
) -> TensorDictModuleBase:
    """The baseline as a TorchRL value module writing ``state_value``.

    The physicist's discount rate is the estimator's, −ln(γ)/Δ, so that V_φ is the
    value of the return the advantage is computed for; its gain is the baseline's φ,
    or ``phi``, one gain per env (``agent=ap_paper``'s learners).
    """
    name = cfg.baseline.name
    if name == "critic":
        return mlp_critic(flow, cfg.baseline.hidden)
    if name == "none":
        return zero_value()
    return PhysicistValue.from_config(
        flow,
        baseline_phi(cfg, flow) if phi is None else phi,
        _dtilde(cfg, flow, cache_dir),
        nu=-math.log(gamma) / flow.delta,
    )


def build_actor(
    cfg: DictConfig, flow: FlowConfig, learners: int | None = None, return_log_prob: bool | None = None
) -> TensorDictModuleBase:
    """The learned actor of ``cfg.agent`` (its initial gain defaults to the baseline's φ);
    ``learners=L`` (``agent=ap_paper``) makes L independent actors in one module. It
    writes ``action_log_prob`` if ``return_log_prob`` (null: where the loss reads it,
    ``agent=ppo``)."""
    if return_log_prob is None:
        return_log_prob = cfg.agent.name == "ppo"
    if cfg.agent.name == "ap_paper":
        return gain_actor(
            flow,
            hidden=cfg.agent.hidden,
            activation="relu",
            observe_time=False,
            raw_inputs=True,
            learners=learners,
            return_log_prob=return_log_prob,
        )
    actor = cfg.agent.actor
    return gain_actor(
        flow,
        hidden=actor.hidden,
        activation=actor.activation,
        observe_time=actor.observe_time,
        raw_inputs=actor.raw_inputs,
        learn_scale=actor.learn_scale,
        observe_separation=actor.observe_separation,
        init_gain=initial_gain(cfg, flow),
        init_std=actor.init_std,
        return_log_prob=return_log_prob,
    )


def build_loss(cfg: DictConfig, actor: TensorDictModuleBase, value: TensorDictModuleBase, gamma: float) -> LossModule:
    """The loss of ``cfg.agent`` with GAE(γ, λ) (λ = 0 is TD(0)).

    With the physicist: :class:`~pirl.objectives.ActorPhysicistLoss` or
    :class:`~pirl.objectives.PhysicistPPOLoss` (γ from the physicist); otherwise
    TorchRL's ``A2CLoss`` / ``ClipPPOLoss``, with a critic loss only for a learned critic.
    """
    baseline = cfg.baseline.name
    lmbda = 1.0 if baseline == "none" else float(cfg.loss.lmbda)
    kwargs = {"entropy_bonus": cfg.loss.entropy_coeff > 0, "entropy_coeff": float(cfg.loss.entropy_coeff)}
    # functional=False: the loss calls the modules as they are (no parameter swap per
    # call, a large share of a small batch's cost); nothing here needs a functional copy.
    kwargs["functional"] = False
    if cfg.agent.name == "ap_paper":
        # the authors' TD(0) advantage r + V(s') − V(s) (γ = 1 in the TD error), and the
        # loss per element: pirl.agents.ap_paper averages it per learner
        loss = ActorPhysicistLoss(actor, value, reduction="none", **kwargs)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=1.0)
        return loss
    ppo = cfg.agent.name == "ppo"
    if ppo:
        kwargs |= {
            "clip_epsilon": float(cfg.agent.clip_epsilon),
            "normalize_advantage": bool(cfg.loss.normalize_advantage),
        }
    if baseline == "physicist":
        loss_class = PhysicistPPOLoss if ppo else ActorPhysicistLoss
        return loss_class(actor, value, value_estimator="gae", lmbda=lmbda, **kwargs)
    if baseline == "critic":
        kwargs["critic_coeff"] = float(cfg.baseline.coeff)
    else:
        kwargs["critic_coeff"] = 0.0 if ppo else None
    loss = (ClipPPOLoss if ppo else A2CLoss)(actor, value, **kwargs)
    loss.make_value_estimator(ValueEstimators.GAE, gamma=gamma, lmbda=lmbda)
    return loss


def _load_learner(cfg: DictConfig, flow: FlowConfig, state: dict, actor: TensorDictModuleBase) -> None:
    """Load the one learner of an ``agent=ap_paper`` job checkpoint into ``actor``."""
    if state["learners"] != 1:
        raise ValueError(
            f"{cfg.agent.checkpoint} holds {state['learners']} ap_paper learners: "
            "evaluate one of them, agent.checkpoint=<run dir>/learners/<i>/checkpoint.pt"
        )
    learners = build_actor(cfg, flow, learners=1)
    learners.load_state_dict(state["actor"])
    learner_actor(learners, 0, actor)


def build_eval_policy(
    cfg: DictConfig, flow: FlowConfig, actor: TensorDictModuleBase | None = None, cache_dir: Path | None = None
):
    """The policy evaluated for ``cfg.agent``: fixed controls, or the (trained) actor
    (an actor that writes its action's log-probability for a loss is evaluated as a
    copy that does not: an evaluation reads none)."""
    name = cfg.agent.name
    if name == "optimal":
        return optimal_control(flow)
    if name == "pc":
        return prescribed_control(flow, prescribed_gain(cfg, flow))
    if actor is not None and actor.log_prob_key in actor.out_keys:
        trained, actor = actor, build_actor(cfg, flow, return_log_prob=False)
        actor.load_state_dict(trained.state_dict())
    elif actor is None:
        actor = build_actor(cfg, flow, return_log_prob=False)
        if cfg.agent.checkpoint is None:
            raise ValueError(f"agent={name} needs agent.checkpoint=<path> to be evaluated without training")
        if not Path(cfg.agent.checkpoint).is_file():
            raise ValueError(f"agent.checkpoint must be a checkpoint file, got {cfg.agent.checkpoint!r} (no such file)")
        state = torch.load(cfg.agent.checkpoint, map_location="cpu", weights_only=False)
        if name == "ap_paper" and "learners" in state:
            _load_learner(cfg, flow, state, actor)
        else:
            actor.load_state_dict(state["actor"])
    if name == "hybrid":
        return HybridPolicy(
            actor,
            prescribed_control(flow, fallback_gain(cfg, flow)),
            build_value(cfg, flow, resolve_gamma(cfg, flow), cache_dir),
            window=cfg.agent.window,
            threshold=cfg.agent.threshold,
        )
    return actor
