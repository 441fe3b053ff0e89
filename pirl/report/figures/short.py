r"""Fig. short: the average return over horizons t ≤ T of trained actor-physicists and of
prescribed control at their physicists' gains, and their paired difference.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as MplFigure

from pirl.agents.baselines import flow_optimal_gain
from pirl.io import save_png
from pirl.report.figures.common import Figure, figure_sizes
from pirl.report.runs import job_rollouts
from pirl.stats import mean_se_along


def make_short(out_dir: Path, *, quick: bool, jobs: Mapping[float, Path]) -> Figure:
    """Fig. short: the average return over horizons t ≤ T of the trained actor-physicist
    and of prescribed control at the same φ, for the jobs ``jobs[φ]`` (one φ near the
    flow's φ*, drawn solid, and suboptimal ones, dashed)."""
    curves = {}
    for phi, job in jobs.items():
        rollouts, flow, _ = job_rollouts(out_dir, job, phi, figure_sizes(quick).episodes, ("AP", "PC"))
        curves[phi] = {label: r["reward"].cumsum(-1) for label, r in rollouts.items()}
    phi_star = flow_optimal_gain(flow)
    order = sorted(curves, key=lambda phi: abs(phi - phi_star))
    styles = {phi: ("-", "--", ":", "-.")[i % 4] for i, phi in enumerate(order)}
    t = np.arange(1, flow.n_steps + 1) * flow.delta
    fig = MplFigure(figsize=(10, 4.2), layout="constrained")
    ax, ax_diff = fig.subplots(1, 2)
    parts = []
    marks = [round(h / flow.delta) for h in (1.0, 2.5, 5.0) if h < flow.horizon] + [flow.n_steps]
    for phi in order:
        ap, pc = curves[phi]["AP"], curves[phi]["PC"]
        ax.plot(t, ap.mean(0), styles[phi], color="tab:blue", label=f"actor-physicist, φ = {phi:g}")
        ax.plot(t, pc.mean(0), styles[phi], color="tab:red", label=f"prescribed control, φ = {phi:g}")
        diff = ap - pc
        mean, se = mean_se_along(diff)
        ax_diff.plot(t, mean, styles[phi], color="k", label=f"φ = {phi:g}")
        ax_diff.fill_between(t, mean - 2 * se, mean + 2 * se, color="0.6", alpha=0.3)
        ahead = ", ".join(f"t = {t[k - 1]:g}: {mean[k - 1]:+.4f} ± {se[k - 1]:.4f}" for k in marks)
        parts.append(f"φ = {phi:g}{' (φ*)' if phi == order[0] else ''}: {ahead}")
    ax.set(xlabel="horizon t", ylabel=r"average return $\mathcal{G}_\pi(t) = E\sum_{k<t/\Delta} r_k$")
    ax_diff.axhline(0, color="0.5", lw=0.8)
    ax_diff.set(xlabel="horizon t", ylabel=r"$\mathcal{G}_{AP}(t) - \mathcal{G}_{PC}(t)$ (± 2 SE)")
    ax.legend(fontsize=8)
    ax_diff.legend(fontsize=8)
    png = save_png(fig, out_dir / "short.png")
    episodes = len(next(iter(curves.values()))["AP"])
    caption = (
        f"Average return over shorter horizons on {flow.name}: (left) 𝒢_π(t), the mean return collected up to the "
        f"horizon t ≤ T over {episodes:,} episodes, for the trained actor-physicist (blue) and prescribed control "
        f"(red) at the gain of its physicist, φ near the flow's φ* = {phi_star:.3g} (solid) and suboptimal "
        f"(dashed); (right) the paired difference AP − PC (same noise) with ± 2 standard errors. The horizon is "
        f"shortened by truncating the T = {flow.horizon:g} episodes, as for the paper's time-blind actor (ours "
        f"observes the time to go of T). AP − PC — {'; '.join(parts)}. The paper finds the "
        f"trained agent ahead of its baseline over short horizons even at φ*, where PC wins at T."
    )
    return Figure("short", png, caption)
