r"""Fig. return: the distributions of the return of a trained actor-physicist, of
prescribed control and of the hybrid at the same gain, in the same noise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as MplFigure

from pirl.io import save_png
from pirl.report.figures.common import Figure, figure_sizes
from pirl.report.runs import job_rollouts
from pirl.stats import mean_se


def _describe(returns: np.ndarray) -> str:
    """``mean ± SE, median`` of a sample of returns."""
    mean, se = mean_se(returns)
    return f"mean {mean:.4f} ± {se:.4f}, median {np.median(returns):.4f}"


def make_return(out_dir: Path, *, quick: bool, job: Path, phi: float | None = None) -> Figure:
    """Fig. return: the distributions of the return of the actor-physicist of ``job``
    (an ``agent=a2c baseline=physicist`` run directory), of prescribed control and of
    the hybrid at the gain φ (default: the job's physicist's), with mean and median."""
    rollouts, flow, phi = job_rollouts(out_dir, job, phi, figure_sizes(quick).episodes, ("AP", "PC", "hybrid"))
    returns = {label: r["reward"].sum(-1) for label, r in rollouts.items()}
    names = {"AP": "actor-physicist", "PC": f"prescribed control, φ = {phi:g}", "hybrid": "hybrid"}
    cost = np.concatenate([-r for r in returns.values()])
    edges = np.geomspace(cost.min(), cost.max(), 50)
    fig = MplFigure(figsize=(6, 8), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    colours = ("tab:blue", "tab:red", "tab:purple")
    for ax, letter, label, colour in zip(axes, "abc", returns, colours, strict=True):
        r = returns[label]
        ax.hist(-r, bins=edges, color=colour, alpha=0.6, label=names[label])
        ax.axvline(-r.mean(), color="k", ls="-", lw=1.2, label=f"mean {r.mean():.3f}")
        ax.axvline(-np.median(r), color="k", ls="--", lw=1.2, label=f"median {np.median(r):.3f}")
        ax.set(xscale="log", ylabel="episodes", title=f"({letter}) {names[label]}")
        ax.legend(fontsize=8)
    axes[-1].set_xlabel(r"cost $-G = -\sum_k r_k$ (log scale)")
    png = save_png(fig, out_dir / "return.png")
    discounted = {
        label: (r["reward"] * flow.gamma ** np.arange(r["reward"].shape[1])).sum(-1).mean()
        for label, r in rollouts.items()
    }
    wins = (returns["AP"] > returns["PC"]).mean()
    caption = (
        f"Distributions of the return G = Σ_k r_k (the paper's Table II metric; its caption writes γ^k) over "
        f"{len(returns['AP']):,} evaluation episodes on {flow.name} at φ = {phi:g}, drawn as the cost −G on a log "
        f"scale, for (a) the trained actor-physicist, (b) prescribed control at φ and (c) the hybrid (the actor, "
        f"falling back to φ while the mean physicist advantage of the last steps is below the threshold); solid: "
        f"mean, dashed: median. Every policy sees the same noise (same env seed). AP: {_describe(returns['AP'])}; "
        f"PC: {_describe(returns['PC'])}; hybrid: {_describe(returns['hybrid'])} (discounted Σ γ^k r_k: "
        f"{discounted['AP']:.4f}, {discounted['PC']:.4f}, {discounted['hybrid']:.4f}). The actor-physicist beats "
        f"prescribed control in {wins:.0%} of the paired episodes. In the paper (ABC, φ = 1.1) the AP's mean is "
        f"below PC's (−0.36321 vs −0.32381) because of rare large failures while its median is above, and the "
        f"hybrid improves on the AP."
    )
    return Figure("return", png, caption)
