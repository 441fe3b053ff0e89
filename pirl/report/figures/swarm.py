"""Figs. swarm_cost and swarm_abc: a swimmer's return against the size of its swarm, from the
swarm table's jobs, and one swarm's trajectories in the ABC flow under prescribed control."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure as MplFigure

from pirl.envs.swarm import SwarmEnv
from pirl.io import save_png
from pirl.physics.swarm_theory import flow_stationary_gains
from pirl.report.cache import cache_key, cached
from pirl.report.figures.common import SEED, Figure
from pirl.report.plan import Plan
from pirl.report.results import Loaded
from pirl.report.swarm import _metric, swarm_methods

#: The swarm of Fig. swarm_abc: M swimmers, the cohesion λ.
ABC_SWARM = {"swimmers": 8, "cohesion": 0.1}
_STYLES = {0.0: "-", 0.1: "--", 1.0: ":"}


def make_swarm_cost(out_dir: Path, plan: Plan, loaded: Loaded) -> Figure | None:
    """Fig. swarm_cost: per flow, each swarm method's discounted return per swimmer against M,
    one line per cohesion λ (mean ± SE over seeds); None without swarm methods."""
    methods = swarm_methods(plan)
    flows = list(dict.fromkeys(f for m in methods for f in plan.method_flows(m)))
    if not flows:
        return None
    specs = plan.cfg.experiment.methods
    fig = MplFigure(figsize=(4.2 * len(flows), 3.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(flows)))
    colors = {m: f"C{i}" for i, m in enumerate(methods)}
    for ax, flow in zip(axes, flows, strict=True):
        for m in methods:
            lines: dict[float, list[tuple[int, dict]]] = {}
            for (f, point), runs in loaded[m].items():
                found = _metric(runs, "return_discounted")
                if f == flow and isinstance(point, tuple) and found is not None:
                    p = dict(point)
                    lines.setdefault(float(p.get("swarm.cohesion", 0.0)), []).append((p["swarm.swimmers"], found))
            for cohesion, cells in sorted(lines.items()):
                cells.sort(key=lambda mc: mc[0])
                x = [mc[0] for mc in cells]
                y, err = [c["mean"] for _, c in cells], [np.nan_to_num(c["se"]) for _, c in cells]
                ax.errorbar(
                    x,
                    y,
                    yerr=err,
                    color=colors[m],
                    ls=_STYLES.get(cohesion, "-."),
                    marker="o",
                    ms=3,
                    capsize=2,
                    label=f"{specs[m].label}, λ = {cohesion:g}",
                )
        ax.set(xscale="log", xlabel="swimmers M", ylabel="discounted return per swimmer", title=flow)
        ax.set_xscale("log", base=2)
    axes[0].legend(fontsize=6)
    png = save_png(fig, out_dir / "swarm_cost.png")
    caption = (
        "The discounted return per swimmer (`return_discounted`, Σ γ^k r_k averaged over the swarm's swimmers: "
        "the objective the team optimum solves and the learners train for; mean ± SE over seeds) against the "
        "swarm's size M, for each swarm method and cohesion weight λ, on each flow of the swarm table (which "
        "has the numbers in the paper's metric, the regrets, and at λ = 0, where each swimmer is the single "
        "swimmer's problem whatever M, their largest distance from M = 1 in SE)."
    )
    return Figure("swarm_cost", png, caption)


def abc_trajectories(seed: int = SEED) -> dict[str, np.ndarray]:
    """One episode of :data:`ABC_SWARM` in the ABC flow under prescribed control at the
    stationary optimal gains of the physicist's D̃: the target's path x_0(t) (unwrapped
    from the periodic cell) [K+1, 3] and the swimmers' x_i = x_0 − s_i [K+1, M, 3]."""
    env = SwarmEnv("abc", **ABC_SWARM, num_envs=1, seed=seed, dtype="float64")
    cfg = env.config
    gains = torch.tensor(flow_stationary_gains(cfg, ABC_SWARM["cohesion"]))
    action = gains.to(torch.float64).expand(1, env.swimmers, 2)
    env.reset()
    target, separations = [], []
    for step in range(cfg.n_steps + 1):
        target.append(env._state["passive"][:, 0, 0].numpy().copy())
        separations.append(env.flow.separation(env._state)[0].numpy().copy())
        if step < cfg.n_steps:
            env.advance(action)
    x0 = np.unwrap(np.stack(target), axis=0, period=2 * np.pi)
    return {"target": x0, "swimmers": x0[:, None, :] - np.stack(separations), "gains": gains.numpy()}


def make_swarm_abc(out_dir: Path) -> Figure:
    """Fig. swarm_abc: :func:`abc_trajectories`, cached, in 3-D and as |s_i|(t)."""
    key = cache_key(swarm=ABC_SWARM, seed=SEED)
    data = cached(out_dir / "data" / "swarm_abc.npz", key, abc_trajectories)
    target, swimmers, gains = data["target"], data["swimmers"], data["gains"]
    fig = MplFigure(figsize=(10, 4.2), layout="constrained")
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for i in range(swimmers.shape[1]):
        ax.plot(*swimmers[:, i].T, lw=0.7, color=f"C{i % 10}")
    ax.plot(*target.T, color="k", lw=2, label="target $x_0$")
    ax.set(xlabel="x", ylabel="y", zlabel="z", title=f"M = {swimmers.shape[1]}, λ = {ABC_SWARM['cohesion']:g}")
    ax.legend(fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    t = np.arange(target.shape[0]) * 0.05
    distance = np.linalg.norm(target[:, None, :] - swimmers, axis=-1)
    for i in range(distance.shape[1]):
        ax2.plot(t, distance[:, i], lw=0.7, color=f"C{i % 10}")
    ax2.plot(t, np.linalg.norm((target[:, None, :] - swimmers).mean(1), axis=-1), "k", lw=2, label="|s̄|")
    ax2.set(xlabel="t", ylabel="|s_i|", yscale="log")
    ax2.legend(fontsize=8)
    png = save_png(fig, out_dir / "swarm_abc.png")
    caption = (
        f"One swarm of M = {swimmers.shape[1]} swimmers after one target in the ABC flow (seed {SEED}), cohesion "
        f"λ = {ABC_SWARM['cohesion']:g}, under prescribed control at the stationary optimal gains of the "
        f"physicist's D̃ = 1.0: φ_∥ = φ*(β) = {gains[0]:.3f} on the mean separation and φ_⊥ = φ*(β + λ) = "
        f"{gains[1]:.3f} on each swimmer's offset from it. Left: the paths (the target's black, unwrapped from "
        "the periodic cell); right: each swimmer's distance to the target and that of the swarm's centre |s̄|."
    )
    return Figure("swarm_abc", png, caption)
