"""The ``pirl_jobs`` sweeper: a multirun of an explicit list of jobs, each its own list of
overrides, instead of the cartesian product of swept keys.

``hydra/sweeper=pirl_jobs hydra.sweeper.jobs=<file.json>`` reads the file (a JSON list of
override lists, e.g. ``[["flow=abc", "seed=0", "hydra.sweep.subdir=abc/seed_0"], ...]``)
and launches every job, the command line's own overrides first, in one batch through
``hydra/launcher`` — so that jobs of different flows, agents and gains share one
interpreter (and, with ``hydra/launcher=population``, their populations). It is what
``pirl.report`` launches its sweeps with.
"""

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from hydra_plugins.pirl_population.population_launcher import PopulationLauncher

log = logging.getLogger(__name__)


@dataclass
class JobListSweeperConf:
    _target_: str = "hydra_plugins.pirl_population.job_list_sweeper.JobListSweeper"
    #: the JSON file of the jobs' override lists
    jobs: str = "???"


ConfigStore.instance().store(group="hydra/sweeper", name="pirl_jobs", node=JobListSweeperConf, provider="pirl")


class JobListSweeper(BasicSweeper):
    """Hydra's basic sweeper over the jobs of a file (see the module doc)."""

    def __init__(self, jobs: str) -> None:
        super().__init__(max_batch_size=None)
        self.jobs = jobs

    def sweep(self, arguments: list[str]) -> Any:
        path = Path(self.jobs)
        try:
            jobs = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise ValueError(f"hydra.sweeper.jobs={self.jobs}: not a JSON list of override lists ({err})") from None
        if not isinstance(jobs, list) or not all(
            isinstance(j, list) and all(isinstance(o, str) for o in j) for j in jobs
        ):
            raise ValueError(f"hydra.sweeper.jobs={self.jobs}: not a JSON list of override lists")
        batch = [[*arguments, *job] for job in jobs]
        sweep_dir = Path(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")
        if not isinstance(self.launcher, PopulationLauncher):
            # the population launcher composes every job before it runs any, so a bad
            # override fails the multirun there, before any job runs: validating here
            # would compose every job twice
            self.validate_batch_is_legal(batch)
        log.info("pirl_jobs sweeper: %d jobs from %s", len(batch), path)
        results = self.launcher.launch(batch, initial_job_idx=0)
        for result in results:  # a failed job's error is raised once every job has run
            _ = result.return_value
        return [results]
