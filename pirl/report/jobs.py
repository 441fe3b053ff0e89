"""Launching a report's jobs: per phase, one multirun of ``pirl.train`` and one of
``pirl.evaluate`` over an explicit job list (``python -m pirl.<entry> -m
hydra/sweeper=pirl_jobs``), ``report.parallel`` at a time, each logging to
``jobs/logs/<phase>-<entry>.log``. A job whose ``eval.json`` is there is finished and
reused, so an interrupted report continues where it stopped and a finished one
launches nothing.
"""

from __future__ import annotations

import logging
import subprocess
import sys
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from tqdm.auto import tqdm

from pirl.io import write_json
from pirl.report.plan import Plan

log = logging.getLogger(__name__)


def _launch(cmd: list[str], log_path: Path) -> int:
    """Run ``cmd`` with its stdout and stderr appended to ``log_path``; its exit status."""
    log.info("launching %s", " ".join(cmd))
    with open(log_path, "ab") as out:
        return subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, check=False).returncode


def run_jobs(plan: Plan, progress: bool = True) -> dict[str, int]:
    """Launch every unfinished job (no ``eval.json``): per phase (first the methods that
    need no other's actors, then those whose ``checkpoint_from`` does), one multirun of
    ``pirl.train`` and one of ``pirl.evaluate`` over their jobs (Hydra's ``pirl_jobs``
    sweeper of an explicit job list, ``jobs/logs/<phase>-<entry>.json``), and, but in a
    quick report, one multirun for each job of a ``learners`` method
    (``<phase>-<entry>-<method>-<flow>``: one process of many learners each, the longest
    jobs, launched first so that they run beside the rest), through
    ``hydra/launcher=<report.launcher>``, ``report.parallel`` at a time; return the jobs
    run and reused. A failed multirun is logged and leaves its jobs unfinished."""
    methods = plan.cfg.experiment.methods
    logs = plan.jobs_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    phases = [
        [m for m in methods if methods[m].checkpoint_from is None],
        [m for m in methods if methods[m].checkpoint_from is not None],
    ]
    needed = sum(len(plan.jobs(m)) for m in methods)

    def alone(method: str) -> bool:
        # quick jobs are all short: another multirun would cost more to start than it saves
        return methods[method].learners and not plan.cfg.report.quick

    run = 0
    bar = tqdm(desc="jobs", unit="job", disable=not progress)
    with ThreadPoolExecutor(max_workers=plan.cfg.report.parallel) as pool:
        for number, phase in enumerate(phases, start=1):
            phase.sort(key=lambda m: not methods[m].learners)  # the longest jobs first
            multiruns: dict[tuple[str, str], list[list[str]]] = defaultdict(list)
            for method in phase:
                entry = methods[method].entry
                for job in plan.jobs(method):
                    if not (job.path(plan.jobs_dir) / "eval.json").is_file():
                        name = f"phase{number}-{entry}" + (f"-{method}-{job.flow}" if alone(method) else "")
                        multiruns[name, entry].append(plan.job_overrides(job))
            bar.total = run + sum(len(jobs) for jobs in multiruns.values())
            futures = {}
            for (name, entry), jobs in multiruns.items():
                job_file = write_json(logs / f"{name}.json", jobs)
                cmd = [sys.executable, "-m", f"pirl.{entry}", "-m", "hydra/sweeper=pirl_jobs"]
                cmd += [
                    f"hydra.sweeper.jobs={job_file}",
                    f"hydra.sweep.dir={plan.jobs_dir}",
                    *plan.launcher_overrides(),
                ]
                futures[pool.submit(_launch, cmd, logs / f"{name}.log")] = (name, len(jobs))
            for future in as_completed(futures):
                name, n = futures[future]
                if rc := future.result():
                    log.warning("%s: the multirun exited with status %d (see %s)", name, rc, logs / f"{name}.log")
                run += n
                bar.update(n)
    bar.close()
    return {"jobs_run": run, "jobs_reused": needed - run}
