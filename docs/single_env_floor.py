"""What TorchRL's step costs one env, against the flow's numpy loop: ``python docs/single_env_floor.py``.

Env steps per second, measured in turn (best of three rounds, as ``pirl.bench`` does) of
``SwimmerEnv(num_envs=1)`` (20 ``env.step`` after an ``env.reset``, the bench's workload), of
the same env whose ``_step`` and ``_reset`` return a prebuilt tensordict (TorchRL's
``step``/``reset`` with no physics: the ceiling of any env through them), of the gymnasium
single env and of the flow's numpy loop (``Flow.numpy_stepper``, the bench's baseline).
"""

import json

import torch

from pirl.bench import _rates, env_workload, gym_single_env_workload, numpy_workload
from pirl.envs.swimmer import SwimmerEnv
from pirl.physics.flows import FLOWS


class NoPhysics(SwimmerEnv):
    """A SwimmerEnv of one whose step and reset return what they returned first."""

    def _step(self, tensordict):
        return self._step_out.clone(False)

    def _reset(self, tensordict=None, **kwargs):
        return self._reset_out.clone(False)


def no_physics_workload(name: str):
    env = SwimmerEnv(name, num_envs=1, seed=0)
    reset = env.reset()
    step = env._step(reset.clone().set("action", torch.ones(1, 1)))
    floor = NoPhysics(name, num_envs=1, seed=0)
    floor._step_out, floor._reset_out = step, env._reset()
    td = floor.reset().set("action", torch.ones(1, 1))

    def run() -> None:
        floor.reset()
        for _ in range(20):
            floor.step(td)

    return run, 20


def main() -> None:
    torch.set_num_threads(1)
    result = {}
    for name in ("bk_colored", "abc"):
        n_substeps = SwimmerEnv(name).config.n_substeps
        workloads = {
            "swimmer_env_1": env_workload(name, 1),
            "torchrl_no_physics": no_physics_workload(name),
            "gym": gym_single_env_workload(FLOWS[name].gym_id),
            "numpy": numpy_workload(name),
        }
        rates = _rates(workloads, 0.5)
        steps = {k: v / (n_substeps if k in ("swimmer_env_1", "numpy") else 1) for k, v in rates.items()}
        result[name] = {k: round(v) for k, v in steps.items()} | {
            f"{k}_over_numpy": round(v / steps["numpy"], 3) for k, v in steps.items() if k != "numpy"
        }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
