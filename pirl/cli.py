"""What the Hydra entry points share: the ``@hydra.main`` wrapper, one summary line on
stdout, and a bad input as one line on stderr rather than a traceback."""

from __future__ import annotations

import functools
import logging
import os
from collections.abc import Callable
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import CompactHydraException
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig

from pirl.schema import CONFIG_PATH

log = logging.getLogger(__name__)
#: How a multirun job's log line of its error starts.
JOB_FAILED = "job failed: "


class JobError(CompactHydraException):
    """A user's error in one job of a multirun: Hydra prints it as one line (not a
    traceback) once the other jobs have run, and exits with status 1."""


def report_errors(task: Callable) -> Callable:
    """Run ``task``, turning an error the user can cause (a ``ValueError``: a bad config
    value, checkpoint, run directory, device or missing extra) into one line, ``error:
    <message>``, with exit status 1 (``HYDRA_FULL_ERROR=1`` keeps the traceback). In a
    multirun the job's log gets the line ``job failed: <type>: <message>`` (the one
    ``pirl.summarize`` reports; with the traceback for any other error, a bug), the
    other jobs run, and Hydra prints the error line at the end."""

    @functools.wraps(task)
    def wrapper(*args, **kwargs):
        try:
            return task(*args, **kwargs)
        except Exception as err:
            user = isinstance(err, ValueError)
            full = os.environ.get("HYDRA_FULL_ERROR") == "1"
            if HydraConfig.get().mode == RunMode.MULTIRUN:
                log.error("%s%s: %s", JOB_FAILED, type(err).__name__, err, exc_info=not user)
                if user and not full:
                    raise JobError(f"error: {err}") from None
                raise
            if not user or full:
                raise
            raise SystemExit(f"error: {err}") from None

    return wrapper


class RunDirectoryCheck(Callback):
    """A Hydra callback that checks, before Hydra creates it, that the run (or sweep)
    directory can be made: a path through a file or without permission is one line
    naming ``hydra.run.dir`` (``hydra.sweep.dir``) and exit status 1, not Hydra's
    traceback (a callback's exception would be a warning: this one exits)."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        _check_directory("hydra.run.dir", config.hydra.run.dir)

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        _check_directory("hydra.sweep.dir", config.hydra.sweep.dir)


def _check_directory(key: str, path: str) -> None:
    """Raise unless ``path`` is a directory, or can be made one, that this process can write."""
    directory = Path(path).absolute()
    existing = next(p for p in (directory, *directory.parents) if p.exists())
    if not existing.is_dir():
        reason = "it is a file" if existing == directory else f"{existing} is a file"
    elif not os.access(existing, os.W_OK | os.X_OK):
        reason = f"{existing} is not writable"
    else:
        return
    if os.environ.get("HYDRA_FULL_ERROR") != "1":  # else Hydra's own error, with its traceback
        raise SystemExit(f"error: {key}={path} cannot be a run directory: {reason}")


def summary_line(result: dict) -> str:
    """The one line the CLI prints (a swarm's with its M, λ and regret, where eval.json has them)."""
    p, d, c = result["return_paper"], result["return_discounted"], result["return_paper_completed"]
    gains = result["phi"] if isinstance(result["phi"], list) else [result["phi"]]
    phi = "" if result["phi"] is None else f" phi={','.join(f'{g:.4g}' for g in gains)}"
    swarm = f" M={result['swimmers']} lambda={result['cohesion']:g}" if "swimmers" in result else ""
    regret = f", regret={result['regret']['mean']:.2%} ± {result['regret']['sem']:.2%}" if "regret" in result else ""
    return (
        f"{result['flow']} {result['agent']}{swarm}{phi} seed={result['seed']}: "
        f"return_paper={p['mean']:.5f} ± {p['sem']:.5f} (median {p['median']:.5f}), "
        f"return_discounted={d['mean']:.5f} ± {d['sem']:.5f}, "
        f"{result['episodes']} episodes, {result['cut_episodes']} cut{regret}"
        + (f" (return_paper_completed={c['mean']:.5f} ± {c['sem']:.5f})" if result["cut_episodes"] and c else "")
    )


def hydra_main(run: Callable[[DictConfig, Path], dict], config_name: str) -> Callable[[], None]:
    """The CLI of ``run(cfg, out_dir) -> eval.json dict`` over ``conf/<config_name>.yaml``:
    the job runs in Hydra's output directory and prints :func:`summary_line`."""

    @hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name=config_name)
    @report_errors
    def main(cfg: DictConfig) -> None:
        print(summary_line(run(cfg, Path(HydraConfig.get().runtime.output_dir))))

    return main
