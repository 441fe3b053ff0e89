"""Properties of the batched env over random valid flow configs (drawn field by field
from the FlowConfig dataclasses and their ranges), random ``_reset`` masks and 1 to 64
envs: shapes hold, time is monotone within an episode and restarts at a reset, rewards
are finite and ≤ 0, and a seed fixes the rollout."""

import dataclasses

import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from pirl.envs.swimmer import SwimmerEnv
from pirl.physics.config import (
    ACTION_BOUND,
    ACTION_MODES,
    MAX_DT,
    MAX_SEPARATION,
    OBSERVABLES,
    FlowConfig,
)
from pirl.physics.flows import FLOW_CONFIGS

#: The fields drawn together so that Δ/dt and T/Δ are integers (few steps: fast examples).
DISCRETISATION = ("dt", "delta", "horizon")


def _real(bounds: dict) -> st.SearchStrategy[float]:
    """Floats in a ``FlowConfig.RANGES`` entry."""
    return st.floats(
        bounds["low"],
        bounds["high"],
        exclude_min=bounds.get("low_open", False),
        exclude_max=bounds.get("high_open", False),
    )


def _valid_dims(schema: type[FlowConfig]) -> list[int]:
    """The dimensions the schema's own validation accepts."""
    dims = []
    for dim in range(1, 5):
        try:
            schema(dim=dim).validate()
        except ValueError:
            continue
        dims.append(dim)
    return dims


@st.composite
def flow_configs(draw) -> FlowConfig:
    """A valid FlowConfig of any flow: every field drawn from its allowed range."""
    name = draw(st.sampled_from(sorted(FLOW_CONFIGS)))
    schema = FLOW_CONFIGS[name]
    values = {key: draw(_real(bounds)) for key, bounds in schema.RANGES.items() if key not in DISCRETISATION}
    dt = draw(st.floats(1e-3, MAX_DT))
    delta = dt * draw(st.integers(1, 4))
    assume(delta <= FlowConfig.RANGES["delta"]["high"])
    values |= {"dt": dt, "delta": delta, "horizon": delta * draw(st.integers(1, 12))}
    values["dim"] = draw(st.sampled_from(_valid_dims(schema)))
    values["max_separation"] = draw(st.floats(values["s0"], MAX_SEPARATION, exclude_min=True))
    if "tau" in {f.name for f in dataclasses.fields(schema)}:
        values["tau"] = draw(st.floats(dt, 100.0))
    values["action_mode"] = draw(st.sampled_from(ACTION_MODES))
    observed = draw(st.lists(st.sampled_from(OBSERVABLES), min_size=1, unique=True))
    values["observe"] = sorted(observed, key=OBSERVABLES.index)
    assert set(values) | {"name"} == {f.name for f in dataclasses.fields(schema)}, "a field has no strategy"
    return schema(**values).validate()


def _rollout(flow: FlowConfig, num_envs: int, dtype: str, seed: int, steps: int, reset_probability: float):
    """``steps`` steps under random actions, each followed by a reset of the done envs
    and of a random mask of the others; the checks of every step are made on the way."""
    env = SwimmerEnv(flow, num_envs=num_envs, dtype=dtype, seed=seed)
    generator = torch.Generator().manual_seed(seed)
    n, width, d = num_envs, flow.dim * len(flow.observe), flow.dim
    td = env.reset()
    assert td["observation"].shape == (n, width) and td["time"].shape == (n, 1)
    assert (td["time"] == 0).all() and not td["done"].any()
    record = []
    for _ in range(steps):
        action = (2 * torch.rand((n, env.flow.action_dim), generator=generator) - 1) * ACTION_BOUND
        out = env.step(td.set("action", action.to(env._float)))
        nxt = out["next"]
        assert nxt["observation"].shape == (n, width) and nxt["observation"].dtype == env._float
        for key in ("reward", "time", "done", "terminated", "truncated", "cut"):
            assert nxt[key].shape == (n, 1), key
        assert torch.isfinite(nxt["reward"]).all() and (nxt["reward"] <= 0).all()
        assert torch.isfinite(nxt["observation"]).all()
        # one step of Δ later, whatever the env's time was
        assert torch.allclose(nxt["time"].double(), td["time"].double() + flow.delta, rtol=1e-6, atol=1e-6)
        assert torch.equal(nxt["done"], nxt["terminated"] | nxt["truncated"])
        assert not nxt["terminated"].any() and not (nxt["cut"] & ~nxt["truncated"]).any()
        mask = nxt["done"] | (torch.rand((n, 1), generator=generator) < reset_probability)
        td = env.reset(nxt.clone().set("_reset", mask))
        assert td["observation"].shape == (n, width) and td["time"].shape == (n, 1)
        kept = ~mask.squeeze(-1)
        assert torch.equal(td["time"][kept], nxt["time"][kept])
        assert torch.equal(td["observation"][kept], nxt["observation"][kept])
        assert (td["time"][~kept] == 0).all() and not td["done"].any()
        if flow.observe[0] == "separation":  # a fresh pair starts at |s| = s0
            fresh = td["observation"][~kept][:, :d].double().norm(dim=-1)
            assert torch.allclose(fresh, torch.full_like(fresh, flow.s0), rtol=1e-5)
        record.append(TensorDict({"action": action, "next": nxt, "reset": td.clone()}, batch_size=[n]))
    return torch.stack(record, dim=1)


#: What every rollout property draws: a flow, a batch size, a dtype and a seed.
ROLLOUTS = dict(
    flow=flow_configs(),
    num_envs=st.integers(1, 64),
    dtype=st.sampled_from(["float32", "float64"]),
    seed=st.integers(0, 2**31 - 1),
)


@settings(max_examples=120, deadline=None, derandomize=True)
@given(**ROLLOUTS, reset_probability=st.sampled_from([0.0, 0.1, 0.5, 1.0]))
def test_random_configs_and_resets(flow, num_envs, dtype, seed, reset_probability):
    steps = min(flow.n_steps + 3, 15)  # past the horizon when it is short
    first = _rollout(flow, num_envs, dtype, seed, steps, reset_probability)
    assert first.shape == (num_envs, steps)
    # time runs k·Δ within an episode: it never exceeds the horizon, and reaches it
    # only where the episode is truncated
    time = first["next", "time"].double()
    assert (time <= flow.horizon * (1 + 1e-6)).all()
    at_horizon = torch.isclose(time, torch.full_like(time, flow.horizon), rtol=1e-6)
    assert (first["next", "truncated"] | ~at_horizon).all()
    again = _rollout(flow, num_envs, dtype, seed, steps, reset_probability)
    assert (first == again).all(), "the same seed gave another rollout"


@settings(max_examples=30, deadline=None, derandomize=True)
@given(**ROLLOUTS)
def test_time_counts_steps_since_the_last_reset(flow, num_envs, dtype, seed):
    """Without random resets, each env's time is k Δ, k the steps since its episode
    began, in the env's dtype; the episode is truncated exactly where it reaches T or
    is cut at max_separation."""
    rollout = _rollout(flow, num_envs, dtype, seed, min(flow.n_steps + 3, 15), reset_probability=0.0)
    float_type = rollout["next", "time"].dtype
    since = torch.zeros(num_envs, dtype=torch.int64)
    for k in range(rollout.shape[1]):
        since += 1
        assert torch.equal(rollout["next", "time"][:, k, 0], since.to(float_type) * flow.delta)
        cut = rollout["next", "cut"][:, k, 0]
        assert torch.equal(rollout["next", "truncated"][:, k, 0], (since == flow.n_steps) | cut)
        since = torch.where(rollout["next", "done"][:, k, 0], 0, since)
