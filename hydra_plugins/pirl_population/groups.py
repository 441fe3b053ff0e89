"""The population launcher's jobs and groups: a job composed as Hydra's basic launcher
composes it, the jobs grouped into populations (split at ``max_group_size``), and one
group run — a lone job as Hydra's basic launcher runs it, a population as one run — in
whichever process the backend gives it (:mod:`.backends`).
"""

import logging
from collections.abc import Callable
from functools import cached_property
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, run_job, setup_globals
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, open_dict

log = logging.getLogger(__name__)


#: The entries whose jobs join populations (by their ``hydra.job.name``); any other's job
#: runs alone, as Hydra's basic launcher runs it.
POPULATION_ENTRIES = ("train", "evaluate", "swarm")


def training(config: DictConfig) -> bool:
    """Whether the multirun is of ``pirl.train`` (else ``pirl.evaluate``)."""
    return str(config.hydra.job.name) == "train"


def joins_populations(config: DictConfig) -> bool:
    """Whether a job of this config can join a population (:data:`POPULATION_ENTRIES`)."""
    return str(config.hydra.job.name) in POPULATION_ENTRIES


def sweep_config(hydra_context: HydraContext, config: DictConfig, idx: int, overrides: list[str]) -> DictConfig:
    """A job's config, as Hydra's basic launcher composes it."""
    composed = hydra_context.config_loader.load_sweep_config(config, overrides)
    with open_dict(composed):
        composed.hydra.job.id = f"{composed.hydra.job.name}_{idx}"
        composed.hydra.job.num = idx
    return composed


class Job:
    """One job of the multirun: its index, overrides, composed config and its population
    member — or the ``ValueError`` that refuses it, its own run's validation, or None for
    a job of an entry that joins no population (:func:`joins_populations`). The member
    is built from the config where it is first read (the launching process groups the
    jobs; a worker rebuilds it): what pickles is the config, never what it builds."""

    def __init__(self, idx: int, overrides: list[str], composed: DictConfig):
        self.idx, self.overrides, self.sweep_config = idx, overrides, composed

    @property
    def out_dir(self) -> Path:
        """The job's directory, ``hydra.sweep.dir/hydra.sweep.subdir``."""
        return Path(str(self.sweep_config.hydra.sweep.dir)) / str(self.sweep_config.hydra.sweep.subdir)

    @property
    def task_config(self) -> DictConfig:
        """The job's config without its ``hydra`` node, what its run reads."""
        cfg = self.sweep_config.copy()
        with open_dict(cfg):
            del cfg["hydra"]
        return cfg

    @cached_property
    def member(self) -> Any:
        from pirl.checkpoint import evaluation_config

        if not joins_populations(self.sweep_config):
            return None
        HydraConfig.instance().set_config(self.sweep_config)
        cfg, train = self.task_config, training(self.sweep_config)
        try:
            if str(self.sweep_config.hydra.job.name) == "evaluate":
                cfg = evaluation_config(cfg, self.overrides)
            return _entry(self.sweep_config)[0](cfg, Path("."), training=train)
        except ValueError as err:
            return err

    def resume_training(self) -> None:
        """Continue the job's training from its last checkpoint where there is one
        (``train.resume=auto``, unless the launch asked for ``true``): the rerun of a
        group whose worker died."""
        if training(self.sweep_config) and not self.sweep_config.train.resume:
            self.sweep_config.train.resume = "auto"
            self.__dict__.pop("member", None)

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "member"}

    def failed(self, err: BaseException) -> JobReturn:
        """The job's return when its group never came back (``err``: the engine's error)."""
        return JobReturn(
            overrides=self.overrides,
            cfg=self.task_config,
            hydra_cfg=self.sweep_config,
            task_name=str(self.sweep_config.hydra.job.name),
            status=JobStatus.FAILED,
            _return_value=err,
        )


def _entry(config: DictConfig) -> tuple[Callable, Callable, Callable]:
    """A population entry's member, its population key and its population run, by the
    job's name (imported where first used: the launching process needs no torch to group)."""
    if str(config.hydra.job.name) == "swarm":
        from pirl.agents.swarm_population import swarm_member, swarm_population_key, train_swarm_population

        return swarm_member, swarm_population_key, train_swarm_population
    from pirl.agents.population import evaluate_population, member, population_key, train_population

    return member, population_key, train_population if training(config) else evaluate_population


def groups(jobs: list[Job], train: bool, max_size: int | None) -> list[list[Job]]:
    """The jobs grouped into populations (a job that fails validation, or has no member,
    alone), each split into consecutive groups of at most ``max_size`` members (None: whole)."""
    from pirl.agents.population import populations

    valid = [job for job in jobs if job.member is not None and not isinstance(job.member, Exception)]
    grouped = []
    if valid:
        key = _entry(valid[0].sweep_config)[1]
        grouped = [[valid[i] for i in group] for group in populations([j.member for j in valid], train, key)]
    grouped += [[job] for job in jobs if job not in valid]
    size = max_size or len(jobs)
    return [group[start : start + size] for group in grouped for start in range(0, len(group), size)]


def run_group(
    group: list[Job], hydra_context: HydraContext, task_function: TaskFunction, singleton_state: Any
) -> list[tuple[int, JobReturn]]:
    """Run one group: a lone job as Hydra's basic launcher would, a population as one run."""
    setup_globals()
    Singleton.set_state(singleton_state)
    if len(group) == 1:
        (job,) = group
        return [(job.idx, _run_job(job, hydra_context, task_function))]
    return _run_population(group, hydra_context)


def _run_job(job: Job, hydra_context: HydraContext, task_function: TaskFunction) -> JobReturn:
    """``task_function`` on the job's config, in its directory, as Hydra's basic launcher runs it."""
    HydraConfig.instance().set_config(job.sweep_config)
    return run_job(
        hydra_context=hydra_context,
        config=job.sweep_config,
        task_function=task_function,
        job_dir_key="hydra.sweep.dir",
        job_subdir_key="hydra.sweep.subdir",
    )


def _run_population(group: list[Job], hydra_context: HydraContext) -> list[tuple[int, JobReturn]]:
    """Prepare every member's directory through Hydra's ``run_job`` (its ``.hydra/`` and job
    log), then train or evaluate the members as one population."""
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
        results = _entry(group[0].sweep_config)[2](members)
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
