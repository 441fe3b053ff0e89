"""Launching a report's jobs: one subprocess per multirun (``python -m pirl.<entry> -m``),
``report.parallel`` at a time, each logging to ``jobs/logs/<method>-<flow>.log``. A job
whose ``eval.json`` is there is finished and reused, so an interrupted report continues
where it stopped and a finished one launches nothing.
"""

from __future__ import annotations

import logging
import subprocess
import sys
from collections import defaultdict
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from tqdm.auto import tqdm

from pirl.report.plan import Job, Plan

log = logging.getLogger(__name__)


def missing_groups(jobs: Iterable[Job], jobs_dir: Path) -> list[tuple[str, list[float | None], list[int]]]:
    """The unfinished jobs (no ``eval.json``) as (flow, gains, seeds) products, as few as
    possible: gains missing the same seeds of one flow share one multirun."""
    by_phi: dict[tuple[str, float | None], list[int]] = defaultdict(list)
    for job in jobs:
        if not (job.path(jobs_dir) / "eval.json").is_file():
            by_phi[(job.flow, job.phi)].append(job.seed)
    groups: dict[tuple[str, tuple[int, ...]], list[float | None]] = defaultdict(list)
    for (flow, phi), seeds in by_phi.items():
        groups[(flow, tuple(seeds))].append(phi)
    return [(flow, phis, list(seeds)) for (flow, seeds), phis in groups.items()]


def _launch(cmd: list[str], log_path: Path) -> int:
    """Run ``cmd`` with its stdout and stderr appended to ``log_path``; its exit status."""
    log.info("launching %s", " ".join(cmd))
    with open(log_path, "ab") as out:
        return subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, check=False).returncode


def run_jobs(plan: Plan, progress: bool = True) -> dict[str, int]:
    """Launch every unfinished job, ``report.parallel`` multiruns at a time (first the
    methods that train the most per job, and a method whose ``checkpoint_from`` needs
    another's actors only once that one is done); return the jobs run and reused.
    A failed multirun is logged and leaves its jobs unfinished."""
    methods = plan.cfg.experiment.methods
    logs = plan.jobs_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    phases = [
        [m for m in methods if methods[m].checkpoint_from is None],
        [m for m in methods if methods[m].checkpoint_from is not None],
    ]
    needed = sum(len(plan.jobs(m)) for m in methods)
    run = 0
    bar = tqdm(desc="jobs", unit="job", disable=not progress)
    with ThreadPoolExecutor(max_workers=plan.cfg.report.parallel) as pool:
        for phase in phases:
            phase.sort(key=lambda m: (not methods[m].learners, methods[m].entry != "train"))
            sweeps = [
                (method, flow, plan.overrides(method, flow, phis, seeds), len(phis) * len(seeds))
                for method in phase
                for flow, phis, seeds in missing_groups(plan.jobs(method), plan.jobs_dir)
            ]
            bar.total = run + sum(n for *_, n in sweeps)
            futures = {
                pool.submit(
                    _launch,
                    [sys.executable, "-m", f"pirl.{methods[method].entry}", "-m", *overrides],
                    logs / f"{method}-{flow}.log",
                ): (method, flow, n)
                for method, flow, overrides, n in sweeps
            }
            for future in as_completed(futures):
                method, flow, n = futures[future]
                if rc := future.result():
                    log.warning("%s on %s: the multirun exited with status %d (see %s)", method, flow, rc, logs)
                run += n
                bar.update(n)
    bar.close()
    return {"jobs_run": run, "jobs_reused": needed - run}
