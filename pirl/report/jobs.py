"""Launching a report's jobs: per phase, ``report.parallel`` multiruns of ``pirl.train``
and as many of ``pirl.evaluate``, each over an explicit job list (``python -m
pirl.<entry> -m hydra/sweeper=pirl_jobs``), ``report.parallel`` at a time, each logging to
``jobs/logs/<phase>-<entry>[-<b>].log``. A job whose ``eval.json`` is there is finished and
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
from pirl.schema import override

log = logging.getLogger(__name__)


def _launch(cmd: list[str], log_path: Path) -> int:
    """Run ``cmd`` with its stdout and stderr appended to ``log_path``; its exit status."""
    log.info("launching %s", " ".join(cmd))
    with open(log_path, "ab") as out:
        return subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, check=False).returncode


def balanced(groups: list[list[list[str]]], bins: int) -> list[list[list[str]]]:
    """``groups`` of jobs (each group the jobs of one method on one flow: a population of
    the launcher, never split) dealt into at most ``bins`` lists of about equal size, the
    largest group first to the smallest list (longest-processing-time first)."""
    out: list[list[list[str]]] = [[] for _ in range(min(bins, len(groups)))]
    for group in sorted(groups, key=len, reverse=True):
        min(out, key=len).extend(group)
    return out


def run_jobs(plan: Plan, progress: bool = True) -> dict[str, int]:
    """Launch every unfinished job (no ``eval.json``): per phase (first the methods that
    need no other's actors, then those whose ``checkpoint_from`` does), the jobs of
    ``pirl.train`` and of ``pirl.evaluate`` each dealt into ``report.parallel`` multiruns
    of about equal size (one in a quick report), a method's jobs on one flow (one population) staying together
    (Hydra's ``pirl_jobs`` sweeper of an explicit job list, ``jobs/logs/<name>.json``),
    and, but in a quick report, one multirun for each job of a ``learners`` method
    (``<phase>-<entry>-<method>-<flow>``: one process of many learners each, the longest
    jobs, launched first); through ``hydra/launcher=<report.launcher>``,
    ``report.parallel`` at a time, so that no core idles while multiruns wait; return the
    jobs run and reused. A failed multirun is logged and leaves its jobs unfinished."""
    methods = plan.cfg.experiment.methods
    parallel = plan.cfg.report.parallel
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
    with ThreadPoolExecutor(max_workers=parallel) as pool:
        for number, phase in enumerate(phases, start=1):
            multiruns: dict[tuple[str, str], list[list[str]]] = {}
            groups: dict[str, dict[tuple[str, str], list[list[str]]]] = defaultdict(lambda: defaultdict(list))
            for method in sorted(phase, key=lambda m: not alone(m)):  # the longest jobs first
                entry = methods[method].entry
                for job in plan.jobs(method):
                    if not (job.path(plan.jobs_dir) / "eval.json").is_file():
                        if alone(method):
                            multiruns[f"phase{number}-{entry}-{method}-{job.flow}", entry] = [plan.job_overrides(job)]
                        else:
                            groups[entry][method, job.flow].append(plan.job_overrides(job))
            for entry, by_group in groups.items():
                # quick: one multirun per entry, whose start would cost more than the balance saves
                dealt = balanced(list(by_group.values()), 1 if plan.cfg.report.quick else parallel)
                for b, jobs in enumerate(dealt):
                    multiruns[f"phase{number}-{entry}" + (f"-{b}" if len(dealt) > 1 else ""), entry] = jobs
            bar.total = run + sum(len(jobs) for jobs in multiruns.values())
            futures = {}
            for (name, entry), jobs in multiruns.items():
                job_file = write_json(logs / f"{name}.json", jobs)
                cmd = [sys.executable, "-m", f"pirl.{entry}", "-m", "hydra/sweeper=pirl_jobs"]
                cmd += [
                    override("hydra.sweeper.jobs", str(job_file)),
                    override("hydra.sweep.dir", str(plan.jobs_dir)),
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
