r"""Fig. tail: the tail of the cost of the actor-physicist, of actor-physicists with a
wider state (the relative velocity, and the time) and of prescribed control at the same
gain, on the same noise: the paper's claim that the agent "could greatly benefit from
expanding the state space since it currently has no way to distinguish the typical and
atypical episodes", measured.

An episode is *atypical* when its cost −G exceeds the 90th percentile of prescribed
control's cost at the same φ over the same noise realisations. For each policy the figure
gives the share of atypical episodes (binomial SE) and the 99th percentile of the cost
(bootstrap SE), pooled over the seeds' evaluation episodes (seed s's jobs all see the
noise of evaluation seed s).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as MplFigure

from pirl.io import save_png
from pirl.report.figures.common import SEED, Figure, figure_sizes
from pirl.report.runs import job_rollouts
from pirl.stats import mean_se, quantile_se, share_se

#: Prescribed control's cost quantile above which an episode is atypical.
ATYPICAL = 0.9
#: The cost quantile each policy's tail is summarised by.
TAIL = 0.99
#: The reference policy's label.
PC = "PC"


def pooled_costs(out_dir: Path, jobs: dict[str, list[Path]], phi: float, episodes: int) -> dict[str, np.ndarray]:
    """The cost −G of every evaluation episode of each label's jobs (one per seed, in the same
    seed order for every label), and of prescribed control at φ on the first label's seeds."""
    costs: dict[str, list[np.ndarray]] = {PC: []}
    for i, (label, paths) in enumerate(jobs.items()):
        costs[label] = []
        for job in paths:
            rollouts, _, _ = job_rollouts(out_dir, job, phi, episodes, ("AP", PC) if i == 0 else ("AP",))
            costs[label].append(-rollouts["AP"]["reward"].sum(-1))
            if i == 0:
                costs[PC].append(-rollouts[PC]["reward"].sum(-1))
    return {label: np.concatenate(parts) for label, parts in costs.items()}


def tail_statistics(costs: dict[str, np.ndarray]) -> tuple[float, dict[str, dict[str, tuple[float, float]]]]:
    """PC's :data:`ATYPICAL` cost quantile, and for each label the share of episodes above it,
    the :data:`TAIL` quantile of the cost and the mean cost, each with its SE."""
    threshold = float(np.quantile(costs[PC], ATYPICAL))
    stats = {
        label: {
            "atypical": share_se(cost > threshold),
            "tail": quantile_se(cost, TAIL, seed=SEED),
            "mean": mean_se(cost),
        }
        for label, cost in costs.items()
    }
    return threshold, stats


def make_tail(out_dir: Path, *, quick: bool, jobs: dict[str, list[Path]], phi: float) -> Figure:
    """Fig. tail: the survival function of the cost of each label's jobs (the first the
    actor-physicist whose seeds set the noise) and of prescribed control at φ, and the share of
    atypical episodes of each."""
    costs = pooled_costs(out_dir, jobs, phi, figure_sizes(quick).episodes)
    threshold, stats = tail_statistics(costs)
    labels = [*jobs, PC]
    fig = MplFigure(figsize=(11, 4.2), layout="constrained")
    survival, shares = fig.subplots(1, 2)
    for label in labels:
        cost = np.sort(costs[label])
        survival.step(cost, 1 - np.arange(cost.size) / cost.size, where="post", label=label)
    survival.axvline(threshold, color="k", ls="--", lw=1, label=f"PC's {ATYPICAL:.0%} quantile")
    survival.set(xscale="log", yscale="log", xlabel=r"cost $-G$", ylabel=r"$P(-G > c)$", title="(a) the cost's tail")
    survival.legend(fontsize=8)
    values = [stats[label]["atypical"] for label in labels]
    shares.bar(range(len(labels)), [v[0] for v in values], yerr=[v[1] for v in values], capsize=4, color="tab:blue")
    shares.axhline(1 - ATYPICAL, color="k", ls="--", lw=1)
    shares.set_xticks(range(len(labels)), labels, fontsize=8, rotation=10)
    shares.set(ylabel="share of atypical episodes", title=f"(b) episodes above PC's {ATYPICAL:.0%} quantile")
    png = save_png(fig, out_dir / "tail.png")

    def describe(label: str) -> str:
        s = stats[label]
        return (
            f"{label}: atypical {s['atypical'][0]:.1%} ± {s['atypical'][1]:.1%}, {TAIL:.0%} quantile "
            f"{s['tail'][0]:.4f} ± {s['tail'][1]:.4f}, mean cost {s['mean'][0]:.4f} ± {s['mean'][1]:.4f}"
        )

    caption = (
        f"The cost −G of {costs[PC].size:,} evaluation episodes per policy ({len(next(iter(jobs.values())))} seed(s) "
        f"pooled) at φ = {phi:g}: (a) its survival function, (b) the share of atypical episodes, those whose cost "
        f"exceeds prescribed control's {ATYPICAL:.0%} quantile on the same noise ({threshold:.4f}; PC itself has "
        f"{1 - ATYPICAL:.0%} by construction, dashed). " + "; ".join(describe(label) for label in labels) + ". "
        "The paper conjectures that a wider state would let the agent tell the atypical episodes apart: a wider-"
        "state agent with fewer atypical episodes and a lower tail quantile than the actor-physicist, on the same "
        "noise, supports it (REPORT.md's paired differences give the mean's change seed by seed)."
    )
    return Figure("tail", png, caption)
