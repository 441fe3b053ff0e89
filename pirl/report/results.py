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

#: One cell's seeds: (flow, φ) → their ``eval.json`` (φ None for a method without a gain).
Loaded = dict[str, dict[tuple[str, float | None], list[dict]]]
#: method → (flow, φ) → the cell of :func:`cell` (a key is absent where no seed finished).
Results = dict[str, dict[tuple[str, float | None], dict]]


def _load(path: Path) -> dict | None:
    """The JSON at ``path``, or None where the job has not finished."""
    return json.loads(path.read_text()) if path.is_file() else None


def cell(values: list[float], diverged: int = 0) -> dict[str, float] | None:
    """Mean ± SE and median over seeds (None where no seed finished); ``diverged``: the
    seeds with episodes terminated at ``max_separation``."""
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
                    result = json.loads(learner.read_text())
                    cells[(job.flow, float(result["phi"]))].append(result)
            elif (result := _load(job.path(plan.jobs_dir) / "eval.json")) is not None:
                cells[(job.flow, job.phi)].append(result)
        out[method] = cells
    return out


def results(loaded: Loaded, metric: str = "return_paper") -> Results:
    """method → (flow, φ) → mean ± SE over seeds of ``metric`` (of the per-seed means)
    of :func:`load_results`' eval.json files."""
    return {
        method: {
            key: cell([r[metric]["mean"] for r in rs], sum(r["terminated_episodes"] > 0 for r in rs))
            for key, rs in cells.items()
        }
        for method, cells in loaded.items()
    }
