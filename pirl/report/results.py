"""The finished jobs' results: their ``eval.json`` files (the layout of ``pirl.evaluate``),
and each Table II cell, the mean ± SE over seeds (:func:`pirl.stats.summary`) of the
seeds' own means.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from pirl.report.plan import Plan
from pirl.stats import summary

#: One cell's seeds: (flow, φ) → their ``eval.json`` (φ None for a method without a gain, the
#: job's grid point for a method with a ``grid``: :attr:`pirl.report.plan.Job.cell`).
Loaded = dict[str, dict[tuple[str, float | None], list[dict]]]
#: method → (flow, φ) → the cell of :func:`cell` (a key is absent where no seed finished).
Results = dict[str, dict[tuple[str, float | None], dict]]


def read_eval(path: Path) -> dict:
    """The ``eval.json`` at ``path``; ``ValueError`` naming it where an earlier pirl wrote
    it (``terminated_episodes``, no ``cut_episodes``): its run ended a cut episode as
    terminal, so its numbers are not comparable with this pirl's."""
    result = json.loads(path.read_text())
    if "cut_episodes" not in result:
        raise ValueError(
            f"{path} was written by an earlier pirl (no cut_episodes"
            + (", terminated_episodes instead" if "terminated_episodes" in result else "")
            + f"): its job must be re-run; delete {path.parent} and run the report again"
        )
    return result


def _load(path: Path) -> dict | None:
    """The ``eval.json`` at ``path`` (:func:`read_eval`), or None where the job has not finished."""
    return read_eval(path) if path.is_file() else None


def cell(values: list[float], diverged: int = 0) -> dict[str, float] | None:
    """Mean ± SE and median over seeds (None where no seed finished); ``diverged``: the
    seeds with episodes cut at ``max_separation``."""
    if not values:
        return None
    stats = summary(values)
    return {
        "mean": stats["mean"],
        "se": stats["sem"],
        "median": stats["median"],
        "n": len(values),
        "diverged": diverged,
    }


def load_results(plan: Plan) -> Loaded:
    """method → (flow, φ) → the ``eval.json`` of every finished seed (ap_paper: learner)."""
    out: Loaded = {}
    for method, spec in plan.cfg.experiment.methods.items():
        cells: dict[tuple[str, float | None], list[dict]] = defaultdict(list)
        for job in plan.jobs(method):
            if spec.learners:
                for learner in sorted((job.path(plan.jobs_dir) / "learners").glob("*/eval.json")):
                    result = read_eval(learner)
                    cells[(job.flow, float(result["phi"]))].append(result)
            elif (result := _load(job.path(plan.jobs_dir) / "eval.json")) is not None:
                cells[job.cell].append(result)
        out[method] = cells
    return out


def results(loaded: Loaded, metric: str = "return_paper") -> Results:
    """method → (flow, φ) → mean ± SE over seeds of ``metric`` (of the per-seed means)
    of :func:`load_results`' eval.json files."""
    return {
        method: {
            key: cell([r[metric]["mean"] for r in rs], sum(r["cut_episodes"] > 0 for r in rs))
            for key, rs in cells.items()
        }
        for method, cells in loaded.items()
    }
