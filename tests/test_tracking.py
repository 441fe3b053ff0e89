"""``baseline.track``: the self-consistent physicist's update, φ ← φ + rate·(ḡ − φ) per
member, ḡ the mean deterministic gain of its actor over its frames, clipped."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type

from pirl.agents import check_run
from pirl.agents.baselines import PhysicistBaseline
from pirl.schema import compose_config, validate_run


class _FirstComponentGain(nn.Module):
    """The gain of a frame is its observation's first component; only the deterministic
    policy may be asked (the stochastic one would draw from the RNG)."""

    def forward(self, observation: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        assert exploration_type() == ExplorationType.DETERMINISTIC
        return observation[..., :1]


ACTOR = TensorDictModule(_FirstComponentGain(), in_keys=["observation", "time"], out_keys=["action"])


def _physicist(*overrides: str, phis: list[float], rows: int):
    """The run's baseline, a population physicist of one gain per member (``rows`` rows
    each) and the estimator's discount."""
    cfg = compose_config("train", ["baseline.track=true", "baseline.dtilde=null", *overrides])
    flow = validate_run(cfg)
    baseline = check_run(cfg, flow).baseline
    assert isinstance(baseline, PhysicistBaseline)
    gamma = flow.gamma if cfg.loss.gamma is None else float(cfg.loss.gamma)
    return baseline, baseline.stack([baseline.value(gamma, phi=p) for p in phis], rows, gamma), gamma


def _batch(gains: list[list[float]], steps: int = 4) -> TensorDict:
    """A collected batch [rows, steps] whose frames' gains are ``gains`` (one list per member)."""
    per_row = torch.tensor([g for member in gains for g in member])
    observation = torch.stack([per_row, torch.zeros_like(per_row)], -1).unsqueeze(1).expand(-1, steps, -1)
    return TensorDict({"observation": observation, "time": torch.zeros(len(per_row), steps, 1)}, [len(per_row), steps])


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        # rate 1/2: member 0 moves half way to 1.0, member 1 half way down to 0.1
        (["baseline.track_rate=0.5"], [0.8, 0.65]),
        # rate 1 at loss.gamma = 1 (ν = 0): member 1 stops at D̃/2 + margin = 0.25
        ([], [1.0, 0.25]),
        (["baseline.track_margin=0.1"], [1.0, 0.3]),
        # the discounted objective (ν = 0.99 > D̃): any gain ≥ 0 has a bounded value
        (["loss.gamma=null"], [1.0, 0.1]),
    ],
)
def test_each_member_moves_to_its_actor_mean_deterministic_gain_within_the_bounds(overrides, expected):
    baseline, value, _ = _physicist(*overrides, phis=[0.6, 1.2], rows=3)
    baseline.after_update(value, ACTOR, _batch([[0.9, 1.0, 1.1], [0.0, 0.1, 0.2]]), members=2)
    torch.testing.assert_close(value.phi.squeeze(-1), torch.tensor(expected).repeat_interleave(3))
    assert [c["physicist_phi"] for c in baseline.constants(value, members=2)] == pytest.approx(expected)


def test_a_single_run_physicist_tracks_up_to_the_action_bound():
    baseline, _, gamma = _physicist(phis=[0.6], rows=1)
    single = baseline.value(gamma)  # the scalar physicist of one run
    baseline.after_update(single, ACTOR, _batch([[7.0, 9.0]]))
    assert single.phi == 5.0 and baseline.constants(single) == [{"physicist_phi": 5.0}]
