"""Run directories written by hand for the report's tests: the documented run outputs
(``eval.json``, ``curve.csv``) that the report's tables and Fig. sep read."""

from pathlib import Path

from pirl.curve import LearningCurve
from pirl.io import write_json


def write_eval(
    job: Path,
    paper: float,
    *,
    discounted: float | None = None,
    cut: int = 0,
    sem: float = 0.01,
    seed: int = 0,
    **extra,
):
    """An ``eval.json`` of seed ``seed`` with the per-seed means ``paper`` (``return_paper``)
    and ``discounted`` (``return_discounted``, default ``paper``) over 500 episodes, and the
    ``extra`` keys (a swarm job's ``regret``)."""
    result = {
        "seed": seed,
        "return_paper": {"mean": paper, "sem": sem, "median": paper},
        "return_discounted": {"mean": paper if discounted is None else discounted, "sem": sem, "median": paper},
        "episodes": 500,
        "cut_episodes": cut,
        **extra,
    }
    return write_json(Path(job) / "eval.json", result)


def write_curve(job: Path, episodes: list[int], mean_return: list[float], **columns: list[float]) -> Path:
    """A ``curve.csv`` of one row per iteration (NaN ``mean_return``: no whole episode ended
    in it), with the other ``columns`` given (e.g. a calibrated physicist's constants)."""
    curve = LearningCurve()
    for i, (e, r) in enumerate(zip(episodes, mean_return, strict=True)):
        curve.append(iteration=i + 1, env_steps=0, episodes=e, mean_return=r, **{k: v[i] for k, v in columns.items()})
    return curve.write(job)
