"""Result files, written atomically: a reader finds the old file or the new one.

Every result (``eval.json``, ``checkpoint.pt``, ``summary.csv``/``summary.md``,
``learning_curve.png`` and the report's figures, ``resolved_config.yaml``) goes through
:func:`atomic_write_bytes`:
the bytes go to a hidden temporary file beside the target (``.<name>.<random>.tmp``),
are fsynced, and the file is renamed over the target, which is atomic on POSIX. A
writer killed before the rename leaves the target as it was and, at worst, its hidden
temporary file: readers only ever open the target's own name, so they ignore it (it
is not deleted later, since it might be another writer's file in progress).
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _umask_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_FILE_MODE = _umask_mode()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to a temporary file beside ``path``, fsync it, rename it over
    ``path`` and fsync the directory (so the rename itself survives a crash)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), _FILE_MODE)  # mkstemp's 0600 → what open() would give
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)
    return path


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Atomically write ``obj`` as indented JSON."""
    return atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def save_png(fig: Figure, path: str | os.PathLike) -> Path:
    """Atomically write a matplotlib figure as a PNG (120 dpi)."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    return atomic_write_bytes(path, buffer.getvalue())


#: The format every checkpoint declares: a dict of tensors, state dicts and plain
#: values (numbers, strings, lists, dicts), what ``torch.load(weights_only=True)`` reads.
CHECKPOINT_FORMAT = "pirl.checkpoint/1"


class BackgroundWriter:
    """:func:`atomic_write_bytes` in a worker thread, one write at a time and in order:
    the caller serialises (a snapshot of its state, taken at once), the disk's write and
    fsyncs leave the caller's loop. :meth:`wait` (before a write that must be on disk)
    raises a failed write's error. Use as a context manager: leaving it waits."""

    def __init__(self):
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pirl-writer")
        self._pending: Future | None = None

    def write(self, path: str | os.PathLike, data: bytes) -> None:
        """Write ``data`` to ``path`` atomically, after the previous write, in the background."""
        self.wait()
        self._pending = self._pool.submit(atomic_write_bytes, path, data)

    def wait(self) -> None:
        """Block until the pending write is on disk (raising its error, if it failed)."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def __enter__(self) -> BackgroundWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.wait()
        finally:
            self._pool.shutdown()


def save_checkpoint(path: str | os.PathLike, writer: BackgroundWriter | None = None, **state: Any) -> Path:
    """Atomically write ``state`` (tensors, state dicts and plain values, no other
    objects) with ``torch.save``, marked with :data:`CHECKPOINT_FORMAT`; with ``writer``,
    serialised now and written in its background thread."""
    buffer = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, **state}, buffer)
    if writer is not None:
        writer.write(path, buffer.getvalue())
        return Path(path)
    return atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path: str | os.PathLike, key: str = "checkpoint") -> dict[str, Any]:
    """The state :func:`save_checkpoint` wrote, on the CPU, read with
    ``torch.load(weights_only=True)`` (nothing in the file is executed). A missing
    file, or one that is not a pirl checkpoint of this format, is a ``ValueError``
    naming ``key`` (the config key that gave the path)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{key} must be a pirl checkpoint file, got {str(path)!r} (no such file)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for a foreign file: all mean the same here
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{key}: {path} is not a pirl checkpoint ({type(err).__name__}: {reason[:200]})") from None
    found = state.get("format") if isinstance(state, dict) else None
    if found != CHECKPOINT_FORMAT:
        raise ValueError(
            f"{key}: {path} is not a pirl checkpoint of format {CHECKPOINT_FORMAT!r} "
            f"(its format: {found!r}; a checkpoint of an older pirl must be trained again)"
        )
    return state
