"""The benchmark runs and reports the documented JSON keys (speed itself is not tested)."""

import json
import re

import pytest
import yaml
from fixture_runs import write_eval
from omegaconf import OmegaConf

from pirl import bench, bench_device, bench_sweep
from pirl.physics.flows import FLOWS
from pirl.schema import compose_config


def test_bench_json_layout(capsys):
    result = bench.run_benchmarks(batch_sizes=(1, 8), min_time=0.01, training_episodes=2, compiled=False, swarm=(2, 8))
    assert set(result) >= {"flows", "threads", "torch_version", "gym", "train", "swarm"}
    swarm = result["swarm"]["flows"]
    assert set(swarm) == set(FLOWS) and all(r["swarm_substeps_per_particle_per_s"] > 0 for r in swarm.values())
    assert set(result["gym"]) == {"single_env_steps_per_s", "vector_64_steps_per_s", "speedup"}
    assert set(result["train"]) == {"steps_per_s", "single_env_steps_per_s", "speedup"}
    assert result["train"]["steps_per_s"] > 0
    for name in FLOWS:
        r = result["flows"][name]
        assert set(r["substeps_per_s"]) == {"1", "8"}
        baselines = [r["randn_floor_substeps_per_s"], r["numpy_single_env_substeps_per_s"]]
        assert all(value > 0 for value in [*r["substeps_per_s"].values(), *baselines])
        assert set(r["env_steps_per_s"]) == {"1", "64"}
        assert r["gym_over_numpy"] == pytest.approx(r["gym_single_env_steps_per_s"] / r["numpy_single_env_steps_per_s"])
        assert "gym_single_env_steps_per_s_compiled" not in r
    assert "| abc |" in bench.format_table(result) and "training" in bench.format_table(result)
    assert "swarm abc (M = 2, 8 swarms)" in bench.format_table(result)
    json.dumps(result)


def test_bench_sb3_reports_ppo_against_its_ceiling():
    result = bench.bench_sb3(timesteps=64)
    assert set(result) == {"ppo_steps_per_s", "ppo_null_env_steps_per_s", "fraction_of_ceiling"}
    assert result["fraction_of_ceiling"] == pytest.approx(
        result["ppo_steps_per_s"] / result["ppo_null_env_steps_per_s"]
    )


def test_sweep_results_pool_the_seeds_and_count_a_population_s_steps(tmp_path):
    """A hand-written sweep of 2 gains × 2 seeds, run as one population of 4 members of
    8 envs (1 batch of 8 × 40 steps on T = 2: 320 steps each) in 0.5 s."""
    returns = {(0.6, 0): -0.20, (0.6, 1): -0.22, (1.1, 0): -0.30, (1.1, 1): -0.36}
    for job, ((phi, seed), paper) in enumerate(returns.items()):
        overrides = [f"baseline.phi={phi}", f"seed={seed}"]
        cfg = compose_config("train", ["collector.num_envs=8", "flow.horizon=2.0", "train.episodes=8", *overrides])
        (tmp_path / str(job) / ".hydra").mkdir(parents=True)
        OmegaConf.save(cfg, tmp_path / str(job) / ".hydra" / "config.yaml")
        (tmp_path / str(job) / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
        result = json.loads(write_eval(tmp_path / str(job), paper).read_text())
        bench_keys = {"population": 4, "train_seconds": 0.5}
        (tmp_path / str(job) / "eval.json").write_text(json.dumps(result | bench_keys))
    got = bench_sweep.sweep_results(tmp_path)
    assert (got["jobs"], got["flow"], got["num_envs"]) == (4, "bk_colored", 8)
    assert got["train_steps_per_s"] == pytest.approx(4 * 320 / 0.5)
    assert got["groups"] == {
        "baseline.phi=0.6": {"mean": pytest.approx(-0.21), "sem": pytest.approx(0.01), "seeds": 2},
        "baseline.phi=1.1": {"mean": pytest.approx(-0.33), "sem": pytest.approx(0.03), "seeds": 2},
    }
    (tmp_path / "3" / "eval.json").unlink()
    with pytest.raises(RuntimeError, match="failed jobs"):
        bench_sweep.sweep_results(tmp_path)


@pytest.mark.device
def test_bench_device_layout_on_the_device_and_the_cpu(device):
    """``python -m pirl.bench --device``'s object: each rate on the device and on the CPU
    (once where they are one), each against its own randn floor, and their ratio."""
    result = bench_device.bench_device(
        device, flows=["bk"], batch_sizes=(8,), min_time=0.01, members=2, num_envs=4, episodes=4
    )
    devices = {str(device), "cpu"}
    assert result["device"] == str(device)
    for rates in (result["flows"]["bk"]["8"], result["population"]):
        assert set(rates) == devices | {"device_over_cpu"}
    for d in devices:
        env, population = result["flows"]["bk"]["8"][d], result["population"][d]
        assert env["over_floor"] == pytest.approx(env["substeps_per_s"] / env["randn_floor_substeps_per_s"])
        assert population["over_floor"] == pytest.approx(
            population["steps_per_s"] / population["randn_floor_steps_per_s"]
        )
        assert (population["members"], population["num_envs"]) == (2, 4)
    on, cpu = result["population"][str(device)], result["population"]["cpu"]
    assert result["population"]["device_over_cpu"] == pytest.approx(on["steps_per_s"] / cpu["steps_per_s"])
    assert "| bk | 8 |" in bench_device.format_device_table(result)
    json.dumps(result)


def test_bench_device_options_are_checked_before_any_compute(capsys):
    for argv, message in (
        (["--device", "gpu"], r"--device must be 'cpu' or 'cuda\[:N\]', got 'gpu'"),
        (["--device", "cpu", "--population", "0", "4"], r"--population must be an integer in \[1, 10000000\], got 0"),
    ):
        with pytest.raises(SystemExit):
            bench.main(argv)
        assert re.search(message, capsys.readouterr().err)
