"""Where the population launcher runs its groups, ``hydra.launcher.backend``:

- ``local``: in the launching process, or ``n_groups_parallel`` at a time in joblib's
  worker processes;
- ``ray``: one ``ray.remote`` task per group on a Ray cluster (``hydra.launcher.ray``),
  each with ``num_cpus`` CPUs (its torch threads) and ``num_gpus`` GPUs, rerun up to
  ``max_retries`` times where its worker dies (the process killed, the node lost);
- ``submitit``: one element per group of a submitit job array, on SLURM or on this
  machine (``hydra.launcher.submitit.executor``), requeued where SLURM preempts it or
  its time runs out: submitit calls the group's :meth:`GroupTask.checkpoint`, which
  returns the group's resubmission.

A task carries the jobs' composed configs (:class:`~.groups.Job` pickles its config, not
what it builds): the worker rebuilds the env and the modules. A rerun group trains on
from its last checkpoint (``population.pt``, a lone job's ``checkpoint.pt``:
``train.resume=auto``), so its members end as an uninterrupted run's. The attempts are
counted in ``attempt.json`` in the group's first job directory, tagged with the launch
(a new launch into the same directory starts again at 1); it also names where the
attempt ran. The job directories, on a file system the workers share, are written as
the local backend writes them.
"""

import importlib
import logging
import pickle
import socket
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hydra.core.utils import JobReturn, JobStatus
from hydra.types import HydraContext, TaskFunction

from hydra_plugins.pirl_population.groups import Job, run_group

log = logging.getLogger(__name__)

#: The backends, and the extra that installs each one's engine.
BACKENDS = {"local": None, "ray": "ray", "submitit": "slurm"}
#: The executors of the submitit backend.
SUBMITIT_EXECUTORS = ("slurm", "local")
#: The record of a group's attempts, in its first job's directory.
ATTEMPT_FILE = "attempt.json"


@dataclass
class RayConf:
    #: the cluster: null is Ray's own choice (RAY_ADDRESS, else the cluster last started
    #: on this machine by ``ray start``, else a new local one), ``auto`` an existing
    #: cluster, ``ray://<head>:10001`` a remote one through Ray Client
    address: str | None = None
    #: CPUs of each group, and its torch threads
    num_cpus: int = 1
    #: GPUs of each group (a fraction shares one: 0.5 puts two groups on a GPU)
    num_gpus: float = 0.0
    #: reruns of a group whose worker died (its process killed, its node lost)
    max_retries: int = 3


@dataclass
class SubmititConf:
    #: ``slurm``, or ``local`` (processes on this machine, as SLURM would run them)
    executor: str = "slurm"
    #: submitit's folder of pickles and logs (%j: the job id)
    folder: str = "${hydra.sweep.dir}/.submitit/%j"
    #: the SLURM partition (null: the cluster's default)
    partition: str | None = None
    #: the time limit of each group; at its end the group is requeued and resumes
    timeout_min: int = 60
    gpus_per_node: int = 0
    #: CPUs of each group, and its torch threads
    cpus_per_task: int = 1
    mem_gb: int = 4
    #: array elements that run at a time
    array_parallelism: int = 256


def check_options(backend: str, ray: Any, submitit: Any) -> None:
    """The backend's options in range and its engine installed, before any job is composed."""
    from pirl.validation import check_choice, check_int, check_real

    check_choice("hydra.launcher.backend", backend, BACKENDS)
    if backend == "ray":
        check_int("hydra.launcher.ray.num_cpus", ray.num_cpus, low=1, high=4096)
        check_real("hydra.launcher.ray.num_gpus", ray.num_gpus, low=0, high=1024)
        check_int("hydra.launcher.ray.max_retries", ray.max_retries, low=0, high=1000)
    if backend == "submitit":
        check_choice("hydra.launcher.submitit.executor", submitit.executor, SUBMITIT_EXECUTORS)
        check_int("hydra.launcher.submitit.timeout_min", submitit.timeout_min, low=1, high=10**6)
        check_int("hydra.launcher.submitit.gpus_per_node", submitit.gpus_per_node, low=0, high=1024)
        check_int("hydra.launcher.submitit.cpus_per_task", submitit.cpus_per_task, low=1, high=4096)
        check_int("hydra.launcher.submitit.mem_gb", submitit.mem_gb, low=1, high=10**5)
        check_int("hydra.launcher.submitit.array_parallelism", submitit.array_parallelism, low=1, high=10**6)
    if BACKENDS[backend] is not None:
        _engine(backend)


def _engine(backend: str) -> Any:
    try:
        return importlib.import_module(backend)
    except ImportError:
        raise ValueError(
            f"hydra.launcher.backend={backend} needs {backend}: pip install 'pirl[{BACKENDS[backend]}]'"
        ) from None


def picklable(ret: JobReturn) -> JobReturn:
    """``ret`` with an error that survives the trip back through the engine's pickle: the
    error itself where it pickles and unpickles, else a ``RuntimeError`` of its type and
    message."""
    err = ret._return_value
    if ret.status == JobStatus.FAILED and isinstance(err, BaseException):
        try:
            pickle.loads(pickle.dumps(err))
        except Exception:
            ret.return_value = RuntimeError(f"{type(err).__name__}: {err}")
    return ret


class GroupTask:
    """One group's run on a worker of the engine: its torch threads set, its attempt
    counted (a rerun resumes its training), its returns picklable. It holds the group,
    the launch's Hydra context and task function and Hydra's global state as the bytes
    they pickled to at launch, unpickled afresh by each attempt: what an attempt changes
    stays out of the resubmission that :meth:`checkpoint` returns."""

    def __init__(
        self,
        group: list[Job],
        hydra_context: HydraContext,
        task_function: TaskFunction,
        singleton_state: Any,
        threads: int,
        launch: str,
        engine: str,
    ):
        pickler = importlib.import_module("ray.cloudpickle" if engine == "ray" else "cloudpickle")
        self.payload = pickler.dumps((group, hydra_context, task_function, singleton_state))
        self.first_dir = group[0].out_dir
        self.size, self.threads, self.launch, self.engine = len(group), threads, launch, engine

    def __call__(self) -> list[tuple[int, JobReturn]]:
        import torch

        from pirl.io import write_json

        torch.set_num_threads(self.threads)
        attempt, where = self._attempt(), self._where()
        self.first_dir.mkdir(parents=True, exist_ok=True)
        write_json(self.first_dir / ATTEMPT_FILE, {"launch": self.launch, "attempt": attempt, "where": where})
        log.info("group of %d jobs (first %s): attempt %d on %s", self.size, self.first_dir, attempt, where)
        group, hydra_context, task_function, singleton_state = pickle.loads(self.payload)
        if attempt > 1:
            for job in group:
                job.resume_training()
        done = run_group(group, hydra_context, task_function, singleton_state)
        return [(idx, picklable(ret)) for idx, ret in done]

    def _attempt(self) -> int:
        """This attempt's number: one more than the last of this launch's."""
        import json

        path = self.first_dir / ATTEMPT_FILE
        try:
            last = json.loads(path.read_text())
        except (OSError, ValueError):
            return 1
        return last["attempt"] + 1 if last.get("launch") == self.launch else 1

    def _where(self) -> str:
        if self.engine == "ray":
            import ray

            return f"Ray node {ray.get_runtime_context().get_node_id()}"
        import submitit

        return f"submitit job {submitit.JobEnvironment().job_id} on {socket.gethostname()}"

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        """submitit's requeue (preemption, time limit): the same group, resubmitted. Hydra's
        plugin scan re-executes this module in the worker, so the class of this task is no
        longer the module's, which cloudpickle would pickle by value: the resubmission is
        of the module's class."""
        from submitit.helpers import DelayedSubmission

        resubmitted = object.__new__(globals()[type(self).__name__])
        resubmitted.__dict__.update(self.__dict__)
        return DelayedSubmission(resubmitted)


Outcome = list[tuple[int, JobReturn]] | BaseException


def _ray_group(task: GroupTask) -> list[tuple[int, JobReturn]]:
    return task()


def run_on_ray(tasks: Sequence[GroupTask], conf: Any) -> list[Outcome]:
    """Every group a Ray task (see the module doc), on the cluster this process is
    connected to, else on ``conf.address``'s; each group's returns, or the error of a
    group that Ray gave up on."""
    ray = _engine("ray")
    connected = ray.is_initialized()
    if not connected:
        ray.init(address=conf.address)
    try:
        remote = ray.remote(_ray_group).options(
            num_cpus=conf.num_cpus, num_gpus=conf.num_gpus, max_retries=conf.max_retries
        )
        refs = [remote.remote(task) for task in tasks]
        return [_result(lambda ref=ref: ray.get(ref)) for ref in refs]
    finally:
        if not connected:
            ray.shutdown()


def run_on_submitit(tasks: Sequence[GroupTask], conf: Any) -> list[Outcome]:
    """Every group an element of one submitit job array (see the module doc); each
    group's returns, or the error of a group that did not finish."""
    submitit = _engine("submitit")
    executor = submitit.AutoExecutor(folder=conf.folder, cluster=conf.executor)
    executor.update_parameters(
        name="pirl-population",
        timeout_min=conf.timeout_min,
        gpus_per_node=conf.gpus_per_node,
        cpus_per_task=conf.cpus_per_task,
        mem_gb=conf.mem_gb,
        slurm_partition=conf.partition,
        slurm_array_parallelism=conf.array_parallelism,
    )
    with executor.batch():
        jobs = [executor.submit(task) for task in tasks]
    log.info("submitit: %d groups in job array %s", len(jobs), jobs[0].job_id.split("_")[0] if jobs else "-")
    return [_result(job.result) for job in jobs]


def _result(get) -> Outcome:
    try:
        return get()
    except Exception as err:  # the group is lost; the others are not
        log.error("a group did not finish: %s: %s", type(err).__name__, err)
        return err
