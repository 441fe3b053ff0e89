"""The suite's fixtures: a fixed seed and one thread per test, and the device that the
``device`` subset follows.

``PIRL_TEST_DEVICE`` (default ``cpu``; ``cuda`` or ``cuda:N``) is the device of the
``device`` fixture. The tests marked ``@pytest.mark.device`` take it: on the CPU they
run in the normal suite, and ``PIRL_TEST_DEVICE=cuda python -m pytest -m device`` runs
them (and only them) on a GPU. A value this machine cannot honour (a typo, or ``cuda``
where torch sees no GPU) stops the session before any test, never a silent CPU run.
"""

import os
from pathlib import Path

import pytest
import torch

from pirl.validation import check_device

DEVICE_VARIABLE = "PIRL_TEST_DEVICE"
_DEVICE = pytest.StashKey[torch.device]()


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", f"device: follows {DEVICE_VARIABLE} (the subset `{DEVICE_VARIABLE}=cuda pytest -m device` runs)"
    )
    try:
        config.stash[_DEVICE] = torch.device(check_device(os.environ.get(DEVICE_VARIABLE, "cpu"), DEVICE_VARIABLE))
    except ValueError as err:
        raise pytest.UsageError(str(err)) from None


#: The modules whose tests start interpreters, Ray nodes or whole sweeps, longest first:
#: they run first, so that the two workers of ``-n 2`` do not end on one of them.
LONG_FIRST = (
    "test_report.py",
    "test_cluster.py",
    "test_population.py",
    "test_sweep_failures.py",
    "test_bad_inputs.py",
    "test_resume.py",
    "test_config_validation.py",
)


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config: pytest.Config) -> None:
    """Under ``-n`` without a ``--dist``, xdist's ``loadfile``: a module stays on one worker,
    so that its module-scoped fixtures (a Ray cluster, a reference sweep) are built once."""
    if getattr(config.option, "numprocesses", None) and config.option.dist == "no":
        config.option.dist = "loadfile"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(Path(item.fspath).name, len(rank)))  # stable: the rest as collected


@pytest.fixture
def device(request: pytest.FixtureRequest) -> torch.device:
    """The device of ``PIRL_TEST_DEVICE`` (the CPU by default)."""
    return request.config.stash[_DEVICE]


@pytest.fixture(autouse=True)
def _seed_and_single_thread():
    """Fixed global seed; one intra-op thread (the small tensors of the tests run
    fastest on one, and a shared 2-core machine is not oversubscribed)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)
