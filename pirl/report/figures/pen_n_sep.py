r"""Fig. pen_n_sep: the separation |s|(t) in a typical and an atypical episode of a
trained actor-physicist and of prescribed control in the same noise, coloured by the
return accumulated so far; and, where the report trains them, of actor-physicists with a
wider state in the same two noise realisations.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.colors import Normalize
from matplotlib.figure import Figure as MplFigure

from pirl.io import save_png
from pirl.report.figures.common import Figure, figure_sizes
from pirl.report.runs import job_rollouts

#: The atypical episode of Fig. pen_n_sep: this quantile of the AP's returns.
ATYPICAL_QUANTILE = 0.01


#: The markers of the wider-state agents' traces, in the order given, and their names.
WIDE_MARKERS = {"s": "squares", "D": "diamonds", "v": "down-triangles"}


def make_pen_n_sep(
    out_dir: Path, *, quick: bool, job: Path, phi: float | None = None, wide: dict[str, Path] | None = None
) -> Figure:
    """Fig. pen_n_sep: |s|(t) of a typical (median-return) and an atypical (tail)
    episode of the actor-physicist of ``job`` and of prescribed control at φ in the
    same noise, coloured by the return accumulated so far; ``wide``: label → the job of a
    wider-state agent of the same seed, drawn in the same two episodes (the same noise)."""
    wide = dict(wide or {})
    if len(wide) > len(WIDE_MARKERS):
        raise ValueError(f"wide: at most {len(WIDE_MARKERS)} wider-state agents, got {len(wide)}")
    episodes = figure_sizes(quick).episodes
    rollouts, flow, phi = job_rollouts(out_dir, job, phi, episodes, ("AP", "PC"))
    for label, path in wide.items():
        rollouts[label] = job_rollouts(out_dir, path, phi, episodes, ("AP",))[0]["AP"]
    ap_returns = rollouts["AP"]["reward"].sum(-1)
    order = np.argsort(ap_returns)
    picks = {
        "typical": int(np.argmin(np.abs(ap_returns - np.median(ap_returns)))),
        "atypical": int(order[int(ATYPICAL_QUANTILE * len(order))]),
    }
    t = np.arange(flow.n_steps + 1) * flow.delta
    accumulated = {
        label: np.concatenate([np.zeros((len(r["reward"]), 1)), r["reward"].cumsum(-1)], 1)
        for label, r in rollouts.items()
    }
    chosen = [accumulated[label][i] for i in picks.values() for label in rollouts]
    norm = Normalize(min(c.min() for c in chosen), 0.0)
    fig = MplFigure(figsize=(11, 4.2), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    every = max(1, flow.n_steps // 50)
    parts = []
    for ax, letter, (kind, i) in zip(axes, "ab", picks.items(), strict=True):
        for label, marker in (("AP", "^"), ("PC", "o"), *zip(wide, WIDE_MARKERS, strict=False)):
            s = rollouts[label]["distance"][i]
            ax.plot(t, s, color="0.7", lw=0.8, zorder=1)
            points = ax.scatter(
                t[::every],
                s[::every],
                c=accumulated[label][i][::every],
                cmap="viridis",
                norm=norm,
                marker=marker,
                s=22,
                zorder=2,
                label={"AP": "actor-physicist", "PC": f"prescribed control, φ = {phi:g}"}.get(label, label),
            )
        rank = int(np.searchsorted(np.sort(ap_returns), ap_returns[i]))
        ax.set(yscale="log", xlabel="t", title=f"({letter}) {kind}: AP return at rank {rank + 1}/{len(ap_returns)}")
        ax.legend(fontsize=8)
        one = min(round(1 / flow.delta), flow.n_steps)
        others = "".join(f", G of {label} = {accumulated[label][i][-1]:.4f}" for label in wide)
        parts.append(
            f"{kind} (AP return rank {rank + 1} of {len(ap_returns)}): G_AP = {accumulated['AP'][i][-1]:.4f}, "
            f"G_PC = {accumulated['PC'][i][-1]:.4f}{others}, |s|(t = {t[one]:g}) = "
            f"{rollouts['AP']['distance'][i][one]:.3f} (AP) vs {rollouts['PC']['distance'][i][one]:.3f} (PC)"
        )
    axes[0].set_ylabel("separation |s|")
    fig.colorbar(points, ax=axes, label=r"return so far $G(t) = \sum_{k < t/\Delta} r_k$")
    png = save_png(fig, out_dir / "pen_n_sep.png")
    caption = (
        f"Separation |s|(t) in two evaluation episodes on {flow.name} of the actor-physicist (triangles) and of "
        f"prescribed control at φ = {phi:g} (circles)"
        + "".join(f", of {label} ({name})" for label, name in zip(wide, WIDE_MARKERS.values(), strict=False))
        + ", the same noise realisation for all (same env seed and episode), marker colour the return accumulated "
        f"so far G(t) = Σ_(k<t/Δ) r_k (the paper's caption "
        f"discounts it by γ^k): (a) a typical episode, the one whose AP return is closest to the AP median, and "
        f"(b) an atypical one from the AP's tail, at its {ATYPICAL_QUANTILE:.0%} quantile. {'; '.join(parts)}. "
        f"In the paper the AP is much more efficient than PC in the typical episode, while in the atypical one "
        f"it is overly energy-conservative, converges slowly and even drifts away at the start."
    )
    return Figure("pen_n_sep", png, caption)
