r"""Fig. hybrid_grid: the hybrid's return over its window n and its threshold, the paper's
second open question ("significant further enhancements of the approach can be achieved
through more principled optimization" of n and the threshold).

The threshold is swept on the normal-theory scale (``agent.threshold=auto agent.z=<z>``): μ_n − z σ_n,
the window mean of the physicist's advantage under prescribed control at φ less z of its
standard deviations (:func:`pirl.agents.hybrid.pc_advantage_statistics`), so that one z
means the same thing at every n. Each (n, z) evaluates the trained actor-physicists of
the row's seeds on their own evaluation episodes, all as one population, beside the
actor-physicist (z → ∞: never fall back), prescribed control (always) and the default
``auto`` threshold (``agent.z`` null: the fallback acts in 5% of prescribed control's own
episodes), drawn as lines.
"""

from __future__ import annotations

import copy
import hashlib
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as MplFigure
from omegaconf import OmegaConf

from pirl.agents.population import evaluate_population, member
from pirl.io import save_png
from pirl.report.cache import cache_key, cached, stamp
from pirl.report.figures.common import Figure
from pirl.report.runs import job_configs
from pirl.stats import mean_se

#: The windows n and the z of the thresholds μ_n − z σ_n the figure sweeps.
WINDOWS = (3, 10, 30)
ZS = (-1.0, 0.0, 1.0, 1.645, 3.0)


def grid_returns(out_dir: Path, jobs: list[Path], phi: float, episodes: int) -> np.ndarray:
    """``return_paper`` of the hybrid of each job (seed) at each (n, z): [seeds, len(WINDOWS), len(ZS)],
    cached; the members' eval.json files under ``data/hybrid_grid/``."""
    configs = []
    for job in jobs:
        cfg = job_configs(job, phi, ("hybrid",))[0]["hybrid"]
        cfg.eval.episodes = episodes
        for window in WINDOWS:
            for z in ZS:
                one = copy.deepcopy(cfg)
                one.agent.window, one.agent.threshold, one.agent.z = window, "auto", z
                configs.append(one)
    key = cache_key(
        cfgs=[OmegaConf.to_container(c, resolve=True) for c in configs],
        checkpoints=[stamp(Path(job) / "checkpoint.pt") for job in jobs],
    )
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    where = out_dir / "data" / "hybrid_grid" / digest

    def simulate() -> dict[str, np.ndarray]:
        members = [member(c, where / str(i), training=False) for i, c in enumerate(configs)]
        results = evaluate_population(members, progress=False)
        paper = np.array([r["return_paper"]["mean"] for r in results])
        return {"return_paper": paper.reshape(len(jobs), len(WINDOWS), len(ZS))}

    return cached(out_dir / "data" / f"hybrid_grid-{digest}.npz", key, simulate)["return_paper"]


def _fmt(mean: float, se: float) -> str:
    return f"{mean:.4f}" + ("" if np.isnan(se) else f" ± {se:.4f}")


def make_hybrid_grid(
    out_dir: Path, *, jobs: list[Path], phi: float, references: dict[str, list[float]], episodes: int
) -> Figure:
    """Fig. hybrid_grid: the hybrid's mean return over seeds (``jobs``, the actor-physicist's
    of one row) on a (n, z) grid, each seed over the first ``episodes`` evaluation episodes
    (the report's: the episodes of the row's cells), with ``references``: label → the
    per-seed returns of the row's other columns (the actor-physicist, PC, the hybrid as
    shipped), drawn as lines."""
    grid = grid_returns(out_dir, jobs, phi, episodes)
    mean = grid.mean(0)
    se = grid.std(0, ddof=1) / np.sqrt(len(jobs)) if len(jobs) > 1 else np.full(mean.shape, np.nan)
    fig = MplFigure(figsize=(7, 4.5), layout="constrained")
    ax = fig.subplots()
    for j, window in enumerate(WINDOWS):
        ax.errorbar(ZS, mean[j], yerr=se[j], marker="o", capsize=3, label=f"hybrid, n = {window}")
    for (label, values), style in zip(references.items(), ("-", "--", ":", "-."), strict=False):
        ax.axhline(np.mean(values), color="k", ls=style, lw=1, label=f"{label} {np.mean(values):.4f}")
    ax.set(xlabel=r"z of the threshold $μ_n − z σ_n$", ylabel="return_paper", title=f"φ = {phi:g}")
    ax.legend(fontsize=8)
    png = save_png(fig, out_dir / "hybrid_grid.png")
    best = np.unravel_index(np.nanargmax(mean), mean.shape)
    cells = "; ".join(
        f"n = {window}: " + ", ".join(f"z = {z:g} {_fmt(mean[j, k], se[j, k])}" for k, z in enumerate(ZS))
        for j, window in enumerate(WINDOWS)
    )
    refs = ", ".join(
        f"{label} {mean_se(values)[0]:.4f} ± {mean_se(values)[1]:.4f}" for label, values in references.items()
    )
    caption = (
        f"The hybrid's return_paper (mean ± SE over {len(jobs)} seed(s), {episodes} evaluation "
        f"episodes each) at φ = {phi:g} over its window n and the threshold μ_n − z σ_n "
        f"(`agent.threshold=auto agent.z=<z>`: "
        f"prescribed control's own window mean of the physicist's advantage, less z of its standard deviations). "
        f"{cells}. Best: n = {WINDOWS[best[0]]}, z = {ZS[best[1]]:g}. The row's other columns: {refs}. "
        f"A larger z falls back less often (z → ∞: the actor-physicist), a smaller one more (z → −∞: prescribed "
        f"control at φ); μ_n − z σ_n is a threshold on one window's mean, tested at every step, so even z = 3 "
        f"leaves fallbacks where the actor's advantage is far below prescribed control's. The hybrid (auto "
        f"threshold) line is the default rule, set per episode instead: prescribed control's own window mean "
        f"falls below it somewhere in 5% of its episodes."
    )
    return Figure("hybrid_grid", png, caption)
