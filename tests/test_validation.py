"""Bad input is a clear error naming the parameter and the allowed range, before compute."""

import re

import pytest
import torch

from pirl import SwimmerEnv, flow_config
from pirl.physics.flows import FLOWS


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"num_envs": 0}, r"num_envs must be an integer in \[1, inf\], got 0"),
        ({"num_envs": -3}, r"num_envs must be an integer in \[1, inf\], got -3"),
        ({"num_envs": 2.5}, r"num_envs must be an integer, got 2.5"),
        ({"dt": 0.1}, r"flow.dt must be in \(0, 0.05\], got 0.1"),
        ({"dt": 0.0}, r"flow.dt must be in \(0, 0.05\], got 0.0"),
        ({"dt": 0.003}, r"flow.delta must be an integer multiple of flow.dt"),
        ({"kappa": -0.1}, r"flow.kappa must be in \[0, 100\], got -0.1"),
        ({"D": -1.0}, r"flow.D must be in \[0, 1\], got -1.0"),
        ({"beta": -0.5}, r"flow.beta must be in \[0, 100\], got -0.5"),
        ({"nu": -0.01}, r"flow.nu must be in \[0, 100\], got -0.01"),
        ({"horizon": 0.0}, r"flow.horizon must be in \[0.05, 10000\], got 0.0"),
        ({"horizon": -1.0}, r"flow.horizon must be in \[0.05, 10000\], got -1.0"),
        ({"horizon": 1.01}, r"flow.horizon must be an integer multiple of flow.delta"),
        ({"kappa": float("nan")}, r"flow.kappa must be finite"),
        ({"dim": 4}, r"flow.dim must be an integer in \[2, 3\], got 4"),
        ({"action_mode": "torque"}, r"flow.action_mode must be one of \['gain', 'vector'\], got 'torque'"),
        ({"observe": ["speed"]}, r"flow.observe\[\] must be one of \['separation', 'relative_velocity'\]"),
        ({"max_separation": 0.1}, r"flow.max_separation must be in \(0.628319, 1e\+06\]"),
        ({"kapa": 0.1}, r"unknown parameter\(s\) \['kapa'\] for flow 'bk'"),
    ],
)
def test_bad_env_parameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SwimmerEnv("bk", **kwargs)


def test_unknown_flow_and_flow_specific_ranges():
    with pytest.raises(ValueError, match=re.escape(f"flow.name must be one of {list(FLOWS)}, got 'kolmogorov'")):
        SwimmerEnv("kolmogorov")
    with pytest.raises(ValueError, match=r"flow.dim must be an integer in \[3, 3\], got 2"):
        flow_config("abc", dim=2)
    with pytest.raises(ValueError, match=r"flow.tau must be in \[0.005, 1e\+06\], got 0.0"):
        flow_config("bk_colored", tau=0.0)
    with pytest.raises(ValueError, match=r"dtype must be one of \['float32', 'float64'\], got 'float16'"):
        SwimmerEnv("abc", dtype="float16")


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (torch.zeros(4, 2), r"action must have shape \(4, 1\), got \(4, 2\)"),
        (torch.zeros(4), r"action must have shape \(4, 1\), got \(4,\)"),
        (torch.full((4, 1), float("nan")), r"action must be finite and within \[-5, 5\]"),
        (torch.full((4, 1), 6.0), r"action must be finite and within \[-5, 5\]"),
    ],
)
def test_bad_actions(action, message):
    env = SwimmerEnv("abc", num_envs=4, seed=0)
    td = env.reset()
    state = {k: v.clone() for k, v in env._state.items()}
    with pytest.raises(ValueError, match=message):
        env.step(td.set("action", action))
    for key, value in env._state.items():  # nothing was computed
        assert torch.equal(value, state[key])
