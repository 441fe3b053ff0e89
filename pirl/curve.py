"""The learning curve of a training run: ``curve.csv`` in its run directory.

A contract other tools read (the report's figures, your own scripts). One row per
training iteration (a collected batch and its updates; for ``agent=ap_paper``, one
episode of every learner), with the columns

- ``iteration``: 1, 2, …;
- ``env_steps``: env steps collected so far, summed over the batch's envs;
- ``episodes``: whole training episodes completed so far. An episode that
  ``collector.desynchronize`` truncated short of T (each env's first) is not counted:
  its return is partial; one cut at ``max_separation`` is (its return until the cut);
- ``mean_return``: the mean return (the paper's metric, the undiscounted sum of the
  step rewards, of the stochastic training policy) of the whole episodes that ended in
  this iteration; empty where none did;
- ``mean_gain``: the mean gain φ the actor took in the iteration (gain actions; empty
  for vector actions);
- ``physicist_phi``: the physicist's gain at the iteration (``baseline=physicist``;
  empty otherwise);
- ``physicist_dtilde``, ``physicist_kappa``: the calibrated physicist's D̃ and κ at the
  iteration (``baseline.calibrate=true``; empty otherwise).

Empty cells read back as NaN. ``agent=ap_paper`` writes one such file per learner
(``learners/<i>/curve.csv``) and their mean at the top of the run directory.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from pirl.io import atomic_write_bytes

#: The curve's file name in a run directory.
CURVE_FILE = "curve.csv"


def _cell(value: float) -> str:
    return "" if math.isnan(value) else repr(value)


@dataclass
class LearningCurve:
    """The columns of ``curve.csv`` (see the module doc), one list each."""

    iteration: list[int] = field(default_factory=list)
    env_steps: list[int] = field(default_factory=list)
    episodes: list[int] = field(default_factory=list)
    mean_return: list[float] = field(default_factory=list)
    mean_gain: list[float] = field(default_factory=list)
    physicist_phi: list[float] = field(default_factory=list)
    physicist_dtilde: list[float] = field(default_factory=list)
    physicist_kappa: list[float] = field(default_factory=list)

    def append(
        self,
        *,
        iteration: int,
        env_steps: int,
        episodes: int,
        mean_return: float = math.nan,
        mean_gain: float = math.nan,
        physicist_phi: float = math.nan,
        physicist_dtilde: float = math.nan,
        physicist_kappa: float = math.nan,
    ) -> None:
        """Add the row of one iteration (NaN: no value)."""
        self.iteration.append(int(iteration))
        self.env_steps.append(int(env_steps))
        self.episodes.append(int(episodes))
        self.mean_return.append(float(mean_return))
        self.mean_gain.append(float(mean_gain))
        self.physicist_phi.append(float(physicist_phi))
        self.physicist_dtilde.append(float(physicist_dtilde))
        self.physicist_kappa.append(float(physicist_kappa))

    def __len__(self) -> int:
        return len(self.iteration)

    def returns(self) -> tuple[list[int], list[float]]:
        """The rows where whole episodes ended: (episodes so far, their mean return)."""
        rows = [(e, r) for e, r in zip(self.episodes, self.mean_return, strict=True) if not math.isnan(r)]
        return [e for e, _ in rows], [r for _, r in rows]

    def to_dict(self) -> dict[str, list]:
        """The columns as plain lists (what a checkpoint stores to resume the curve)."""
        return {f.name: list(getattr(self, f.name)) for f in fields(self)}

    def to_csv(self) -> str:
        names = [f.name for f in fields(self)]
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(names)
        for row in zip(*(getattr(self, name) for name in names), strict=True):
            writer.writerow([_cell(v) if isinstance(v, float) else v for v in row])
        return buffer.getvalue()

    def write(self, run_dir: str | Path) -> Path:
        """Atomically (re)write ``run_dir/curve.csv``."""
        return atomic_write_bytes(Path(run_dir) / CURVE_FILE, self.to_csv().encode())

    @classmethod
    def from_csv(cls, text: str) -> LearningCurve:
        rows = list(csv.DictReader(io.StringIO(text)))
        curve = cls()
        for row in rows:
            curve.append(**{key: float(value) if value else math.nan for key, value in row.items()})
        return curve


def read_curve(run_dir: str | Path) -> LearningCurve:
    """The learning curve of the training run in ``run_dir`` (its ``curve.csv``)."""
    path = Path(run_dir) / CURVE_FILE
    if not path.is_file():
        raise ValueError(f"{run_dir} has no {CURVE_FILE}: it is not the directory of a finished training run")
    return LearningCurve.from_csv(path.read_text())


def plot_learning_curve(curve: LearningCurve, path: str | Path, title: str, reference: dict | None = None) -> Path:
    """The learning curve as a PNG: the mean return of the whole training episodes
    against the episodes completed, with prescribed control's evaluated return at the
    run's gain (``reference``, eval.json's) as a horizontal line; for a gain actor, a
    second panel of the mean gain taken against the same episodes, with the
    physicist's gain. A ``Figure`` of its own (no pyplot, no global backend)."""
    from matplotlib.figure import Figure

    from pirl.io import save_png

    gains = [(e, g) for e, g in zip(curve.episodes, curve.mean_gain, strict=True) if not math.isnan(g)]
    # fixed margins, not a layout engine: every training run (each member of a population)
    # draws one, and the engine would be most of its cost
    fig = Figure(figsize=(6, 6.5 if gains else 4))
    fig.subplots_adjust(left=0.16, right=0.97, bottom=0.09 if gains else 0.13, top=0.93, hspace=0.08)
    axes = fig.subplots(2 if gains else 1, 1, sharex=True, squeeze=False)[:, 0]
    ax = axes[0]
    episodes, returns = curve.returns()
    ax.plot(episodes, returns, marker=".", label="training episodes (stochastic policy)")
    if reference is not None:
        ax.axhline(
            reference["return_paper"]["mean"],
            color="tab:red",
            ls="--",
            label=f"prescribed control, φ = {reference['phi']:.3g} (evaluated)",
        )
    ax.set_ylabel("mean training return (Σ_k r_k)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    if not episodes:
        message = "no whole training episode yet\n(collector.desynchronize truncates each env's first one)"
        ax.text(0.5, 0.5, message, transform=ax.transAxes, ha="center", va="center")
    if gains:
        ax_gain = axes[1]
        # before the first whole episode every iteration sits at x = 0: the start is one point
        later = [(e, g) for e, g in gains if e > 0]
        ax_gain.plot([e for e, _ in later], [g for _, g in later], color="tab:green", label="mean gain taken")
        ax_gain.plot([0], [gains[0][1]], "o", color="tab:green", label="first iteration")
        phis = [(e, p) for e, p in zip(curve.episodes, curve.physicist_phi, strict=True) if not math.isnan(p)]
        if phis:
            ax_gain.plot([e for e, _ in phis], [p for _, p in phis], "k--", lw=1, label="physicist's φ")
        ax_gain.set_ylabel("gain φ")
        ax_gain.legend(fontsize=8)
    axes[-1].set_xlabel("whole training episodes completed")
    return save_png(fig, path)
