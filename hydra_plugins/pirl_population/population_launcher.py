"""The ``population`` launcher: a Hydra multirun of ``pirl.train`` or ``pirl.evaluate``
whose jobs differ only in batchable keys (the seed, the gains, the learning rate, the
entropy weight: :data:`pirl.agents.population.BATCHABLE`) runs them as one population
in one process, instead of one interpreter per job.

It composes every job's config as Hydra's basic launcher does and checks it as its own
run would: a job that fails validation fails alone, with its error. It then groups the
jobs that can share a population, at most ``max_group_size`` to a group; a group of one
(or a job whose agent trains its own way, ``ap_paper``) runs as a basic job. Every job's
directory is written as the basic launcher writes it (``.hydra/``, the job log,
``resolved_config.yaml``, ``eval.json``, ``checkpoint.pt``, the curve), and one
``JobReturn`` comes back per job, so ``pirl.summarize`` reads a population's sweep as
any other. The groups run where ``backend`` says (:mod:`.backends`): in this process
(``n_groups_parallel`` at a time in joblib's worker processes), on a Ray cluster, or as
a submitit job array on SLURM.
"""

import logging
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hydra.core.config_store import ConfigStore
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, configure_log, filter_overrides, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf

from hydra_plugins.pirl_population.backends import (
    GroupTask,
    RayConf,
    SubmititConf,
    check_options,
    run_on_ray,
    run_on_submitit,
)
from hydra_plugins.pirl_population.groups import Job, groups, run_group, sweep_config, training

log = logging.getLogger(__name__)


@dataclass
class PopulationLauncherConf:
    _target_: str = "hydra_plugins.pirl_population.population_launcher.PopulationLauncher"
    #: where the groups run: ``local`` (this machine), ``ray``, ``submitit``
    backend: str = "local"
    #: the most jobs in one group (null: a whole population): a larger population is split
    max_group_size: int | None = None
    #: with ``backend=local``: groups run at a time, each in a process of its own (1: in this one)
    n_groups_parallel: int = 1
    ray: RayConf = field(default_factory=RayConf)
    submitit: SubmititConf = field(default_factory=SubmititConf)


ConfigStore.instance().store(
    group="hydra/launcher", name="pirl_population", node=PopulationLauncherConf, provider="pirl"
)


class PopulationLauncher(Launcher):
    """Hydra's ``Launcher`` interface over :func:`pirl.agents.population.train_population`
    and :func:`~pirl.agents.population.evaluate_population` (see the module doc)."""

    def __init__(
        self,
        backend: str = "local",
        max_group_size: int | None = None,
        n_groups_parallel: int = 1,
        ray: DictConfig | None = None,
        submitit: DictConfig | None = None,
    ) -> None:
        self.backend, self.max_group_size, self.n_groups_parallel = backend, max_group_size, n_groups_parallel
        self.ray = OmegaConf.structured(RayConf) if ray is None else ray
        self.submitit = OmegaConf.structured(SubmititConf) if submitit is None else submitit
        self.config: DictConfig | None = None
        self.task_function: TaskFunction | None = None
        self.hydra_context: HydraContext | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.task_function, self.hydra_context = config, task_function, hydra_context

    def _check(self) -> None:
        """Bad options fail the multirun before any job is composed."""
        from pirl.validation import check_int

        check_options(self.backend, self.ray, self.submitit)
        check_int("hydra.launcher.n_groups_parallel", self.n_groups_parallel, low=1, high=1024)
        if self.n_groups_parallel != 1 and self.backend != "local":
            raise ValueError(
                f"hydra.launcher.n_groups_parallel is backend=local's, got {self.n_groups_parallel} with "
                f"backend={self.backend} (its groups run as its cluster's resources allow)"
            )
        if self.max_group_size is not None:
            check_int("hydra.launcher.max_group_size", self.max_group_size, low=1, high=10**6)

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        self._check()
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        log.info("Population launcher: %d jobs, sweep output dir : %s", len(job_overrides), sweep_dir)
        for idx, overrides in enumerate(job_overrides):
            log.info("\t#%d : %s", initial_job_idx + idx, " ".join(filter_overrides(overrides)))
        jobs = [
            Job(idx, list(o), sweep_config(self.hydra_context, self.config, idx, list(o)))
            for idx, o in enumerate(job_overrides, start=initial_job_idx)
        ]
        grouped = groups(jobs, training(self.config), self.max_group_size)
        log.info("Population launcher: %d groups (%s jobs)", len(grouped), ", ".join(str(len(g)) for g in grouped))
        done = self._run(grouped)
        returns = {}
        for group, outcome in zip(grouped, done, strict=True):
            if isinstance(outcome, BaseException):
                returns |= {job.idx: job.failed(outcome) for job in group}
            else:
                returns |= dict(outcome)
        return [returns[job.idx] for job in jobs]

    def _run(self, grouped: list[list[Job]]) -> list:
        """Each group's returns (or the engine's error for a group it lost)."""
        state = Singleton.get_state()
        if self.backend == "local":
            tasks = [(group, self.hydra_context, self.task_function, state) for group in grouped]
            if self.n_groups_parallel == 1 or len(tasks) == 1:
                return [run_group(*task) for task in tasks]
            from joblib import Parallel, delayed

            return Parallel(n_jobs=self.n_groups_parallel, backend="loky")(delayed(run_group)(*t) for t in tasks)
        threads = self.ray.num_cpus if self.backend == "ray" else self.submitit.cpus_per_task
        launch = uuid.uuid4().hex
        tasks = [
            GroupTask(group, self.hydra_context, self.task_function, state, threads, launch, self.backend)
            for group in grouped
        ]
        return (run_on_ray if self.backend == "ray" else run_on_submitit)(tasks, getattr(self, self.backend))
