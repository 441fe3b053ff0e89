"""Monte-Carlo checks of docs/swarm.md on ``SwarmEnv("bk")``: the three mode moments, the
per-agent physicist (its cross term included) and the team optimum's cost, each against its
closed form and against the Euler–Maruyama scheme's own expectation (tests/test_swarm_theory.py
runs them smaller).

    python docs/swarm_checks.py            # prints the table of docs/swarm.md

Every statistic is a mean over independent swarms of a quantity whose conditional mean given
the start is linear in the start's quadratic forms, so each swarm is compared with its own
prediction: MC is the mean of the simulated part, SE = std(simulated − predicted)/√N, and z
= mean(simulated − predicted)/SE, for the prediction of the closed form (continuous time)
and for that of the scheme (exact for the simulator: its moment recursion per substep).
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


def _row(check: str, env: SwarmEnv, t: float, simulated: torch.Tensor, closed: torch.Tensor, scheme: torch.Tensor):
    row = {"check": check, "M": env.swimmers, "cohesion": env.swarm.cohesion, "t": t, "mc": simulated.mean().item()}
    for name, predicted in (("closed", closed), ("scheme", scheme)):
        u = simulated - predicted
        se = u.std().item() / math.sqrt(u.numel())
        row |= {name: predicted.mean().item(), f"z_{name}": u.mean().item() / se}
        row.setdefault("se", se)
    return row


def _env(swimmers: int, cohesion: float, num_envs: int, seed: int, horizon: float) -> SwarmEnv:
    return SwarmEnv(
        "bk", swimmers=swimmers, cohesion=cohesion, num_envs=num_envs, seed=seed, dtype=torch.float64, horizon=horizon
    )


def _rollout(env: SwarmEnv, policy) -> tuple[tuple[torch.Tensor, ...], torch.Tensor, torch.Tensor]:
    """The forms (|s̄|² [N, K+1], |r_i|² and s̄·r_i [N, K+1, M]) at k = 0…K, the discounted
    returns [N, M] and the rollout's first tensordict [N] (one episode, K = T/Δ steps)."""
    cfg = env.config
    rollout = env.rollout(cfg.n_steps, policy, break_when_any_done=False)
    observation = torch.cat([rollout["agents", "observation"][:, :1], rollout["next", "agents", "observation"]], 1)
    mean, relative = swarm_modes(observation, cfg.dim)
    forms = mean.square().sum(-1).squeeze(-1), relative.square().sum(-1), (mean * relative).sum(-1)
    discount = cfg.gamma ** torch.arange(cfg.n_steps, dtype=torch.float64)
    returns = (rollout["next", "agents", "reward"].squeeze(-1) * discount.unsqueeze(-1)).sum(1)
    return forms, returns, rollout[:, 0]


def scheme_expectations(env: SwarmEnv, gains: list[tuple[float, float]]) -> tuple[list, list, list, float]:
    r"""The simulator's own expectations under the gains (φ_∥, φ_⊥) of each step (held over
    its substeps, the force recomputed at each): per substep of length dt the forms
    (|s̄|², |r_i|², s̄·r_i) map to ((1−φ_∥dt)² + D̃dt, (1−φ_⊥dt)² + D̃dt,
    (1−φ_∥dt)(1−φ_⊥dt) + D̃dt) times themselves plus (dκ_∥dt, dκ_⊥dt, 0), and the cost is
    the right-endpoint sum Σ dt e^{−ν t_n} c_i(t_n). Returns, per form, the factor A_k and
    offset b_k of E[form(kΔ)] = A_k form(0) + b_k (k = 0…K), and the expected discounted
    cost Σ_f B_f form_f(0) + C."""
    cfg, d = env.config, env.config.dim
    dtilde, dt, (beta, cohesion) = theory.dtilde(cfg.D, d), cfg.dt, (cfg.beta, env.swarm.cohesion)
    kappa_par, kappa_perp = mode_diffusivities(env.flow.separation_diffusivity, env.swarm)
    A, b, B, C = [1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.0
    factors_at, offsets_at = [tuple(A)], [tuple(b)]
    for k, (p, q) in enumerate(gains):
        factors = (
            (1 - p * dt) ** 2 + dtilde * dt,
            (1 - q * dt) ** 2 + dtilde * dt,
            (1 - p * dt) * (1 - q * dt) + dtilde * dt,
        )
        noises = (d * kappa_par * dt, d * kappa_perp * dt, 0.0)
        weights = (beta + p * p, beta + cohesion + q * q, 2 * (beta + p * q))
        for j in range(cfg.n_substeps):
            A = [a * f for a, f in zip(A, factors, strict=True)]
            b = [o * f + n for o, f, n in zip(b, factors, noises, strict=True)]
            c = dt * math.exp(-cfg.nu * (k * cfg.n_substeps + j + 1) * dt)
            B = [x + c * w * a for x, w, a in zip(B, weights, A, strict=True)]
            C += c * sum(w * o for w, o in zip(weights, b, strict=True))
        factors_at.append(tuple(A))
        offsets_at.append(tuple(b))
    return factors_at, offsets_at, B, C


def prescribed_checks(
    swimmers: int, cohesion: float, gains: tuple[float, float], num_envs: int, seed: int, horizon: float, times
) -> list[dict]:
    """Under the constant gains: E|s̄|², the swimmers' mean E|r_i|² and E[s̄·r_i · s̄·r_i(0)]
    at ``times`` against :func:`~pirl.physics.swarm_theory.swarm_moments` from each swarm's
    start; the discounted return over the swimmers against the physicist's mean value, and
    per swimmer projected on s̄·r_i(0) (the cross term's share)."""
    env = _env(swimmers, cohesion, num_envs, seed, horizon)
    cfg, d = env.config, env.config.dim
    dtilde, kappa = theory.dtilde(cfg.D, d), mode_diffusivities(env.flow.separation_diffusivity, env.swarm)
    (mean2, relative2, cross), returns, first = _rollout(env, SwarmPrescribed.from_env(env, gains))
    factors, offsets, B, C = scheme_expectations(env, [gains] * cfg.n_steps)
    x0 = cross[:, 0]
    rows = []
    for t in times:
        k = round(t / cfg.delta)
        closed = swarm_theory.swarm_moments(t, mean2[:, 0], relative2[:, 0], x0, gains, kappa, dtilde, d)
        scheme = [a * m[:, 0] + o for a, o, m in zip(factors[k], offsets[k], (mean2, relative2, cross), strict=True)]
        rows.append(_row("E abs(s_mean)^2", env, t, mean2[:, k], closed[0], scheme[0]))
        rows.append(_row("E abs(r_i)^2", env, t, relative2[:, k].mean(-1), closed[1].mean(-1), scheme[1].mean(-1)))
        rows.append(
            _row(
                "E s_mean.r_i x s_mean.r_i(0)",
                env,
                t,
                (x0 * cross[:, k]).mean(-1),
                (x0 * closed[2]).mean(-1),
                (x0 * scheme[2]).mean(-1),
            )
        )
    value = SwarmPhysicistValue.from_env(env, phi=gains)(first.clone())["agents", "state_value"].squeeze(-1)
    scheme = -(B[0] * mean2[:, :1] + B[1] * relative2[:, 0] + B[2] * x0 + C)  # [N, M] (B[2] holds the 2)
    rows.append(_row("return, mean over swimmers", env, 0.0, returns.mean(-1), value.mean(-1), scheme.mean(-1)))
    rows.append(
        _row(
            "return x s_mean.r_i(0)",
            env,
            0.0,
            (x0 * returns).mean(-1),
            (x0 * value).mean(-1),
            (x0 * scheme).mean(-1),
        )
    )
    return rows


def optimum_check(swimmers: int, cohesion: float, num_envs: int, seed: int, horizon: float) -> dict:
    """The team optimum's discounted return, the mean over swimmers, against −J*(T) of
    :func:`~pirl.physics.swarm_theory.optimal_cost_to_go` at each swarm's start (and the
    scheme's expectation under the policy's gains, those at each step's start)."""
    env = _env(swimmers, cohesion, num_envs, seed, horizon)
    cfg, d = env.config, env.config.dim
    dtilde, kappa = theory.dtilde(cfg.D, d), mode_diffusivities(env.flow.separation_diffusivity, env.swarm)
    (mean2, relative2, _), returns, _ = _rollout(env, SwarmOptimal.from_env(env))
    mean2, relative2 = mean2[:, 0], relative2[:, 0].mean(-1)
    tau = cfg.horizon - cfg.delta * torch.arange(cfg.n_steps, dtype=torch.float64)
    gains = torch.stack(swarm_theory.optimal_gains(tau, cfg.beta, cohesion, cfg.nu, dtilde), -1)
    _, _, B, C = scheme_expectations(env, gains.tolist())
    closed = -swarm_theory.optimal_cost_to_go(
        cfg.horizon, mean2, relative2, cfg.beta, cohesion, kappa, cfg.nu, dtilde, d
    )
    return _row(
        "optimum's return, mean over swimmers",
        env,
        0.0,
        returns.mean(-1),
        closed,
        -(B[0] * mean2 + B[1] * relative2 + C),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, default=16384)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    horizon, gains, cfg = 2.0, (0.3, 1.2), SwarmEnv("bk").config
    rows = prescribed_checks(4, 1.0, gains, args.envs, args.seed, horizon, (0.5, 1.0, 2.0))
    for swimmers, cohesion in ((1, 0.0), (4, 0.0), (4, 1.0), (8, 0.1)):
        rows.append(optimum_check(swimmers, cohesion, args.envs, args.seed, horizon))
    lines = [
        f"SwarmEnv('bk', dtype=float64, horizon={horizon}): D = {cfg.D}, beta = {cfg.beta}, kappa = {cfg.kappa}, "
        f"nu = {cfg.nu}, dt = {cfg.dt}; {args.envs} swarms, seed {args.seed}; prescribed gains {gains}",
        "",
        "| check | M | λ | t | MC ± SE | closed form | z | scheme | z | (closed − scheme)/closed |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['check']} | {r['M']} | {r['cohesion']:g} | {r['t']:g} | {r['mc']:.6g} ± {r['se']:.2g} "
            f"| {r['closed']:.6g} | {r['z_closed']:+.2f} | {r['scheme']:.6g} | {r['z_scheme']:+.2f} "
            f"| {(r['closed'] - r['scheme']) / abs(r['closed']):+.2%} |"
        )
    logger.info("\n".join(lines))


if __name__ == "__main__":
    main()
