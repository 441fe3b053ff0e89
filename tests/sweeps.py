"""Hydra's command lines in this process: ``python -m pirl.<entry> <args>`` as the entry's own
``main()`` under a patched ``sys.argv``, which spares a test an interpreter's start (torch,
tensordict and torchrl's imports) and keeps what it prints in ``capsys``."""

import json
import sys
from pathlib import Path

import pytest
from hydra.core.global_hydra import GlobalHydra

import pirl.evaluate
import pirl.train


def hydra_main(monkeypatch: pytest.MonkeyPatch, entry: str, *args: str) -> int:
    """``python -m pirl.<entry> *args`` (``train`` or ``evaluate``) in this process; its exit status."""
    monkeypatch.setattr(sys, "argv", [entry, *args])
    GlobalHydra.instance().clear()  # what a compose() of another test, or a failed main, left
    try:
        getattr(pirl, entry).main()
    except SystemExit as exit:
        if isinstance(exit.code, str):  # what the interpreter does with SystemExit("error: ...")
            print(exit.code, file=sys.stderr)
            return 1
        return exit.code or 0
    return 0


def multirun(monkeypatch: pytest.MonkeyPatch, entry: str, sweep_dir: Path, jobs: list[list[str]], *options: str) -> int:
    """``python -m pirl.<entry> -m hydra/sweeper=pirl_jobs`` of ``jobs`` with ``options`` and
    ``hydra/launcher=population``, in this process; its exit status."""
    sweep_dir.mkdir(parents=True, exist_ok=True)
    job_file = sweep_dir / "jobs.json"
    job_file.write_text(json.dumps(jobs))
    sweep = ["-m", "hydra/sweeper=pirl_jobs", f"hydra.sweeper.jobs={job_file}", *options]
    return hydra_main(monkeypatch, entry, *sweep, "hydra/launcher=population", f"hydra.sweep.dir={sweep_dir}")
