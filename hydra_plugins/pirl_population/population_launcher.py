"""The ``population`` launcher: a Hydra multirun of ``pirl.train`` or ``pirl.evaluate``
whose jobs differ only in batchable keys (the seed, the gains, the learning rate, the
entropy weight: :data:`pirl.agents.population.BATCHABLE`) runs them as one population
in one process, instead of one interpreter per job.

It composes every job's config as Hydra's basic launcher does and checks it as its own
run would: a job that fails validation fails alone, with its error. It then groups the
jobs that can share a population; a group of one (or a job whose agent trains its own
way, ``ap_paper``) runs as a basic job. Every job's directory is written as the basic
launcher writes it (``.hydra/``, the job log, ``resolved_config.yaml``, ``eval.json``,
``checkpoint.pt``, the curve), and one ``JobReturn`` comes back per job, so
``pirl.summarize`` reads a population's sweep as any other. ``n_groups_parallel``
groups run at a time, in joblib's worker processes.
"""

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, configure_log, filter_overrides, run_job, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, open_dict

log = logging.getLogger(__name__)


@dataclass
class PopulationLauncherConf:
    _target_: str = "hydra_plugins.pirl_population.population_launcher.PopulationLauncher"
    #: populations (and lone jobs) run at a time, each in a process of its own (1: in this one)
    n_groups_parallel: int = 1


ConfigStore.instance().store(
    group="hydra/launcher", name="pirl_population", node=PopulationLauncherConf, provider="pirl"
)


class PopulationLauncher(Launcher):
    """Hydra's ``Launcher`` interface over :func:`pirl.agents.population.train_population`
    and :func:`~pirl.agents.population.evaluate_population` (see the module doc)."""

    def __init__(self, n_groups_parallel: int = 1) -> None:
        self.n_groups_parallel = n_groups_parallel
        self.config: DictConfig | None = None
        self.task_function: TaskFunction | None = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.task_function, self.hydra_context = config, task_function, hydra_context

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from pirl.validation import check_int

        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        check_int("hydra.launcher.n_groups_parallel", self.n_groups_parallel, low=1, high=1024)
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        log.info("Population launcher: %d jobs, sweep output dir : %s", len(job_overrides), sweep_dir)
        for idx, overrides in enumerate(job_overrides):
            log.info("\t#%d : %s", initial_job_idx + idx, " ".join(filter_overrides(overrides)))
        jobs = [
            _Job(initial_job_idx + idx, list(overrides), self.hydra_context, self.config)
            for idx, overrides in enumerate(job_overrides)
        ]
        groups = self._groups(jobs)
        log.info("Population launcher: %d groups (%s jobs)", len(groups), ", ".join(str(len(g)) for g in groups))
        state = Singleton.get_state()
        tasks = [(group, self.hydra_context, self.config, self.task_function, state) for group in groups]
        if self.n_groups_parallel == 1 or len(tasks) == 1:
            done = [_run_group(*task) for task in tasks]
        else:
            from joblib import Parallel, delayed

            done = Parallel(n_jobs=self.n_groups_parallel, backend="loky")(delayed(_run_group)(*t) for t in tasks)
        returns = {idx: ret for group in done for idx, ret in group}
        return [returns[job.idx] for job in jobs]

    def _groups(self, jobs: list["_Job"]) -> list[list["_Job"]]:
        """The jobs grouped into populations (a job that fails validation alone)."""
        from pirl.agents.population import populations

        valid = [job for job in jobs if not isinstance(job.member, Exception)]
        grouped = populations([job.member for job in valid], _training(self.config)) if valid else []
        return [[valid[i] for i in group] for group in grouped] + [[j] for j in jobs if j not in valid]


def _training(config: DictConfig) -> bool:
    return str(config.hydra.job.name) == "train"


def _sweep_config(hydra_context: HydraContext, config: DictConfig, idx: int, overrides: list[str]) -> DictConfig:
    """A job's config, as Hydra's basic launcher composes it."""
    sweep_config = hydra_context.config_loader.load_sweep_config(config, overrides)
    with open_dict(sweep_config):
        sweep_config.hydra.job.id = f"{sweep_config.hydra.job.name}_{idx}"
        sweep_config.hydra.job.num = idx
    return sweep_config


class _Job:
    """One job of the multirun: its index, overrides, composed config (once, as Hydra's
    basic launcher composes it) and its population member — or the ``ValueError`` that
    refuses it, its own run's validation."""

    def __init__(self, idx: int, overrides: list[str], hydra_context: HydraContext, config: DictConfig):
        from pirl.agents.population import member
        from pirl.checkpoint import evaluation_config

        self.idx, self.overrides = idx, overrides
        self.sweep_config = _sweep_config(hydra_context, config, idx, overrides)
        HydraConfig.instance().set_config(self.sweep_config)
        cfg = self.sweep_config.copy()
        with open_dict(cfg):
            del cfg["hydra"]
        training = _training(config)
        try:
            if not training:
                cfg = evaluation_config(cfg, overrides)
            self.member: Any = member(cfg, Path("."), training=training)
        except ValueError as err:
            self.member = err


def _run_group(group, hydra_context, config, task_function, singleton_state) -> list[tuple[int, JobReturn]]:
    """Run one group: a lone job as Hydra's basic launcher would, a population as one run."""
    setup_globals()
    Singleton.set_state(singleton_state)
    if len(group) == 1:
        (job,) = group
        return [(job.idx, _run_job(job, hydra_context, task_function))]
    return _run_population(group, hydra_context)


def _run_job(job: "_Job", hydra_context: HydraContext, task_function: TaskFunction) -> JobReturn:
    """``task_function`` on the job's config, in its directory, as Hydra's basic launcher runs it."""
    HydraConfig.instance().set_config(job.sweep_config)
    return run_job(
        hydra_context=hydra_context,
        config=job.sweep_config,
        task_function=task_function,
        job_dir_key="hydra.sweep.dir",
        job_subdir_key="hydra.sweep.subdir",
    )


def _run_population(group: list[_Job], hydra_context: HydraContext) -> list[tuple[int, JobReturn]]:
    """Prepare every member's directory through Hydra's ``run_job`` (its ``.hydra/`` and job
    log), then train or evaluate the members as one population."""
    from pirl.agents.population import evaluate_population, train_population
    from pirl.cli import JOB_FAILED, JobError, summary_line

    returns, members, logs = [], [], []
    for job in group:
        prepared: dict[str, Any] = {}

        def prepare(cfg: DictConfig, prepared=prepared) -> None:
            prepared["dir"] = Path(HydraConfig.get().runtime.output_dir)

        ret = _run_job(job, hydra_context, prepare)
        job.member.out_dir = prepared["dir"]
        returns.append((job.idx, ret))
        members.append(job.member)
        logs.append(prepared["dir"] / f"{job.sweep_config.hydra.job.name}.log")
    handlers = _member_logs(logs)
    try:
        training = _training(group[0].sweep_config)
        results = (train_population if training else evaluate_population)(members)
        for (_, ret), result in zip(returns, results, strict=True):
            ret.status, ret.return_value = JobStatus.COMPLETED, None
            print(summary_line(result))  # what each job's CLI prints
    except Exception as err:
        user = isinstance(err, ValueError)
        log.error("%s%s: %s", JOB_FAILED, type(err).__name__, err, exc_info=not user)
        for _, ret in returns:
            ret.status, ret.return_value = JobStatus.FAILED, JobError(f"error: {err}") if user else err
    finally:
        for handler in handlers:
            logging.getLogger().removeHandler(handler)
            handler.close()
    return returns


def _member_logs(paths: list[Path]) -> list[logging.Handler]:
    """Every member's job log receives the population's log lines (the run is theirs)."""
    handlers = []
    root = logging.getLogger()
    formatter = next((h.formatter for h in root.handlers if isinstance(h, logging.FileHandler)), None)
    existing = {Path(h.baseFilename) for h in root.handlers if isinstance(h, logging.FileHandler)}
    for path in paths:
        if path.resolve() in existing:
            continue
        handler = logging.FileHandler(path)
        handler.setFormatter(formatter)
        handler.setLevel(logging.INFO)
        root.addHandler(handler)
        handlers.append(handler)
    return handlers
