"""The paper's Table II and figures, with ours beside them: ``python -m pirl.report``.

A report is a run directory that holds

- ``jobs/<method>/<flow>/phi_<φ>/seed_<s>/``: every training and evaluation the
  experiment (``conf/experiment/<name>.yaml``) asks for, each a job of a Hydra multirun
  (``python -m pirl.train -m`` or ``python -m pirl.evaluate -m``) over flow × φ × seed,
  launched through ``hydra/launcher=<report.launcher>`` (:mod:`~.plan`, :mod:`~.jobs`);
- ``table2.csv`` and ``REPORT.md``: Table II extended, each cell the mean ± SE over
  seeds of the jobs' ``eval.json`` (:mod:`~.results`, :mod:`~.tables`), the references,
  then one PNG per figure with its caption (:mod:`~.figures`, :mod:`~.render`);
- ``data/``: the figures' simulations (:mod:`~.cache`), and ``runs.json``, the report's
  own runs.

A job whose ``eval.json`` is there is reused and a figure whose inputs are unchanged
reads its cache, so a report interrupted at any point continues where it stopped and a
finished one recomputes nothing. :mod:`~.validate` holds the config's rules,
:mod:`~.schema` its dataclasses, :mod:`~.cli` the command line.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig

from pirl.io import atomic_write_bytes
from pirl.report.figures.abc import make_abc
from pirl.report.figures.ap_paper_gains import make_ap_paper_gains
from pirl.report.figures.common import Figure
from pirl.report.figures.hybrid_grid import make_hybrid_grid
from pirl.report.figures.pen_n_sep import make_pen_n_sep
from pirl.report.figures.return_val import make_return_val
from pirl.report.figures.returns import make_return
from pirl.report.figures.s_dist import make_s_dist
from pirl.report.figures.sep import make_sep
from pirl.report.figures.short import make_short
from pirl.report.figures.swarm import make_swarm_abc, make_swarm_cost
from pirl.report.figures.tail import make_tail
from pirl.report.jobs import run_jobs
from pirl.report.plan import Job, Plan
from pirl.report.render import record_run, render
from pirl.report.results import Loaded, load_results, results
from pirl.report.schema import register_configs
from pirl.report.swarm import swarm_methods, swarm_table
from pirl.report.tables import differences, divergence, open_questions, references, regret, table2
from pirl.report.validate import validate

register_configs()  # the schemas conf/report.yaml builds on, before anything composes it


def make_figures(plan: Plan, out_dir: Path, loaded: Loaded | None = None) -> list[Figure]:
    """The paper's figures, from the flows alone and from the report's trained runs
    (the jobs of ``experiment.figures``, seed 0's for those of one job); with ``loaded``
    (:func:`load_results`) and ``experiment.figures.hybrid_grid``, the hybrid's grid beside
    that row's columns."""
    cfg, quick = plan.cfg.experiment.figures, plan.cfg.report.quick

    def job(method: str, flow: str, phi: float | None, seed: int = 0) -> Path:
        return Job(method, flow, None if phi is None else float(phi), seed).path(plan.jobs_dir)

    def finished(path: Path) -> bool:
        return (path / "eval.json").is_file()

    methods = plan.cfg.experiment.methods
    runs = {}
    for flow, phi in cfg.phi.items():
        # Fig. sep shows the seeds that finished (its caption counts them per method)
        jobs = {methods[m].label: [job(m, flow, phi, s) for s in plan.seeds] for m in cfg.sep_methods}
        runs[flow] = {label: done for label, paths in jobs.items() if (done := [p for p in paths if finished(p)])}
    phi = float(cfg.phi[cfg.flow])
    needed = [job("ap", cfg.flow, p) for p in {phi, *plan.row_phis(cfg.flow)}]
    needed += [job(m, cfg.flow, phi) for m in cfg.wide_methods]
    if missing := [str(path.relative_to(plan.jobs_dir)) for path in needed if not finished(path)]:
        raise ValueError(
            f"the figures need the actor-physicist jobs {', '.join(sorted(missing))}, which did not finish "
            f"(their multirun's log is under {plan.jobs_dir / 'logs'}): table2.csv is written; run the report "
            "again to retry them"
        )
    learners = {
        flow: path
        for m in methods
        if methods[m].learners
        for flow in plan.method_flows(m)
        if finished(path := job(m, flow, None))
    }
    # Fig. tail pools the seeds that every one of its methods finished (the same noise for all)
    tail_methods = ["ap", *cfg.wide_methods]
    seeds = [s for s in plan.seeds if all(finished(job(m, cfg.flow, phi, s)) for m in tail_methods)]
    tail_jobs = {methods[m].label: [job(m, cfg.flow, phi, s) for s in seeds] for m in tail_methods}
    wide = {methods[m].label: job(m, cfg.flow, phi) for m in cfg.wide_methods}
    grid = []
    if cfg.hybrid_grid and loaded is not None:
        ap_jobs = [p for s in plan.seeds if finished(p := job("ap", cfg.flow, phi, s))]
        key = (cfg.flow, phi)
        references = {
            methods[m].label: [r["return_paper"]["mean"] for r in loaded[m].get(key, [])] for m in cfg.hybrid_grid
        }
        episodes = plan.sizes.eval_episodes
        grid = [make_hybrid_grid(out_dir, jobs=ap_jobs, phi=phi, references=references, episodes=episodes)]
    swarm = []
    if swarm_methods(plan) and loaded is not None:
        swarm = [f for f in (make_swarm_cost(out_dir, plan, loaded), make_swarm_abc(out_dir)) if f is not None]
    return [
        make_s_dist(out_dir, quick=quick),
        make_return_val(out_dir, quick=quick),
        make_sep(out_dir, quick=quick, runs=runs),
        make_return(out_dir, quick=quick, job=job("ap", cfg.flow, phi), phi=phi),
        make_short(out_dir, quick=quick, jobs={p: job("ap", cfg.flow, p) for p in plan.row_phis(cfg.flow)}),
        make_pen_n_sep(out_dir, quick=quick, job=job("ap", cfg.flow, phi), phi=phi, wide=wide),
        *([make_tail(out_dir, quick=quick, jobs=tail_jobs, phi=phi)] if wide else []),
        *grid,
        make_abc(out_dir, quick=quick),
        *([make_ap_paper_gains(out_dir, jobs=learners)] if learners else []),
        *swarm,
    ]


def write_report(
    cfg: DictConfig, out_dir: Path, progress: bool = True, launcher_options: Sequence[str] = ()
) -> dict[str, Any]:
    """Validate ``cfg`` (``conf/report.yaml`` composed), run the missing jobs (their
    multiruns with the ``hydra.launcher.*`` overrides ``launcher_options``), make the
    figures (on ``cfg.threads`` torch threads), write ``table2.csv`` and ``REPORT.md``
    in ``out_dir``; return the jobs run and reused, the seconds and the figures' files."""
    validate(cfg, launcher_options)
    torch.set_num_threads(cfg.threads)
    start = time.perf_counter()
    plan = Plan(cfg, out_dir / "jobs", tuple(launcher_options))
    load_results(plan)  # an eval.json of an earlier pirl fails here, before any job runs
    counts = run_jobs(plan, progress)
    loaded = load_results(plan)
    res = results(loaded)
    table_md, table_csv = table2(plan, res)
    atomic_write_bytes(out_dir / "table2.csv", table_csv.encode())
    figures = make_figures(plan, out_dir, loaded)
    seconds = time.perf_counter() - start
    runs = record_run(out_dir, {**counts, "seconds": round(seconds, 1)})
    refs = references(plan, res, results(loaded, "return_discounted"))
    table_md += "\n" + divergence(plan, res) + "\n"
    text = render(
        cfg,
        plan,
        table_md,
        refs,
        figures,
        runs,
        regret(plan, loaded),
        differences(plan, loaded),
        swarm_table(plan, loaded),
        open_questions(plan, loaded, res),
    )
    atomic_write_bytes(out_dir / "REPORT.md", text.encode())
    return {**counts, "seconds": seconds, "figures": [f.path.name for f in figures]}
