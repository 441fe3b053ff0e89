"""What the Hydra entry points share: a bad input is one line on stderr, not a traceback."""

from __future__ import annotations

import functools
import os
from collections.abc import Callable

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode


def report_errors(task: Callable) -> Callable:
    """Run ``task``; in a single run, turn a ``ValueError`` (a bad config) into
    ``error: <message>`` on stderr and exit status 1. ``HYDRA_FULL_ERROR=1`` keeps the
    traceback, and in a multirun the error goes to Hydra, which records the job's
    failure without stopping the others' results."""

    @functools.wraps(task)
    def wrapper(*args, **kwargs):
        try:
            return task(*args, **kwargs)
        except ValueError as err:
            if os.environ.get("HYDRA_FULL_ERROR") == "1" or HydraConfig.get().mode == RunMode.MULTIRUN:
                raise
            raise SystemExit(f"error: {err}") from None

    return wrapper
