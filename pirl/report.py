"""``python -m pirl.report``: the paper's Table II and figures, with ours beside them.

Examples::

    python -m pirl.report                          # experiment=paper at the paper's sizes
    python -m pirl.report report.quick=true        # every size shrunk: a smoke run
    python -m pirl.report report.launcher=slurm    # the same sweeps on a SLURM cluster

Every training and evaluation is a job of a Hydra multirun (``python -m pirl.train -m``
or ``python -m pirl.evaluate -m``) over flow × φ × seed, launched through
``hydra/launcher=<report.launcher>`` into ``<run dir>/jobs/<method>/<flow>/phi_<φ>/seed_<s>/``.
A job whose ``eval.json`` is there is reused, so a report interrupted at any point
continues where it stopped and a finished one recomputes nothing. The figures cache
their simulations under ``<run dir>/data/``. The run directory then holds
``REPORT.md``, ``table2.csv`` and one PNG per figure.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import json
import logging
import math
import os
import platform
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import MISSING, DictConfig
from tqdm.auto import tqdm

from pirl import figures as figs
from pirl.cli import report_errors
from pirl.io import atomic_write_bytes, write_json
from pirl.physics.flows import flow_config
from pirl.schema import CONFIG_PATH
from pirl.stats import mean_se
from pirl.validation import check_choice, check_int

log = logging.getLogger(__name__)


@dataclass
class RowConfig:
    """One row of Table II: a flow, a gain and the paper's figures there."""

    flow: str = MISSING
    phi: float = MISSING
    paper_pc: float = MISSING
    paper_ap: float = MISSING


@dataclass
class MethodConfig:
    """A multirun of ``pirl.<entry>`` with ``overrides`` over flow × φ × seed: the rows'
    flows and gains (plus ``extra_phis``), φ set through ``phi_key`` (null: no gain,
    one job per flow and seed). ``learners`` trains all seeds and gains of a flow in
    one ``ap_paper`` job; ``checkpoint_from`` evaluates another method's actors;
    ``column: false`` lists the method among the references instead of in Table II."""

    label: str = MISSING
    entry: str = MISSING
    overrides: list[str] = field(default_factory=list)
    phi_key: str | None = None
    extra_phis: dict[str, list[float]] = field(default_factory=dict)
    learners: bool = False
    checkpoint_from: str | None = None
    column: bool = True
    #: the flows (null: the rows' flows and those of ``extra_phis``)
    flows: list[str] | None = None


@dataclass
class SizeConfig:
    """Seeds per cell, evaluation episodes per seed, training episodes per run,
    whether the methods' ``extra_phis`` (the references) are run, and the episode
    length T of every job (null: the flow's)."""

    seeds: int = 5
    eval_episodes: int = 1000
    train_episodes: int = 250
    ap_paper_episodes: int = 250
    extra_phis: bool = True
    horizon: float | None = None


@dataclass
class FiguresConfig:
    """Which trained runs the figures show: Fig. sep compares ``sep_methods`` at the row
    ``phi[flow]`` of every flow; Figs. return and pen_n_sep show ``flow`` at that row,
    Fig. short every row of ``flow`` (seed 0's runs)."""

    flow: str = "abc"
    phi: dict[str, float] = field(default_factory=lambda: {"bk_colored": 0.574, "abc": 1.1})
    sep_methods: list[str] = field(default_factory=lambda: ["ap", "a2c", "ppo"])


@dataclass
class ExperimentConfig:
    """The rows, the methods (columns) and the sizes of a report."""

    name: str = MISSING
    rows: list[RowConfig] = field(default_factory=list)
    methods: dict[str, MethodConfig] = field(default_factory=dict)
    full: SizeConfig = field(default_factory=SizeConfig)
    quick: SizeConfig = field(default_factory=SizeConfig)
    figures: FiguresConfig = field(default_factory=FiguresConfig)


@dataclass
class ReportSettings:
    """``quick`` shrinks every size; ``launcher`` is the ``hydra/launcher`` of the sweeps
    (``local``: joblib over the local cores, ``slurm``, ``ray_cluster``; null: Hydra's
    basic launcher, one job after another)."""

    quick: bool = False
    launcher: str | None = "local"
    #: multiruns launched at once (each runs its jobs through the launcher)
    parallel: int = 2


@dataclass
class ReportRunConfig:
    """The schema of ``python -m pirl.report``."""

    experiment: ExperimentConfig = MISSING
    report: ReportSettings = field(default_factory=ReportSettings)
    #: torch threads of the figures' simulations (the jobs set their own)
    threads: int = 1


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(group="experiment", name="base_experiment", node=ExperimentConfig)
    cs.store(name="report_schema", node=ReportRunConfig)


register_configs()


def _phi_str(phi: float) -> str:
    """φ as it appears in overrides and job directory names (Hydra prints floats so)."""
    return repr(float(phi))


@dataclass
class Job:
    """One Hydra job of a method's multirun."""

    method: str
    flow: str
    phi: float | None
    seed: int

    def path(self, jobs_dir: Path) -> Path:
        phi = "" if self.phi is None else f"phi_{_phi_str(self.phi)}/"
        return jobs_dir / self.method / self.flow / f"{phi}seed_{self.seed}"


def method_flows(experiment: DictConfig, method: str, extra_phis: bool) -> list[str]:
    """The flows a method's jobs run: its own ``flows``, else the rows' flows and, with
    ``extra_phis``, those of its extra gains."""
    spec = experiment.methods[method]
    if spec.flows:
        return list(spec.flows)
    rows = [r.flow for r in experiment.rows]
    return list(dict.fromkeys([*rows, *(spec.extra_phis if extra_phis else ())]))


@dataclass
class Plan:
    """The jobs a report needs, and how to launch each method's sweep."""

    cfg: DictConfig
    jobs_dir: Path

    @property
    def sizes(self):
        return self.cfg.experiment.quick if self.cfg.report.quick else self.cfg.experiment.full

    @property
    def seeds(self) -> list[int]:
        return list(range(self.sizes.seeds))

    def row_phis(self, flow: str) -> list[float]:
        return [float(r.phi) for r in self.cfg.experiment.rows if r.flow == flow]

    @property
    def flows(self) -> list[str]:
        """The rows' flows, in order."""
        return list(dict.fromkeys(r.flow for r in self.cfg.experiment.rows))

    def extra_phis(self, method: str) -> dict[str, list[float]]:
        return dict(self.cfg.experiment.methods[method].extra_phis) if self.sizes.extra_phis else {}

    def method_flows(self, method: str) -> list[str]:
        return method_flows(self.cfg.experiment, method, extra_phis=self.sizes.extra_phis)

    def phis(self, method: str, flow: str) -> list[float | None]:
        if self.cfg.experiment.methods[method].phi_key is None:
            return [None]
        return sorted(set(self.row_phis(flow)) | {float(p) for p in self.extra_phis(method).get(flow, [])})

    def jobs(self, method: str) -> list[Job]:
        if self.cfg.experiment.methods[method].learners:
            return [Job(method, flow, None, 0) for flow in self.method_flows(method)]
        return [
            Job(method, flow, phi, seed)
            for flow in self.method_flows(method)
            for phi in self.phis(method, flow)
            for seed in self.seeds
        ]

    def common_overrides(self, spec) -> list[str]:
        out = [f"eval.episodes={self.sizes.eval_episodes}", "logger=none"]
        if self.sizes.horizon is not None:
            out.append(f"flow.horizon={self.sizes.horizon}")
        if spec.entry == "train":
            episodes = self.sizes.ap_paper_episodes if spec.learners else self.sizes.train_episodes
            out.append(f"train.episodes={episodes}")
        if not any(o in ("baseline=critic", "baseline=none") for o in spec.overrides):
            out.append(f"baseline.cache_dir={self.jobs_dir / 'cache'}")
        if self.cfg.report.launcher:
            out.append(f"hydra/launcher={self.cfg.report.launcher}")
        return out


def _missing_groups(jobs: Iterable[Job], jobs_dir: Path) -> list[tuple[str, list[float | None], list[int]]]:
    """The unfinished jobs as (flow, gains, seeds) products, as few as possible: gains
    missing the same seeds of one flow share one multirun."""
    by_phi: dict[tuple[str, float | None], list[int]] = defaultdict(list)
    for job in jobs:
        if not (job.path(jobs_dir) / "eval.json").is_file():
            by_phi[(job.flow, job.phi)].append(job.seed)
    groups: dict[tuple[str, tuple[int, ...]], list[float | None]] = defaultdict(list)
    for (flow, phi), seeds in by_phi.items():
        groups[(flow, tuple(seeds))].append(phi)
    return [(flow, phis, list(seeds)) for (flow, seeds), phis in groups.items()]


def _launch(cmd: list[str], log_path: Path) -> int:
    log.info("launching %s", " ".join(cmd))
    with open(log_path, "ab") as out:
        return subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, check=False).returncode


def _method_overrides(plan: Plan, method: str, flow: str, phis: list[float | None], seeds: list[int]) -> list[str]:
    spec = plan.cfg.experiment.methods[method]
    sweep_dir = plan.jobs_dir / method / flow
    out = [*spec.overrides, *plan.common_overrides(spec), f"flow={flow}", f"hydra.sweep.dir={sweep_dir}"]
    if spec.learners:
        phi_list = ",".join(_phi_str(p) for p in plan.row_phis(flow))
        return [*out, f"agent.learners={plan.sizes.seeds}", f"agent.phis=[{phi_list}]", "hydra.sweep.subdir=seed_0"]
    out.append(f"seed={','.join(map(str, seeds))}")
    if phis == [None]:
        return [*out, "hydra.sweep.subdir=seed_${seed}"]
    key = spec.phi_key
    out += [f"{key}={','.join(_phi_str(p) for p in phis)}", f"hydra.sweep.subdir=phi_${{{key}}}/seed_${{seed}}"]
    if spec.checkpoint_from:
        source = plan.jobs_dir / spec.checkpoint_from / "${flow.name}" / f"phi_${{{key}}}" / "seed_${seed}"
        out.append(f"agent.checkpoint={source}/checkpoint.pt")
    return out


def run_jobs(plan: Plan, progress: bool = True) -> dict[str, int]:
    """Launch every unfinished job, ``report.parallel`` multiruns at a time (first the
    methods that train the most per job, and a method whose ``checkpoint_from`` needs
    another's actors only once that one is done); return the jobs run and reused."""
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
                (method, flow, _method_overrides(plan, method, flow, phis, seeds), len(phis) * len(seeds))
                for method in phase
                for flow, phis, seeds in _missing_groups(plan.jobs(method), plan.jobs_dir)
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


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _cell(values: list[float], diverged: int = 0) -> dict[str, float] | None:
    """Mean ± SE over seeds; ``diverged``: the seeds with episodes terminated at
    ``max_separation``."""
    if not values:
        return None
    mean, se = mean_se(values)
    return {"mean": mean, "se": se, "n": len(values), "diverged": diverged}


def load_results(plan: Plan) -> dict[str, dict[tuple[str, float | None], list[dict]]]:
    """method → (flow, φ) → the ``eval.json`` of every finished seed (ap_paper: learner)."""
    out: dict[str, dict[tuple[str, float | None], list[dict]]] = {}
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


def results(loaded: dict, metric: str = "return_paper") -> dict[str, dict[tuple[str, float | None], dict]]:
    """method → (flow, φ) → mean ± SE over seeds of ``metric`` (of the per-seed means)
    of :func:`load_results`' eval.json files."""
    return {
        method: {
            key: _cell([r[metric]["mean"] for r in rs], sum(r["terminated_episodes"] > 0 for r in rs))
            for key, rs in cells.items()
        }
        for method, cells in loaded.items()
    }


def divergence(plan: Plan, res: dict) -> str:
    """Which methods lost the target in some seeds (episodes terminated at max_separation)."""
    counts = []
    for method, spec in plan.cfg.experiment.methods.items():
        cells = [c for c in res[method].values() if c]
        diverged, seeds = sum(c["diverged"] for c in cells), sum(c["n"] for c in cells)
        if diverged:
            counts.append(f"{spec.label} {diverged} of {seeds}")
    if not counts:
        return "No evaluation episode of any seed was terminated at `max_separation`."
    return (
        "Seeds whose evaluation had episodes terminated at `max_separation` (a policy that lost "
        f"its target, whose cost then dominates the mean): {', '.join(counts)}."
    )


def _fmt(cell: dict | None, signed: bool = False) -> str:
    if cell is None:
        return "failed"
    se = "" if math.isnan(cell["se"]) else f" ± {cell['se']:.4f}"
    return f"{cell['mean']:{'+' if signed else ''}.4f}{se}"


def table2(plan: Plan, res: dict) -> tuple[str, str]:
    """Table II extended, as markdown and as CSV."""
    methods = {name: spec for name, spec in plan.cfg.experiment.methods.items() if spec.column}
    header = ["flow", "φ", "paper PC", "paper AP", *(m.label for m in methods.values()), "AP − PC", "paper AP − PC"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["flow", "phi", "paper_pc", "paper_ap", *(f"{m}_{s}" for m in methods for s in ("mean", "se"))])
    for row in plan.cfg.experiment.rows:
        key = (row.flow, float(row.phi))
        cells = [res[m].get(key) for m in methods]
        pc, ap = res["pc"].get(key), res["ap"].get(key)
        gain = {"mean": ap["mean"] - pc["mean"], "se": (ap["se"] ** 2 + pc["se"] ** 2) ** 0.5} if pc and ap else None
        out = [row.flow, f"{row.phi:g}", f"{row.paper_pc:.5f}", f"{row.paper_ap:.5f}", *map(_fmt, cells)]
        out += [_fmt(gain, signed=True), f"{row.paper_ap - row.paper_pc:+.4f}"]
        lines.append("| " + " | ".join(out) + " |")
        flat = [v for c in cells for v in ((c["mean"], c["se"]) if c else ("", ""))]
        writer.writerow([row.flow, row.phi, row.paper_pc, row.paper_ap, *flat])
    return "\n".join(lines) + "\n", buffer.getvalue()


def references(plan: Plan, res: dict, discounted: dict) -> str:
    """The best constant gain of each row flow (over PC's gains), then every cell
    outside Table II (other flows, methods with ``column: false``), in both metrics."""
    lines = [
        "| flow | controller | φ | return_paper | return_discounted |",
        "|---|---|---|---|---|",
    ]
    for flow in plan.flows:
        candidates = {phi: c for (f, phi), c in res["pc"].items() if f == flow and c}
        if candidates:
            best = max(candidates, key=lambda p: candidates[p]["mean"])
            gains = ", ".join(f"{p:g}" for p in sorted(candidates))
            lines.append(
                f"| {flow} | best PC over φ ∈ {{{gains}}} | {best:g} | {_fmt(candidates[best])} | "
                f"{_fmt(discounted['pc'][(flow, best)])} |"
            )
    for method, spec in plan.cfg.experiment.methods.items():
        for key, cell in sorted(res[method].items(), key=lambda kv: (kv[0][0], kv[0][1] or 0.0)):
            flow, phi = key
            if not spec.column or flow not in plan.flows:
                gain = "—" if phi is None else f"{phi:.4g}"
                lines.append(f"| {flow} | {spec.label} | {gain} | {_fmt(cell)} | {_fmt(discounted[method][key])} |")
    return "\n".join(lines) + "\n"


def make_figures(plan: Plan, out_dir: Path) -> list[figs.Figure]:
    """The paper's figures, from the flows alone and from the report's trained runs."""
    cfg, quick = plan.cfg.experiment.figures, plan.cfg.report.quick

    def ap_job(flow: str, phi: float) -> Path:
        return Job("ap", flow, float(phi), 0).path(plan.jobs_dir)

    methods = plan.cfg.experiment.methods
    runs = {
        flow: {
            methods[m].label: [Job(m, flow, float(phi), s).path(plan.jobs_dir) for s in plan.seeds]
            for m in cfg.sep_methods
        }
        for flow, phi in cfg.phi.items()
    }
    phi = float(cfg.phi[cfg.flow])
    return [
        figs.make_s_dist(out_dir, quick=quick),
        figs.make_return_val(out_dir, quick=quick),
        figs.make_sep(out_dir, quick=quick, runs=runs),
        figs.make_return(out_dir, quick=quick, job=ap_job(cfg.flow, phi), phi=phi),
        figs.make_short(out_dir, quick=quick, jobs={p: ap_job(cfg.flow, p) for p in plan.row_phis(cfg.flow)}),
        figs.make_pen_n_sep(out_dir, quick=quick, job=ap_job(cfg.flow, phi), phi=phi),
        figs.make_abc(out_dir, quick=quick),
    ]


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent
        )
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _machine() -> str:
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}"


def write_report(cfg: DictConfig, out_dir: Path, progress: bool = True) -> dict[str, Any]:
    """Run the missing jobs, make the figures, write ``REPORT.md``; return what was done."""
    validate(cfg)
    start = time.perf_counter()
    plan = Plan(cfg, out_dir / "jobs")
    counts = run_jobs(plan, progress)
    loaded = load_results(plan)
    res = results(loaded)
    table_md, table_csv = table2(plan, res)
    atomic_write_bytes(out_dir / "table2.csv", table_csv.encode())
    figures = make_figures(plan, out_dir)
    seconds = time.perf_counter() - start
    runs = _record_run(out_dir, {**counts, "seconds": round(seconds, 1)})
    refs = references(plan, res, results(loaded, "return_discounted"))
    text = render(cfg, plan, table_md + "\n" + divergence(plan, res) + "\n", refs, figures, runs)
    atomic_write_bytes(out_dir / "REPORT.md", text.encode())
    return {**counts, "seconds": seconds, "figures": [f.path.name for f in figures]}


#: The Hydra plugin (module under ``hydra_plugins``) each launcher config needs.
LAUNCHER_PLUGINS = {
    "local": "hydra_joblib_launcher",
    "joblib": "hydra_joblib_launcher",
    "slurm": "hydra_submitit_launcher",
    "submitit_local": "hydra_submitit_launcher",
    "submitit_slurm": "hydra_submitit_launcher",
    "ray_cluster": "hydra_ray_launcher",
}


def _check_launcher(launcher: str | None) -> None:
    """The sweeps' launcher must be installed: a missing plugin would fail every job."""
    plugin = LAUNCHER_PLUGINS.get(launcher)
    if plugin is not None and importlib.util.find_spec(f"hydra_plugins.{plugin}") is None:
        raise ValueError(
            f"report.launcher={launcher} needs the Hydra plugin {plugin.replace('_', '-')} "
            "(pip install -e '.[sweep]'); or report.launcher=null for Hydra's basic launcher"
        )


def validate(cfg: DictConfig) -> None:
    """Range checks before any job is launched."""
    _check_launcher(cfg.report.launcher)
    check_int("report.parallel", cfg.report.parallel, low=1, high=1024)
    for name in ("full", "quick"):
        sizes = cfg.experiment[name]
        check_int(f"experiment.{name}.seeds", sizes.seeds, low=1, high=1000)
        for key in ("eval_episodes", "train_episodes", "ap_paper_episodes"):
            check_int(f"experiment.{name}.{key}", sizes[key], low=1, high=10**7)
        if sizes.horizon is not None:  # on every flow a job of any method runs
            methods = cfg.experiment.methods
            flows = {flow for m in methods for flow in method_flows(cfg.experiment, m, sizes.extra_phis)}
            for flow in sorted(flows):
                try:
                    flow_config(flow, horizon=sizes.horizon)
                except ValueError as err:
                    raise ValueError(f"experiment.{name}.horizon: {err}") from None
    for method, spec in cfg.experiment.methods.items():
        check_choice(f"experiment.methods.{method}.entry", spec.entry, ("train", "evaluate"))
        if spec.checkpoint_from is not None and spec.checkpoint_from not in cfg.experiment.methods:
            raise ValueError(
                f"experiment.methods.{method}.checkpoint_from must be one of {list(cfg.experiment.methods)}, "
                f"got {spec.checkpoint_from!r}"
            )
    for required in ("pc", "ap"):
        if required not in cfg.experiment.methods:
            raise ValueError(f"experiment.methods must include {required!r} (Table II's PC and AP columns)")
    if not cfg.experiment.rows:
        raise ValueError("experiment.rows must list at least one (flow, phi) row")
    figures = cfg.experiment.figures
    rows = {(r.flow, float(r.phi)) for r in cfg.experiment.rows}
    for flow, phi in figures.phi.items():
        if (flow, float(phi)) not in rows:
            raise ValueError(f"experiment.figures.phi.{flow} must be the gain of one of the rows, got {phi!r}")
    check_choice("experiment.figures.flow", figures.flow, list(figures.phi))
    for method in figures.sep_methods:
        check_choice("experiment.figures.sep_methods", method, list(cfg.experiment.methods))


def _record_run(out_dir: Path, entry: dict) -> list[dict]:
    """Append this run (date, commit, machine, jobs, seconds) to ``runs.json``; return them all."""
    path = out_dir / "runs.json"
    runs = json.loads(path.read_text()) if path.is_file() else []
    runs.append({"date": time.strftime("%Y-%m-%d %H:%M"), "commit": _commit(), "machine": _machine(), **entry})
    write_json(path, runs)
    return runs


def render(cfg, plan: Plan, table_md: str, refs_md: str, figures, runs: list[dict]) -> str:
    sizes = plan.sizes
    episode_length = "" if sizes.horizon is None else f" of T = {sizes.horizon:g}, not the flow's own"
    command = (
        f"python -m pirl.report experiment={cfg.experiment.name}{' report.quick=true' if cfg.report.quick else ''}"
    )
    parts = [
        f"# {cfg.experiment.name}: Table II and figures{' (quick)' if cfg.report.quick else ''}",
        "",
        f"Produced by `{command}`; its runs in this directory (`runs.json`):",
        "",
        *(
            f"- {r['date']}, commit `{r['commit']}`, {r['machine']}: {r['jobs_run']} jobs run, "
            f"{r['jobs_reused']} reused, {r['seconds']:.0f} s"
            for r in runs
        ),
        "",
        "## Table II, extended",
        "",
        f"`return_paper` (the paper's metric: the undiscounted sum of the step rewards over an "
        f"episode{episode_length}), mean ± SE over {sizes.seeds} seeds, each seed a "
        f"{sizes.eval_episodes}-episode "
        f"evaluation of the deterministic policy; learning agents trained for {sizes.train_episodes} "
        f"episodes (`ap_paper`: {sizes.ap_paper_episodes}). Columns: the paper's PC and AP, then ours: "
        "PC (prescribed control at φ), the actor-physicist (A2C with the physicist at φ as the "
        "baseline), `ap_paper` (the authors' algorithm), A2C and PPO with learned critics "
        "(actors started at the gain φ), PPO with the physicist, and the hybrid (the "
        "actor-physicist's actor with the fixed-φ fallback). AP − PC compares gains over PC "
        "measured in one simulator, the comparison DESIGN.md asks for.",
        "",
        table_md,
        "References, mean ± SE over seeds: the best constant gain of each flow, and white BK's "
        "prescribed control at φ* beside its known optimum. The Riccati control maximises the "
        "discounted return (`return_discounted`, Σ γ^k r_k with γ = e^{−νΔ}), the objective it "
        "solves; `return_paper` is the undiscounted sum, for which neither is optimal.",
        "",
        refs_md,
    ]
    for fig in figures:
        parts += [f"## Fig. {fig.name}", "", f"![{fig.name}]({fig.path.name})", "", fig.caption, ""]
    return "\n".join(parts)


@hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name="report")
@report_errors
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(check_int("threads", cfg.threads, low=1, high=1024))
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    done = write_report(cfg, out_dir)
    print(
        f"wrote {out_dir / 'REPORT.md'}: {done['jobs_run']} jobs run, {done['jobs_reused']} reused, "
        f"{len(done['figures'])} figures, {done['seconds']:.0f} s"
    )


if __name__ == "__main__":
    main()
