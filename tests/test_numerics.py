"""Nothing NaN: for every flow in float32 over the full horizon, with the actions pinned
at the bounds, at 0 and random, at κ = 0, D = 0 and the largest allowed parameters, the
observations, rewards, physicist values, GAE advantages, A2C losses and gradients are
finite; an episode that leaves max_separation is cut (truncated) and counted, never clipped."""

import json

import pytest
import torch
from hydra import compose, initialize_config_module

from pirl.agents import make_agent
from pirl.envs.swimmer import SwimmerEnv
from pirl.evaluate import run as evaluate
from pirl.evaluation import episode_returns
from pirl.modules.physicist import PhysicistValue
from pirl.modules.policies import prescribed_control
from pirl.physics.config import (
    ACTION_BOUND,
    MAX_DT,
    MAX_SEPARATION,
    MIN_SEPARATION,
    FlowConfig,
)
from pirl.physics.flows import FLOW_CONFIGS, flow_config
from pirl.schema import register_configs

#: Envs per action group: pinned at −5, 0 and +5, then uniform in the bounds.
GROUP = 6
HIGH = {key: FlowConfig.RANGES[key]["high"] for key in ("D", "beta", "kappa")}
SETTINGS = {
    "defaults": {},
    "kappa=0": {"kappa": 0.0},
    "D=0": {"D": 0.0},
    # deterministic decay under φ = 5 from the smallest s0: |s|² underflows float32
    "kappa=0,D=0,smallest s0": {"kappa": 0.0, "D": 0.0, "s0": MIN_SEPARATION},
    "largest D and beta": {"D": HIGH["D"], "beta": HIGH["beta"]},
    # every bound at once: the longest step, no discount, the largest separation allowed
    "every bound": {**HIGH, "nu": 0.0, "delta": 1.0, "dt": MAX_DT, "max_separation": MAX_SEPARATION},
}


def _flow(name: str, setting: str, action_mode: str) -> FlowConfig:
    params = dict(SETTINGS[setting], action_mode=action_mode)
    if setting == "every bound":  # the largest dimension the flow allows: D̃ = 10 D in 3-D, the fastest stretching
        params["dim"] = max(d for d in (2, 3) if _allows(name, dim=d))
    return flow_config(name, **params)


def _allows(name: str, **params) -> bool:
    try:
        flow_config(name, **params)
    except ValueError:
        return False
    return True


@pytest.fixture(scope="module")
def configs():
    """The actor-physicist's config by setting: its actor starts at gain 0 (φ* leaves
    the action bounds at the largest β), D̃ from the flow; at every bound the actor is
    the narrowest allowed (init_std at its lower bound, the largest log-probabilities)."""
    register_configs()
    overrides = ["agent=a2c", "baseline=physicist", "baseline.dtilde=null", "agent.actor.init_gain=0"]
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        default = compose("train", overrides=overrides)
        narrowest = compose("train", overrides=[*overrides, "agent.actor.init_std=0.001"])
    return {setting: narrowest if setting == "every bound" else default for setting in SETTINGS}


def _actions(n_dim: int, generator: torch.Generator) -> torch.Tensor:
    pinned = [torch.full((GROUP, n_dim), value) for value in (-ACTION_BOUND, 0.0, ACTION_BOUND)]
    random = (2 * torch.rand((GROUP, n_dim), generator=generator) - 1) * ACTION_BOUND
    return torch.cat([*pinned, random])


def _rollout(flow: FlowConfig, seed: int = 0):
    """The full horizon of 4·GROUP envs under the four action groups, [N, T]."""
    env = SwimmerEnv(flow, num_envs=4 * GROUP, dtype="float32", seed=seed)
    generator = torch.Generator().manual_seed(seed)
    td, steps = env.reset(), []
    for _ in range(flow.n_steps):
        td, td_next = env.step_and_maybe_reset(td.set("action", _actions(env.flow.action_dim, generator)))
        steps.append(td)
        td = td_next
    return torch.stack(steps, dim=1)


def _assert_finite(name: str, x: torch.Tensor) -> None:
    bad = (~torch.isfinite(x)).sum().item()
    assert bad == 0, f"{name}: {bad} of {x.numel()} entries are NaN or Inf"


@pytest.mark.parametrize("action_mode", ["gain", "vector"])
@pytest.mark.parametrize("setting", list(SETTINGS))
@pytest.mark.parametrize("name", list(FLOW_CONFIGS))
def test_no_nan_anywhere(configs, name, setting, action_mode):
    cfg, flow = configs[setting], _flow(name, setting, action_mode)
    rollout = _rollout(flow)
    assert rollout["observation"].dtype == torch.float32 and rollout.shape == (4 * GROUP, flow.n_steps)
    for key in ("observation", ("next", "observation"), ("next", "reward"), ("next", "time")):
        _assert_finite(str(key), rollout[key])
    assert (rollout["next", "reward"] <= 0).all()

    # cut exactly where |s| left max_separation, with the separation as it was; never terminated
    s = rollout["next", "observation"][..., : flow.dim]
    outside = s.square().sum(-1, keepdim=True) > flow.max_separation**2
    assert torch.equal(rollout["next", "cut"], outside) and not rollout["next", "terminated"].any()
    assert not (rollout["next", "cut"] & ~rollout["next", "truncated"]).any()
    if action_mode == "gain" and setting != "every bound":  # (10 steps of Δ = 1 stay inside 10⁶)
        assert rollout["next", "cut"][:GROUP].any(1).all(), "φ = −5 pushes every pair apart"

    gamma = flow.gamma
    agent = make_agent(cfg, flow)
    value = agent.baseline.value(gamma)
    assert isinstance(value, PhysicistValue)
    loss = agent.build_loss(agent.build_actor(), value, gamma)
    with torch.no_grad():
        loss.value_estimator(rollout)
    for key in ("state_value", ("next", "state_value"), "advantage", "value_target"):
        _assert_finite(str(key), rollout[key])
    losses = loss(rollout.reshape(-1))
    total = sum(v for k, v in losses.items() if k.startswith("loss_"))
    _assert_finite("loss", total)
    total.backward()
    for parameter in loss.parameters():
        if parameter.grad is not None:
            _assert_finite("gradient", parameter.grad)


@pytest.mark.parametrize("name", list(FLOW_CONFIGS))
def test_an_escaping_pair_is_cut_and_counted(name):
    """φ = −5 doubles |s| every 0.14: every episode leaves max_separation and is counted;
    its return stops there (finite), the stable gain's episodes all run to T."""
    flow = flow_config(name)
    env = SwimmerEnv(flow, num_envs=16, seed=1)
    escaping = episode_returns(env, prescribed_control(flow, -ACTION_BOUND), 16, progress=False)
    assert escaping.cut.all()
    assert torch.isfinite(escaping.paper).all() and torch.isfinite(escaping.discounted).all()
    stable = episode_returns(env, prescribed_control(flow, 1.0), 16, progress=False)
    assert not stable.cut.any()


def test_eval_json_reports_cut_episodes(tmp_path):
    register_configs()
    overrides = ["flow=bk", "agent=pc", "agent.phi=-5", "eval.episodes=20", "eval.num_envs=8", "flow.horizon=2.0"]
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        cfg = compose("evaluate", overrides=overrides)
    result = evaluate(cfg, tmp_path, progress=False)
    written = json.loads((tmp_path / "eval.json").read_text())
    assert written["cut_episodes"] == result["cut_episodes"] == result["episodes"] == 20
    assert written["return_paper_completed"] is None  # no physicist values φ = −5
    for metric in ("return_paper", "return_discounted"):
        assert all(torch.isfinite(torch.tensor(v)) for v in written[metric].values())
