"""The population launcher beyond one machine (hydra_plugins/pirl_population/backends.py):
groups as Ray tasks on a 2-node Ray cluster on this machine, and as a submitit job array
through its local executor, give backend=local's eval.json; a worker killed mid-group
is rerun and resumes; max_group_size splits a population without changing a figure.

The sweeps run in this process (Hydra's own main), so that every Ray task of the module
is one Ray job's, on the workers it has started once."""

import itertools
import json
import os
import pickle
from pathlib import Path

import pytest
import ray
from hydra import compose, initialize_config_module
from hydra.core.utils import JobReturn, JobStatus
from ray.cluster_utils import Cluster
from sweeps import multirun

from hydra_plugins.pirl_population.backends import picklable
from pirl.agents.population import evaluate_population, member
from pirl.schema import compose_config
from pirl.summarize import summarize

TESTS = Path(__file__).parent
#: Three iterations of 4 envs × 10 steps on episodes of 20 steps; float64, so that "to
#: float rounding" is 1e-9.
TINY = ["collector.num_envs=4", "train.episodes=6", "flow.horizon=1.0", "eval.episodes=6", "eval.num_envs=6"]
TINY += ["logger=none", "dtype=float64", "eval.reference=false", "baseline.dtilde=null"]


def grid(*axes: list[str]) -> list[list[str]]:
    """The jobs of every combination of the axes' overrides."""
    return [list(job) for job in itertools.product(*axes)]


FLOWS, SEEDS = ["flow=bk_colored", "flow=abc"], ["seed=0", "seed=1"]
#: 2 flows × 2 gains × 2 seeds of the actor-physicist: two populations of 4.
TRAIN = grid(FLOWS, ["baseline.phi=0.6", "baseline.phi=1.1"], SEEDS)
#: That grid as prescribed controls (two populations, one per flow).
PC = grid(FLOWS, ["agent.phi=0.6", "agent.phi=1.1"], SEEDS)
PC_SIZES = ["agent=pc", "eval.episodes=6", "eval.num_envs=6"]


def results(sweep_dir: Path) -> dict[str, dict]:
    """Every job's eval.json by its directory, without the seconds it took."""
    out = {}
    for path in sorted(sweep_dir.rglob("eval.json")):
        result = json.loads(path.read_text())
        result.pop("train_seconds", None)
        out[str(path.parent.relative_to(sweep_dir))] = result
    return out


def assert_close(ours, theirs, where: str = "") -> None:
    """The same keys and values, floats to float64 rounding (rel 1e-9)."""
    if isinstance(ours, dict):
        assert ours.keys() == theirs.keys(), where
        for key in ours:
            assert_close(ours[key], theirs[key], f"{where}/{key}")
    elif isinstance(ours, float):
        assert ours == pytest.approx(theirs, rel=1e-9, abs=1e-12), where
    else:
        assert ours == theirs, where


@pytest.fixture(scope="module")
def cluster():
    """Two Ray nodes of one CPU each on this machine; its workers import tests/ (the fault)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(TESTS), os.environ.get("PYTHONPATH")])))
        nodes = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
        nodes.add_node(num_cpus=1)
        ray.init(address=nodes.address)
        yield nodes
        ray.shutdown()
        nodes.shutdown()


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """backend=local's sweeps, the reference."""
    root = tmp_path_factory.mktemp("local")
    with pytest.MonkeyPatch.context() as mp:
        assert multirun(mp, "train", root / "train", TRAIN, *TINY) == 0
        assert multirun(mp, "evaluate", root / "pc", PC, *PC_SIZES) == 0
    return root


def ray_options(cluster) -> list[str]:
    return ["hydra.launcher.backend=ray", f"hydra.launcher.ray.address={cluster.address}"]


def fault(marker: Path, signal: str) -> list[str]:
    """Job 0's worker sends itself ``signal`` once its population.pt is at iteration 1 of 3
    (the marker file then names the iteration it saw, 1 or 2), on its first attempt."""
    key = "+hydra.callbacks.fault"
    target = f"{key}._target_=cluster_faults.SignalAtIteration"
    return [target, f"{key}.signal={signal}", f"{key}.job=0", f"{key}.iteration=1", f"{key}.marker={marker}"]


def test_ray_sweep_on_two_nodes_is_the_local_sweep_through_a_killed_worker(cluster, local, tmp_path, monkeypatch):
    """The sweep's two populations as one Ray task each, and the jobs of a bad gain: the
    worker of the bk_colored population SIGKILLs itself once its population.pt is at
    iteration 1 or 2 (of 3), Ray reruns the group, which resumes; the learners end with the
    local sweep's figures to float rounding and the bad jobs fail alone (named by
    pirl.summarize). The prescribed controls' two populations ran on the two nodes at
    once and equal the local ones bit for bit."""
    jobs = [*TRAIN, *grid(["flow=bk_colored"], ["baseline.phi=9"], SEEDS)]
    options = [*TINY, "train.checkpoint_every=1", *ray_options(cluster), *fault(tmp_path / "killed", "SIGKILL")]
    assert multirun(monkeypatch, "train", tmp_path / "train", jobs, *options) == 1
    killed_at = int((tmp_path / "killed").read_text())
    log = (tmp_path / "train" / "0" / "train.log").read_text()
    population = tmp_path / "train" / "0" / "population.pt"
    assert f"resuming the population of 4 from {population} (iteration {killed_at})" in log
    assert_close(results(tmp_path / "train"), results(local / "train"))
    assert "baseline.phi must be in" in summarize(tmp_path / "train")
    attempts = {p.parent.name: json.loads(p.read_text()) for p in (tmp_path / "train").rglob("attempt.json")}
    assert [attempts[job]["attempt"] for job in ("0", "4")] == [2, 1]  # the killed group's rerun, the other's one
    assert multirun(monkeypatch, "evaluate", tmp_path / "pc", PC, *PC_SIZES, *ray_options(cluster)) == 0
    assert results(tmp_path / "pc") == results(local / "pc") and len(results(local / "pc")) == 8
    # the two populations of prescribed controls ran at once, one on each node (one CPU each)
    where = {json.loads(p.read_text())["where"] for p in (tmp_path / "pc").rglob("attempt.json")}
    nodes = {node["NodeID"] for node in ray.nodes()}
    assert {w.removeprefix("Ray node ") for w in where} == nodes and len(nodes) == 2


def test_submitit_local_array_is_the_local_sweep_and_a_preempted_element_resumes(local, tmp_path, monkeypatch):
    """One array element per population through submitit's local executor (the bk_colored
    population of the sweep); the element gets SLURM's preemption signal (USR2) at iteration 1 or 2, submitit calls its
    checkpoint() and requeues it, and it resumes: the local sweep's figures."""
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(TESTS), os.environ.get("PYTHONPATH")])))
    options = [*TINY, "train.checkpoint_every=1", "hydra.launcher.backend=submitit"]
    options += ["hydra.launcher.submitit.executor=local", *fault(tmp_path / "preempted", "SIGUSR2")]
    # the bk_colored half of the sweep (one element): each element's worker pays an interpreter's start
    assert multirun(monkeypatch, "train", tmp_path, TRAIN[:4], *options) == 0
    preempted_at = int((tmp_path / "preempted").read_text())
    assert_close(results(tmp_path), {job: r for job, r in results(local / "train").items() if int(job) < 4})
    assert json.loads((tmp_path / "0" / "attempt.json").read_text())["attempt"] == 2
    assert f"(iteration {preempted_at})" in (tmp_path / "0" / "train.log").read_text()


def test_max_group_size_splits_a_population_without_changing_a_figure(tmp_path, monkeypatch):
    """12 prescribed controls through the launcher as groups of 5, 5 and 2, and the same 12
    configs as one population (``evaluate_population`` in this process): the same eval.json,
    bit for bit."""
    jobs = grid([f"seed={s}" for s in range(12)])
    assert (
        multirun(monkeypatch, "evaluate", tmp_path / "split", jobs, *PC_SIZES, "hydra.launcher.max_group_size=5") == 0
    )
    split = results(tmp_path / "split")
    assert [split[str(job)].pop("population") for job in range(12)] == [5] * 10 + [2] * 2
    configs = [compose_config("evaluate", [*PC_SIZES, *job]) for job in jobs]
    whole = evaluate_population([member(c, tmp_path / "whole" / str(i), False) for i, c in enumerate(configs)], False)
    assert [result.pop("population") for result in whole] == [12] * 12
    assert [split[str(job)] for job in range(12)] == whole


def test_a_failed_job_return_pickles_whatever_its_error():
    """An error that cannot be unpickled (its constructor wants more than its message) goes
    back as a RuntimeError of its type and message; one that can, as itself."""

    class Stubborn(Exception):
        def __init__(self, a, b):
            super().__init__(f"{a} and {b}")

    for err, back in [(Stubborn(1, 2), RuntimeError("Stubborn: 1 and 2")), (ValueError("bad"), ValueError("bad"))]:
        ret = picklable(JobReturn(status=JobStatus.FAILED, _return_value=err))
        again = pickle.loads(pickle.dumps(ret))._return_value
        assert type(again) is type(back) and str(again) == str(back)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "hydra.launcher.backend=dask",
            "hydra.launcher.backend must be one of ['local', 'ray', 'submitit'], got 'dask'",
        ),
        ("hydra.launcher.max_group_size=0", "hydra.launcher.max_group_size must be"),
        ("hydra.launcher.n_groups_parallel=2", "hydra.launcher.n_groups_parallel is backend=local's, got 2"),
    ],
)
def test_bad_launcher_options_are_named_before_any_job(tmp_path, monkeypatch, capsys, override, message):
    backend = [] if "backend=" in override else ["hydra.launcher.backend=ray"]
    assert multirun(monkeypatch, "train", tmp_path, [["seed=0"]], *TINY, *backend, override) == 1
    assert message in capsys.readouterr().err
    assert not list(tmp_path.rglob("eval.json"))


@pytest.mark.parametrize(
    ("launcher", "backend", "executor"), [("ray_cluster", "ray", "slurm"), ("slurm", "submitit", "slurm")]
)
def test_the_cluster_launchers_are_the_population_launcher(launcher, backend, executor):
    """hydra/launcher=ray_cluster and =slurm, which the README names, are the population
    launcher on Ray and on SLURM (one task per group, not per job)."""
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        cfg = compose("train", [f"hydra/launcher={launcher}"], return_hydra_config=True)
    options = cfg.hydra.launcher
    assert options._target_ == "hydra_plugins.pirl_population.population_launcher.PopulationLauncher"
    assert (options.backend, options.submitit.executor, options.max_group_size) == (backend, executor, None)
