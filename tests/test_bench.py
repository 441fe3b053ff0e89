"""The benchmark runs and reports the documented JSON keys (speed itself is not tested)."""

import json

from pirl import bench
from pirl.physics.flows import FLOWS


def test_bench_json_layout(capsys):
    result = bench.run_benchmarks(batch_sizes=(1, 8), min_time=0.01, training_episodes=2, compiled=False)
    assert set(result) >= {"flows", "threads", "torch_version", "gym", "train"}
    assert set(result["gym"]) == {"single_env_steps_per_s", "vector_64_steps_per_s", "speedup"}
    assert set(result["train"]) == {"steps_per_s", "single_env_steps_per_s", "speedup"}
    assert result["train"]["steps_per_s"] > 0
    for name in FLOWS:
        r = result["flows"][name]
        assert set(r["substeps_per_s"]) == {"1", "8"}
        baselines = [r["randn_floor_substeps_per_s"], r["numpy_single_env_substeps_per_s"]]
        assert all(value > 0 for value in [*r["substeps_per_s"].values(), *baselines])
    assert "| abc |" in bench.format_table(result) and "training" in bench.format_table(result)
    json.dumps(result)
