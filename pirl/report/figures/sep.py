r"""Fig. sep: the post-training return of each method and its learning curves, from
finished training jobs: their ``eval.json`` and ``curve.csv`` (:mod:`pirl.curve`); for a
calibrated physicist (``baseline.calibrate``), its D̃ and φ against training episodes.
Nothing is simulated.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as MplFigure

from pirl.curve import CURVE_FILE, read_curve
from pirl.io import save_png
from pirl.report.cache import cache_key, cached, stamp
from pirl.report.figures.common import Figure
from pirl.stats import mean_se

#: Colours of the methods of Fig. sep, in the order given (the paper: AP red, A2C blue, PPO green).
METHOD_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown")
#: The run outputs Fig. sep reads from each job.
SEP_INPUTS = ("eval.json", CURVE_FILE)


def _binned_curve(episodes: np.ndarray, values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The mean of the values whose episode falls in each bin (NaN where none does)."""
    which = np.clip(np.digitize(episodes, edges) - 1, 0, len(edges) - 2)
    count = np.bincount(which, minlength=len(edges) - 1)
    total = np.bincount(which, weights=values, minlength=len(edges) - 1)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


#: The physicist's constants a calibrated run's ``curve.csv`` holds, drawn in Fig. sep.
CONSTANTS = ("physicist_dtilde", "physicist_phi")


def _read_sep(runs: Mapping[str, Mapping[str, Sequence[Path]]]) -> dict[str, np.ndarray]:
    """Per flow and method: each seed's final return (mean, SE, episodes of its
    ``eval.json``) and its learning curve (``curve.csv``) binned on common episode bins;
    for a calibrated physicist, its D̃ and φ on the same bins."""
    out = {}
    for flow, methods in runs.items():
        for method, jobs in methods.items():
            evals = [json.loads((Path(job) / "eval.json").read_text()) for job in jobs]
            full = [read_curve(job) for job in jobs]
            curves = [curve.returns() for curve in full]
            # a tiny budget may end before any whole episode (its curve is then empty)
            last = max(1, *(max(episodes, default=0) for episodes, _ in curves))
            edges = np.linspace(0, last, min(25, last) + 1)
            binned = np.stack(
                [_binned_curve(np.asarray(episodes), np.asarray(returns), edges) for episodes, returns in curves]
            )
            out |= {
                f"{flow}|{method}|final": np.array([e["return_paper"]["mean"] for e in evals]),
                f"{flow}|{method}|final_sem": np.array([e["return_paper"]["sem"] for e in evals]),
                f"{flow}|{method}|eval_episodes": np.array([e["episodes"] for e in evals]),
                f"{flow}|{method}|curve_episodes": (edges[1:] + edges[:-1]) / 2,
                f"{flow}|{method}|curve": binned,
            }
            if not np.isnan(full[0].physicist_dtilde).all():
                for name in CONSTANTS:
                    columns = [np.asarray(getattr(c, name)) for c in full]
                    out[f"{flow}|{method}|{name}"] = np.stack(
                        [_binned_curve(np.asarray(c.episodes), x, edges) for c, x in zip(full, columns, strict=True)]
                    )
                    out[f"{flow}|{method}|{name}_last"] = np.array([x[~np.isnan(x)][-1] for x in columns])
    return out


def _draw_constants(ax, data: Mapping[str, np.ndarray], flow: str, method: str, colour: str) -> str:
    """Draw a calibrated physicist's D̃ and φ (mean over seeds, the seeds' range) on ``ax``;
    return the caption's summary of their values at the last iteration."""
    last = []
    for name, style in zip(CONSTANTS, ("-", "--"), strict=True):
        values = data[f"{flow}|{method}|{name}"]
        seen = ~np.isnan(values).all(0)
        x, values = data[f"{flow}|{method}|curve_episodes"][seen], values[:, seen]
        symbol = "D̃" if name == CONSTANTS[0] else "φ"
        ax.plot(x, np.nanmean(values, 0), style, marker=".", ms=4, color=colour, label=f"{method}: {symbol}")
        ax.fill_between(x, np.nanmin(values, 0), np.nanmax(values, 0), color=colour, alpha=0.15)
        final = data[f"{flow}|{method}|{name}_last"]
        mean, error = _mean_and_error(final, np.zeros(len(final)))
        last.append(f"{symbol} = {mean:.3f} ± {error:.3f}")
    return f"{flow}, {method}: {', '.join(last)}"


def _mean_and_error(values: np.ndarray, sems: np.ndarray) -> tuple[float, float]:
    """Mean over seeds and its standard error (the seeds' spread, or the one seed's own SE)."""
    if len(values) > 1:
        return mean_se(values)
    return values[0], sems[0]


def make_sep(out_dir: Path, *, quick: bool, runs: Mapping[str, Mapping[str, Sequence[Path]]]) -> Figure:
    """Fig. sep: post-training average return per method and the learning curves (mean
    and the seeds' range), from finished jobs, ``runs[flow][method] = [job dirs]``
    (each with ``eval.json`` and ``curve.csv``); nothing is simulated, and
    ``quick`` changes nothing."""
    stamps = {
        flow: {m: [stamp(Path(j) / f) for j in jobs for f in SEP_INPUTS] for m, jobs in ms.items()}
        for flow, ms in runs.items()
    }
    data = cached(out_dir / "data" / "sep.npz", cache_key(runs=stamps), lambda: _read_sep(runs))

    calibrated = any(key.endswith(f"|{CONSTANTS[0]}") for key in data)
    fig = MplFigure(figsize=(5 * len(runs), 11 if calibrated else 7.5), layout="constrained")
    axes = fig.subplots(3 if calibrated else 2, len(runs), squeeze=False)
    parts, episodes, fitted = [], set(), []
    for column, (flow, methods) in enumerate(runs.items()):
        ax_final, ax_curve = axes[0, column], axes[1, column]
        summaries = []
        for i, method in enumerate(methods):
            colour = METHOD_COLOURS[i % len(METHOD_COLOURS)]
            final, sems = data[f"{flow}|{method}|final"], data[f"{flow}|{method}|final_sem"]
            mean, error = _mean_and_error(final, sems)
            ax_final.plot(np.full(len(final), i), -final, "o", color=colour, alpha=0.4, ms=4)
            ax_final.errorbar(i, -mean, yerr=error, fmt="s", color=colour, ms=8, capsize=4, label=method)
            curve = data[f"{flow}|{method}|curve"]
            seen = ~np.isnan(curve).all(0)
            if seen.any():  # a tiny budget may end before any whole training episode
                x, curve = data[f"{flow}|{method}|curve_episodes"][seen], curve[:, seen]
                ax_curve.plot(x, -np.nanmean(curve, 0), color=colour, label=method)
                ax_curve.fill_between(x, -np.nanmin(curve, 0), -np.nanmax(curve, 0), color=colour, alpha=0.2)
            if f"{flow}|{method}|{CONSTANTS[0]}" in data:
                fitted.append(_draw_constants(axes[2, column], data, flow, method, colour))
            episodes.update(data[f"{flow}|{method}|eval_episodes"].tolist())
            summaries.append(f"{method} {mean:.4f} ± {error:.4f} ({len(final)} seed{'s' * (len(final) > 1)})")
        ax_final.set_xticks(range(len(methods)), list(methods), rotation=20)
        ax_final.set_xlim(-0.5, len(methods) - 0.5)
        ax_final.set(yscale="log", ylabel=r"cost $-\mathcal{G}_\pi$ after training", title=flow)
        ax_curve.set(xlabel="training episodes", ylabel="cost −(mean training return)")
        ax_final.legend(fontsize=8)
        if ax_curve.lines:  # some curve was drawn
            ax_curve.set_yscale("log")
            ax_curve.legend(fontsize=8)
        parts.append(f"{flow}: " + ", ".join(summaries))
        if calibrated:
            axes[2, column].set(xlabel="training episodes", ylabel="the physicist's constant")
            if axes[2, column].lines:
                axes[2, column].legend(fontsize=8)
    png = save_png(fig, out_dir / "sep.png")
    counts = "–".join(f"{n:,}" for n in sorted({min(episodes), max(episodes)}))
    caption = (
        f"Top: post-training average return 𝒢_π (the paper's metric Σ_k r_k, {counts} deterministic evaluation "
        f"episodes per seed; the paper used 500), drawn as the cost −𝒢_π on a log scale: each seed (dots) and "
        f"the mean over seeds ± its standard error (squares). Bottom: learning curves, the mean return of the "
        f"training episodes (stochastic policy) against training episodes, mean over seeds (line) and the seeds' "
        f"range (band). Mean return after training — {'; '.join(parts)}. The paper finds the actor-physicist "
        f"ahead of A2C and PPO on both flows (its Fig. sep: BK at φ* = 0.574, ABC at φ = 1.1), A2C and PPO "
        f"failing to converge within 250 training episodes."
    )
    if fitted:
        caption += (
            " Third row: the calibrated physicist's D̃ (solid) and φ (dashed) against training episodes, mean over "
            f"seeds (line) and the seeds' range (band); at the end — {'; '.join(fitted)} (the Lyapunov estimate of "
            "D̃ is 0.450 ± 0.002 on ABC, 0.29 on colored BK; the authors take 1.0 and 0.4)."
        )
    return Figure("sep", png, caption)
