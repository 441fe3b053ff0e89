"""The swarm env's throughput in :mod:`pirl.bench`: Euler–Maruyama substeps per second per
particle of :class:`~pirl.envs.swarm.SwarmEnv` against :class:`~pirl.envs.swimmer.SwimmerEnv`
stepping as many pairs, the two measured in turn in each round."""

from __future__ import annotations

import torch

from pirl.bench import Workload, _rates, env_workload, synchronized
from pirl.envs.swarm import SwarmEnv
from pirl.physics.flows import FLOWS

#: The swarm of the benchmark: M swimmers, and the swarms in a batch.
SWARM = (8, 4096)


def swarm_workload(name: str, swimmers: int, num_envs: int, device: torch.device | str = "cpu") -> Workload:
    """20 steps of ``SwarmEnv.step`` with the gains (1, 1) after a reset, and their substeps
    per particle (summed over the swarms and their swimmers)."""
    env = SwarmEnv(name, swimmers=swimmers, num_envs=num_envs, seed=0, device=device)
    td = env.reset()
    td["agents", "action"] = torch.ones(num_envs, swimmers, env.flow.action_dim, device=env.device)
    steps = 20

    def run() -> None:
        env.reset()
        for _ in range(steps):
            env.step(td)

    return synchronized(run, env.device), steps * num_envs * swimmers * env.config.n_substeps


def bench_swarm(flows=None, swarm: tuple[int, int] = SWARM, min_time: float = 0.5) -> dict:
    """For each flow: the swarm's substeps per second per particle at ``swarm`` = (M, N),
    SwimmerEnv's at M·N envs, and their ratio (pair / swarm)."""
    swimmers, num_envs = swarm
    result = {"swimmers": swimmers, "num_envs": num_envs, "flows": {}}
    for name in FLOWS if flows is None else flows:
        rates = _rates(
            {"swarm": swarm_workload(name, swimmers, num_envs), "pair": env_workload(name, swimmers * num_envs)},
            min_time,
        )
        result["flows"][name] = {
            "swarm_substeps_per_particle_per_s": rates["swarm"],
            "pair_substeps_per_s": rates["pair"],
            "pair_over_swarm": rates["pair"] / rates["swarm"],
        }
    return result


def format_swarm(result: dict) -> str:
    """One line per flow: the swarm's rate per particle against SwimmerEnv's."""
    m, n = result["swimmers"], result["num_envs"]
    return "\n".join(
        f"swarm {name} (M = {m}, {n} swarms): {r['swarm_substeps_per_particle_per_s']:.3g} substeps/s per particle, "
        f"SwimmerEnv @{m * n} {r['pair_substeps_per_s']:.3g}: {r['pair_over_swarm']:.2f}× the swarm's"
        for name, r in result["flows"].items()
    )
