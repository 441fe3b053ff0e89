"""``agent=ap_paper`` against the literal port of the authors' loop (``ap_paper_port.py``):
the distribution of the learners' final mean gains per row, and their gain trajectories.

    python docs/ap_paper_gains.py --ours /tmp/port/ours --port /tmp/port/port.npz \\
        --variant "port, r + γV(s') − V(s)=/tmp/port/port_gamma.npz" --out docs/ap_paper_gains.png

``--ours`` is the run directory of ``python -m pirl.train agent=ap_paper agent.learners=N
agent.phis=[...]`` (its ``learners/<i>/curve.csv`` and ``eval.json``), ``--port`` a .npz
of ``ap_paper_port.py`` or a ``--summary`` json of an earlier run of this script (its
``port`` rows: the final gains and diverged counts, without the trajectories the figure
draws), each ``--variant`` (``label=path``) another of either kind. Per
row and method: the median and quartiles of the final gain (the mean gain the learner
took over its last training episode), the share of learners that diverged (an
evaluation episode cut at max_separation, or a crashed run), the share at a
bound (|gain| ≥ 4.5), the median evaluation return; and, each method against ours (and
each variant against the port), the two-sample Mann–Whitney U and Kolmogorov–Smirnov
tests of the final gains and Fisher's exact test of the diverged shares. Writes the
table (markdown) to stdout, the numbers to ``--summary`` (json) and the figure (ours,
the port and the variants named by ``--plot``) to ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from scipy import stats

AT_BOUND = 4.5


def load_ours(run: Path) -> dict:
    """Our learners: per learner the gain per episode, the evaluation, the physicist's φ."""
    learners = sorted((p for p in (run / "learners").iterdir() if p.is_dir()), key=lambda p: int(p.name))
    gains, phis, returns, medians, terminated = [], [], [], [], []
    for path in learners:
        with open(path / "curve.csv") as f:
            gains.append([float(row["mean_gain"] or "nan") for row in csv.DictReader(f)])
        result = json.loads((path / "eval.json").read_text())
        phis.append(result["phi"])
        returns.append(result["return_paper"]["mean"])
        medians.append(result["return_paper"]["median"])
        terminated.append(result["cut_episodes"] / result["episodes"])
    return {
        "gain": np.array(gains),
        "phi": np.array(phis),
        "eval_return": np.array(returns),
        "eval_median": np.array(medians),
        "eval_terminated": np.array(terminated),
        "crashed": np.full(len(learners), -1),
    }


def load_port(path: Path) -> dict:
    with np.load(path) as data:
        return {key: data[key] for key in data.files}


def diverged(result: dict) -> np.ndarray:
    """Per learner: it crashed, or an episode of its evaluation ended at
    max_separation (cut in pirl, terminated in the port) (a crashed learner has no evaluation: its share is NaN)."""
    return (result["crashed"] >= 0) | ~(result["eval_terminated"] == 0)


def row_summary(result: dict, phi: float) -> dict:
    """The final gains of the learners of the physicist at ``phi`` and their summary
    (quantiles over the learners that did not crash)."""
    mine = np.isclose(result["phi"], phi)
    final = result["gain"][mine, -1]
    lost_target = diverged(result)[mine]
    finite = final[np.isfinite(final)]
    q1, med, q3 = np.percentile(finite, [25, 50, 75]) if finite.size else (np.nan,) * 3
    return {
        "learners": int(mine.sum()),
        "final_gains": final.tolist(),
        "median": float(med),
        "q1": float(q1),
        "q3": float(q3),
        "mean": float(np.nanmean(final)),
        "se": float(np.nanstd(final, ddof=1) / np.sqrt(finite.size)),
        "diverged": int(lost_target.sum()),
        "crashed": int((result["crashed"][mine] >= 0).sum()),
        "at_bound": int((np.abs(finite) >= AT_BOUND).sum()),
        "negative": int((finite < 0).sum()),
        "eval_return_median": float(np.nanmedian(result["eval_return"][mine])),
    }


def compare(a: dict, b: dict) -> dict:
    """Two rows of :func:`row_summary`: Mann–Whitney U and Kolmogorov–Smirnov of their
    final gains, Fisher's exact test of their diverged shares (all two-sided)."""
    x = np.array(a["final_gains"])
    y = np.array(b["final_gains"])
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    mw = stats.mannwhitneyu(x, y, alternative="two-sided")
    ks = stats.ks_2samp(x, y)
    fisher = stats.fisher_exact(
        [[a["diverged"], a["learners"] - a["diverged"]], [b["diverged"], b["learners"] - b["diverged"]]]
    )
    return {
        "mannwhitney_U": float(mw.statistic),
        "mannwhitney_p": float(mw.pvalue),
        "ks_D": float(ks.statistic),
        "ks_p": float(ks.pvalue),
        "fisher_diverged_p": float(fisher.pvalue),
    }


def plot(methods: dict[str, dict], phis: list[float]) -> Figure:
    """A panel per (row, method): every learner's mean gain per training episode (red: it
    lost the target in its evaluation or crashed)."""
    fig = Figure(figsize=(4.2 * len(methods), 2.6 * len(phis)), constrained_layout=True)
    axes = fig.subplots(len(phis), len(methods), sharex=True, sharey=True, squeeze=False)
    for r, phi in enumerate(phis):
        for c, (label, result) in enumerate(methods.items()):
            ax = axes[r, c]
            mine = np.flatnonzero(np.isclose(result["phi"], phi))
            if mine.size == 0:
                ax.set_axis_off()
                continue
            lost_target = diverged(result)
            for i in mine:
                g = result["gain"][i]
                color = "tab:red" if lost_target[i] else "tab:blue"
                ax.plot(np.arange(1, g.size + 1), g, lw=0.7, color=color, alpha=0.8)
            ax.axhline(phi, color="k", ls="--", lw=0.8)
            ax.axhline(0.0, color="0.6", lw=0.6)
            ax.set_title(f"{label}: φ = {phi:g} ({lost_target[mine].sum()}/{mine.size} diverged)", fontsize=9)
            ax.set_ylim(-6, 6)
            if c == 0:
                ax.set_ylabel("mean gain of the episode")
            if r == len(phis) - 1:
                ax.set_xlabel("training episode")
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ours", type=Path, required=True)
    parser.add_argument("--port", type=Path, required=True)
    parser.add_argument("--variant", action="append", default=[], help="label=path: another port .npz or ap_paper run")
    parser.add_argument(
        "--plot", action="append", default=[], help="a variant's label: its column in the figure too (default: none)"
    )
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("ap_paper_gains.png"))
    parser.add_argument("--summary", type=Path, default=Path("/tmp/port/summary.json"))
    args = parser.parse_args()
    earlier = json.loads(args.port.read_text()) if args.port.suffix == ".json" else None
    methods = {"ours (agent=ap_paper)": load_ours(args.ours)}
    if earlier is None:
        methods["port"] = load_port(args.port)
    for spec in args.variant:
        label, path = spec.split("=", 1)
        methods[label] = load_ours(Path(path)) if Path(path).is_dir() else load_port(Path(path))
    ours, port = "ours (agent=ap_paper)", "port"
    phis = sorted({float(p) for p in methods[ours]["phi"]})
    summary = {}
    print(
        "| φ | method | final gain: median [q1, q3] | mean ± SE | diverged | at a bound | gain < 0 "
        "| median eval return | vs ours: MW p, KS D (p), Fisher p | vs port: MW p, KS D (p), Fisher p |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for phi in phis:
        rows = {label: row_summary(res, phi) for label, res in methods.items() if np.isclose(res["phi"], phi).any()}
        if earlier is not None:
            saved = earlier[str(phi)][port]
            rows = {ours: rows.pop(ours), port: {k: v for k, v in saved.items() if not k.startswith("vs ")}, **rows}
        for label, row in rows.items():
            tests = []
            for against in (ours, port):
                if label in (ours, against) or against not in rows:
                    tests.append("—")
                    continue
                test = row[f"vs {against}"] = compare(rows[against], row)
                tests.append(
                    f"{test['mannwhitney_p']:.2g}, {test['ks_D']:.2f} ({test['ks_p']:.2g}), "
                    f"{test['fisher_diverged_p']:.2g}"
                )
            print(
                f"| {phi:g} | {label} | {row['median']:+.2f} [{row['q1']:+.2f}, {row['q3']:+.2f}] | "
                f"{row['mean']:+.2f} ± {row['se']:.2f} | {row['diverged']}/{row['learners']} | "
                f"{row['at_bound']}/{row['learners']} | {row['negative']}/{row['learners']} | "
                f"{row['eval_return_median']:.4g} | {' | '.join(tests)} |"
            )
        summary[str(phi)] = rows
    args.summary.parent.mkdir(parents=True, exist_ok=True)
    args.summary.write_text(json.dumps(summary, indent=1))
    fig = plot({label: methods[label] for label in [ours, port, *args.plot] if label in methods}, phis)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out} and {args.summary}")


if __name__ == "__main__":
    main()
