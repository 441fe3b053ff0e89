"""Monte-Carlo checks of docs/swarm.md on ``SwarmEnv("bk")``: the three mode moments, the
per-agent physicist (its cross term included) and the team optimum's cost, each against its
closed form (tests/test_swarm_theory.py runs them smaller).

    python docs/swarm_checks.py            # prints the table of docs/swarm.md

Every statistic is a mean over independent swarms of a residual u whose conditional mean
given the start is 0 (the closed forms are linear in the start's quadratic forms, so each
swarm is compared with its own prediction): MC is the mean of the simulated part, closed
the mean of the predicted part, SE = std(u)/√N and z = mean(u)/SE.
"""

from __future__ import annotations

import argparse
import logging
import math

import torch

from pirl.envs.swarm import SwarmEnv
from pirl.modules.swarm import SwarmOptimal, SwarmPhysicistValue, SwarmPrescribed, swarm_modes
from pirl.physics import swarm_theory, theory
from pirl.physics.swarm import mode_diffusivities

logger = logging.getLogger("swarm_checks")


def _row(check: str, env: SwarmEnv, t: float, simulated: torch.Tensor, predicted: torch.Tensor) -> dict:
    u = simulated - predicted
    se = u.std().item() / math.sqrt(u.numel())
    return {
        "check": check,
        "M": env.swimmers,
        "cohesion": env.swarm.cohesion,
        "t": t,
        "mc": simulated.mean().item(),
        "se": se,
        "closed": predicted.mean().item(),
        "z": u.mean().item() / se,
    }


def _rollout(env: SwarmEnv, policy) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The agents' observations at k = 0…K [N, K+1, M, w], the rewards [N, K, M] and the
    rollout's first tensordict [N] (one episode of every swarm, K = T/Δ steps)."""
    rollout = env.rollout(env.config.n_steps, policy, break_when_any_done=False)
    observations = torch.cat([rollout["agents", "observation"][:, :1], rollout["next", "agents", "observation"]], 1)
    return observations, rollout["next", "agents", "reward"].squeeze(-1), rollout[:, 0]


def _forms(observation: torch.Tensor, d: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """|s̄|² [...], |r_i|² [..., M] and s̄·r_i [..., M] of observations [..., M, w]."""
    mean, relative = swarm_modes(observation, d)
    return mean.square().sum(-1).squeeze(-1), relative.square().sum(-1), (mean * relative).sum(-1)


def _env(swimmers: int, cohesion: float, num_envs: int, seed: int, horizon: float) -> SwarmEnv:
    return SwarmEnv(
        "bk",
        swimmers=swimmers,
        cohesion=cohesion,
        num_envs=num_envs,
        seed=seed,
        dtype=torch.float64,
        horizon=horizon,
    )


def prescribed_checks(
    swimmers: int, cohesion: float, gains: tuple[float, float], num_envs: int, seed: int, horizon: float, times
) -> list[dict]:
    """Under the constant gains: E|s̄|², the swimmers' mean E|r_i|² and E[s̄·r_i · s̄·r_i(0)]
    at ``times`` against :func:`~pirl.physics.swarm_theory.swarm_moments` from each swarm's
    start; the discounted return over the swimmers against the physicist's mean value, and
    per swimmer projected on s̄·r_i(0) (the cross term's share)."""
    env = _env(swimmers, cohesion, num_envs, seed, horizon)
    flow, d = env.config, env.config.dim
    dtilde = theory.dtilde(flow.D, d)
    kappa = mode_diffusivities(env.flow.separation_diffusivity, env.swarm)
    observations, rewards, first = _rollout(env, SwarmPrescribed.from_env(env, gains))
    mean2, relative2, cross = _forms(observations, d)
    rows = []
    for t in times:
        k = round(t / flow.delta)
        predicted = swarm_theory.swarm_moments(t, mean2[:, 0], relative2[:, 0], cross[:, 0], gains, kappa, dtilde, d)
        rows.append(_row("E abs(s_mean)^2", env, t, mean2[:, k], predicted[0]))
        rows.append(_row("E abs(r_i)^2", env, t, relative2[:, k].mean(-1), predicted[1].mean(-1)))
        x0 = cross[:, 0]
        rows.append(
            _row("E s_mean.r_i x s_mean.r_i(0)", env, t, (x0 * cross[:, k]).mean(-1), (x0 * predicted[2]).mean(-1))
        )
    physicist = SwarmPhysicistValue.from_env(env, phi=gains)
    value = physicist(first.clone())["agents", "state_value"].squeeze(-1)  # [N, M]
    discount = physicist.gamma ** torch.arange(rewards.shape[1], dtype=rewards.dtype)
    returns = (rewards * discount.unsqueeze(-1)).sum(1)  # [N, M]
    rows.append(_row("return, mean over swimmers", env, 0.0, returns.mean(-1), value.mean(-1)))
    rows.append(
        _row("return x s_mean.r_i(0)", env, 0.0, (cross[:, 0] * returns).mean(-1), (cross[:, 0] * value).mean(-1))
    )
    return rows


def optimum_check(swimmers: int, cohesion: float, num_envs: int, seed: int, horizon: float) -> dict:
    """The team optimum's discounted return, the mean over swimmers, against −J*(T) of
    :func:`~pirl.physics.swarm_theory.optimal_cost_to_go` at each swarm's start."""
    env = _env(swimmers, cohesion, num_envs, seed, horizon)
    flow, d = env.config, env.config.dim
    kappa = mode_diffusivities(env.flow.separation_diffusivity, env.swarm)
    observations, rewards, _ = _rollout(env, SwarmOptimal.from_env(env))
    mean2, relative2, _ = _forms(observations[:, 0], d)
    discount = math.exp(-flow.nu * flow.delta) ** torch.arange(rewards.shape[1], dtype=rewards.dtype)
    returns = (rewards * discount.unsqueeze(-1)).sum(1).mean(-1)
    dtilde = theory.dtilde(flow.D, d)
    cost = swarm_theory.optimal_cost_to_go(
        flow.horizon, mean2, relative2.mean(-1), flow.beta, cohesion, kappa, flow.nu, dtilde, d
    )
    return _row("optimum's return, mean over swimmers", env, 0.0, returns, -cost)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, default=16384)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    horizon, flow = 2.0, SwarmEnv("bk").config
    rows = prescribed_checks(4, 1.0, (0.3, 1.2), args.envs, args.seed, horizon, (0.5, 1.0, 2.0))
    for swimmers, cohesion in ((1, 0.0), (4, 0.0), (4, 1.0), (8, 0.1)):
        rows.append(optimum_check(swimmers, cohesion, args.envs, args.seed, horizon))
    lines = [
        f"SwarmEnv('bk', dtype=float64, horizon={horizon}), D = {flow.D}, beta = {flow.beta}, kappa = {flow.kappa}, "
        f"nu = {flow.nu}, {args.envs} swarms, seed {args.seed}; prescribed gains (phi_par, phi_perp) = (0.3, 1.2)",
        "",
        "| check | M | λ | t | MC ± SE | closed form | z |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['check']} | {r['M']} | {r['cohesion']:g} | {r['t']:g} | {r['mc']:.6g} ± {r['se']:.2g} "
            f"| {r['closed']:.6g} | {r['z']:+.2f} |"
        )
    logger.info("\n".join(lines))


if __name__ == "__main__":
    main()
