r"""Fig. ap_paper_gains: the gain trajectories of the authors' loop (``agent=ap_paper``),
each learner's mean gain per training episode, one panel per Table II row.

What the ``ap_paper`` cells of Table II average: learners whose gain wanders away from
their physicist's φ, and those that lost the target (an evaluation episode cut at
``max_separation``). Read from the jobs' ``learners/<i>/curve.csv`` and ``eval.json``;
nothing is simulated.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as MplFigure

from pirl.curve import read_curve
from pirl.io import save_png
from pirl.report.figures.common import Figure
from pirl.report.results import read_eval


def _learners(job: Path) -> list[dict]:
    """Each learner of an ``ap_paper`` job: its physicist's φ, its mean gain per episode,
    whether its evaluation lost the target."""
    out = []
    for path in sorted((job / "learners").iterdir(), key=lambda p: int(p.name)):
        result = read_eval(path / "eval.json")
        out.append(
            {
                "phi": float(result["phi"]),
                "gain": np.asarray(read_curve(path).mean_gain, dtype=float),
                "diverged": result["cut_episodes"] > 0,
            }
        )
    return out


def make_ap_paper_gains(out_dir: Path, *, jobs: Mapping[str, Path]) -> Figure:
    """Fig. ap_paper_gains from the ``ap_paper`` job of each flow, ``jobs[flow]``."""
    rows = [
        (flow, phi, [lr for lr in learners if lr["phi"] == phi])
        for flow, job in jobs.items()
        for learners in [_learners(job)]
        for phi in sorted({lr["phi"] for lr in learners})
    ]
    columns = max(1, math.ceil(len(rows) / len(jobs)))
    fig = MplFigure(figsize=(3.6 * columns, 3.2 * len(jobs)), layout="constrained")
    axes = fig.subplots(len(jobs), columns, squeeze=False, sharey=True)
    parts = []
    for ax, (flow, phi, learners) in zip(axes.flat, rows, strict=False):
        for lr in learners:
            episodes = np.arange(1, len(lr["gain"]) + 1)
            ax.plot(episodes, lr["gain"], color="tab:red" if lr["diverged"] else "tab:blue", lw=0.8, alpha=0.7)
        ax.axhline(phi, color="k", ls="--", lw=1)
        ax.set(title=f"{flow}, physicist φ = {phi:g}", xlabel="training episode")
        final = np.array([lr["gain"][-1] for lr in learners])
        quartiles = np.percentile(final, [25, 50, 75])
        diverged = sum(lr["diverged"] for lr in learners)
        parts.append(
            f"{flow} φ = {phi:g}: final gain median {quartiles[1]:.2f} (quartiles {quartiles[0]:.2f}–"
            f"{quartiles[2]:.2f}), {diverged} of {len(learners)} diverged"
        )
    for ax in axes[:, 0]:
        ax.set_ylabel("mean gain taken in the episode")
    png = save_png(fig, out_dir / "ap_paper_gains.png")
    caption = (
        "The authors' published update (`agent=ap_paper`): each learner's mean gain per training "
        "episode (blue; red: a learner whose evaluation lost the target, an episode cut at "
        "`max_separation`), the physicist's fixed φ dashed. " + "; ".join(parts) + ". These are "
        "the learners the `ap_paper` cells of Table II average (their median and diverged share "
        "beside the mean). `docs/ap_paper.md` compares them with a literal port of the authors' "
        "code, sharing only the env, on 20 learners per row."
    )
    return Figure("ap_paper_gains", png, caption)
