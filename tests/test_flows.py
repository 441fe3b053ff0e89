"""Every registered flow: what the rest of pirl reads of it, and its batched torch stepper
against its scalar step (``Flow.scalar_step``, what a single env runs), two
implementations of the same SDE that share only the normals."""

from pathlib import Path

import pytest
import torch

from pirl.physics.flows import FLOW_CONFIGS, FLOWS, flow_config, make_flow
from pirl.physics.flows.advected import AdvectedPair

CONF = Path(__file__).resolve().parent.parent / "conf" / "flow"


@pytest.mark.parametrize("name", FLOWS)
def test_a_flow_names_its_config_gym_id_and_yaml(name):
    flow = FLOWS[name]
    assert flow.config_class is FLOW_CONFIGS[name] and flow_config(name).name == name
    assert flow.gym_id.startswith("pirl/") and flow.gym_id.endswith("-v0")
    assert (CONF / f"{name}.yaml").is_file()
    assert len({f.gym_id for f in FLOWS.values()}) == len(FLOWS)


@pytest.mark.parametrize("name", FLOWS)
def test_separation_diffusivity_is_kappa_or_twice_it(name):
    flow = make_flow(name, kappa=0.003)
    expected = 2 * 0.003 if issubclass(FLOWS[name], AdvectedPair) else 0.003
    assert flow.separation_diffusivity == expected


@pytest.mark.parametrize("name", FLOWS)
@pytest.mark.parametrize("action_mode", ["gain", "vector"])
def test_the_torch_stepper_is_the_numpy_stepper(name, action_mode):
    """Six steps of eight envs in float64 from one start, the same normals fed to both:
    the states and the costs agree to float64 rounding."""
    flow = make_flow(name, action_mode=action_mode, kappa=0.01)
    n = 8
    g = torch.Generator().manual_seed(1)
    state = flow.initial_state(n, g, dtype=torch.float64)
    steppers = [flow.numpy_stepper({key: value[..., i].numpy() for key, value in state.items()}) for i in range(n)]
    for step in range(6):
        action = torch.rand((n, flow.action_dim), generator=g, dtype=torch.float64) * 4 - 1
        replay = torch.Generator().manual_seed(100 + step)
        state, cost = flow.step(state, action, replay)
        noise = flow._noise.numpy()  # the step's normals, as drawn
        for i, numpy_step in enumerate(steppers):
            assert numpy_step(action[i].numpy(), noise[..., i]) == pytest.approx(cost[i].item(), rel=1e-12)
    for key, value in state.items():
        torch.testing.assert_close(
            torch.tensor([numpy_step.state[key] for numpy_step in steppers], dtype=torch.float64),
            value.movedim(-1, 0),
            rtol=1e-12,
            atol=1e-15,
        )
