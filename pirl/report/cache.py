"""The figures' cache: each simulation's arrays in one ``.npz`` under ``<run dir>/data/``,
stored with the key of the inputs they came from (:func:`cache_key`; a file an input
is read from enters the key through its :func:`stamp`), so a second call with the same
inputs recomputes nothing and a changed input recomputes its figure.
"""

from __future__ import annotations

import io
import json
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pirl.io import atomic_write_bytes

logger = logging.getLogger(__name__)


def cache_key(**parts) -> str:
    """The key of a computation's inputs: ``parts`` as canonical JSON (other values by ``str``)."""
    return json.dumps(parts, sort_keys=True, default=str)


def stamp(path: Path) -> list:
    """Identify a file's version: its path, size and modification time."""
    stat = path.stat()
    return [str(path.resolve()), stat.st_size, stat.st_mtime_ns]


def cached(path: Path, key: str, compute: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The arrays stored at ``path`` under ``key``, or ``compute()``'s, stored there."""
    if path.is_file():
        with np.load(path, allow_pickle=False) as stored:
            if str(stored["key"]) == key:
                logger.info("read %s", path)
                return {name: stored[name] for name in stored.files if name != "key"}
    data = {name: np.asarray(value) for name, value in compute().items()}
    buffer = io.BytesIO()
    np.savez(buffer, key=np.array(key), **data)
    atomic_write_bytes(path, buffer.getvalue())
    logger.info("wrote %s", path)
    return data
