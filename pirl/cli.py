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
from hydra.types import RunMode
from omegaconf import DictConfig

from pirl.schema import CONFIG_PATH

log = logging.getLogger(__name__)
#: How a multirun job's log line of its error starts.
JOB_FAILED = "job failed: "


def report_errors(task: Callable) -> Callable:
    """Run ``task``; in a single run, turn a ``ValueError`` (a bad config) into
    ``error: <message>`` on stderr and exit status 1 (``HYDRA_FULL_ERROR=1`` keeps the
    traceback). In a multirun, any error is first logged to the job's log as
    ``job failed: <type>: <message>`` (with the traceback unless it is a
    ``ValueError``), the line ``pirl.summarize`` reports for the job, then goes to
    Hydra, which lets the other jobs finish and exits with status 1 at the end."""

    @functools.wraps(task)
    def wrapper(*args, **kwargs):
        try:
            return task(*args, **kwargs)
        except Exception as err:
            if HydraConfig.get().mode == RunMode.MULTIRUN:
                bug = not isinstance(err, ValueError)
                log.error("%s%s: %s", JOB_FAILED, type(err).__name__, err, exc_info=bug)
                raise
            if not isinstance(err, ValueError) or os.environ.get("HYDRA_FULL_ERROR") == "1":
                raise
            raise SystemExit(f"error: {err}") from None

    return wrapper


def summary_line(result: dict) -> str:
    """The one line the CLI prints."""
    p, d = result["return_paper"], result["return_discounted"]
    gains = result["phi"] if isinstance(result["phi"], list) else [result["phi"]]
    phi = "" if result["phi"] is None else f" phi={','.join(f'{g:.4g}' for g in gains)}"
    return (
        f"{result['flow']} {result['agent']}{phi} seed={result['seed']}: "
        f"return_paper={p['mean']:.5f} ± {p['sem']:.5f} (median {p['median']:.5f}), "
        f"return_discounted={d['mean']:.5f} ± {d['sem']:.5f}, "
        f"{result['episodes']} episodes, {result['terminated_episodes']} terminated"
    )


def hydra_main(run: Callable[[DictConfig, Path], dict], config_name: str) -> Callable[[], None]:
    """The CLI of ``run(cfg, out_dir) -> eval.json dict`` over ``conf/<config_name>.yaml``:
    the job runs in Hydra's output directory and prints :func:`summary_line`."""

    @hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name=config_name)
    @report_errors
    def main(cfg: DictConfig) -> None:
        print(summary_line(run(cfg, Path(HydraConfig.get().runtime.output_dir))))

    return main
