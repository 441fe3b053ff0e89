"""The sweeps of :mod:`pirl.bench` (``--sweep``, ``--swarm-sweep``): one multirun through
each of two Hydra launchers in turn, its wall time, training rate and figures read back.
"""

from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from omegaconf import OmegaConf

from pirl.agents.actor_critic import training_frames
from pirl.bench import _rate, randn_floor_workload
from pirl.physics.flows import flow_config, make_flow
from pirl.summarize import collect, grouped

#: The paper's actor-physicist sweep (Table II's AP column on bk_colored), default budget.
AP_SWEEP = ("flow=bk_colored", "agent=a2c", "baseline=physicist", "baseline.phi=0.3,0.574,0.9,1.2", "seed=0,1,2,3,4")


#: Four seeds of the report's tracking swarm physicist learner (M = 4, λ = 0.1, default budget).
SWARM_SWEEP = (
    "marl=ppo",
    "marl.track=true",
    "loss.lmbda=0",
    "loss.gamma=null",
    "collector.rollout_steps=40",
    "swarm.swimmers=4",
    "swarm.cohesion=0.1",
    "seed=0,1,2,3",
)


def sweep_results(sweep_dir: Path) -> dict:
    """A finished training multirun read back: its jobs, flow and envs per job; per group
    of the swept keys other than ``seed`` (``"key=value,..."``), ``return_paper``'s mean
    over the seeds and its SE; and the training env steps per second, each job's (a
    population member's: its population's, ``population`` × its own steps over the
    population's seconds) averaged over the jobs. A failed job is an error: the timing
    would not be the sweep's."""
    rows, failed, swept = collect(sweep_dir)
    if failed or not rows:
        raise RuntimeError(f"the sweep in {sweep_dir} has failed jobs: {failed or 'no finished job'}")
    rates = []
    for row in rows:
        cfg = OmegaConf.load(sweep_dir / row["job"] / ".hydra" / "config.yaml")
        flow = OmegaConf.to_container(cfg.flow)
        steps = training_frames(cfg, flow_config(flow.pop("name"), **flow).n_steps) * row["result"].get("population", 1)
        rates.append(steps / row["result"]["train_seconds"])
    keys, groups = grouped(rows, swept)
    return {
        "jobs": len(rows),
        "flow": str(cfg.flow.name),
        "num_envs": int(cfg.collector.num_envs),
        "groups": {
            ",".join(f"{k}={v}" for k, v in zip(keys, key, strict=True)): dict(
                zip(("mean", "sem"), group["return_paper"], strict=True), seeds=group["seeds"]
            )
            for key, group in groups.items()
        },
        "train_steps_per_s": sum(rates) / len(rates),
    }


def bench_sweep(
    overrides: Sequence[str] = AP_SWEEP,
    launchers: Sequence[str] = ("population", "joblib"),
    out_dir: Path | None = None,
    entry: str = "train",
) -> dict:
    """The multirun ``python -m pirl.<entry> -m <overrides>`` through each Hydra launcher in
    turn, in ``out_dir`` (default: a temporary directory): per launcher its wall seconds
    (start-up, D̃ estimates, training and evaluation) and :func:`sweep_results`; the
    first launcher's speed-up over each other one, and per group the two launchers'
    difference in combined SEs (the same seeds: equal within sampling error); and, for
    ``pirl.train``, the randn floor of the population's batch, as env steps per second."""
    result: dict = {"entry": entry, "overrides": list(overrides), "launchers": {}}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(out_dir or tmp)
        for launcher in launchers:
            sweep_dir = root / launcher
            command = [sys.executable, "-m", f"pirl.{entry}", "-m", *overrides, "logger=none"]
            command += [f"hydra/launcher={launcher}", f"hydra.sweep.dir={sweep_dir}"]
            start = time.perf_counter()
            done = subprocess.run(command, capture_output=True, text=True)
            wall = time.perf_counter() - start
            if done.returncode != 0:
                raise RuntimeError(f"{' '.join(command)} failed:\n{done.stderr[-3000:]}")
            result["launchers"][launcher] = {"wall_s": wall, **sweep_results(sweep_dir)}
    first, *others = (result["launchers"][name] for name in launchers)
    for name, other in zip(launchers[1:], others, strict=True):
        result[f"speedup_over_{name}"] = other["wall_s"] / first["wall_s"]
        result[f"z_against_{name}"] = {
            group: (r["mean"] - other["groups"][group]["mean"]) / math.hypot(r["sem"], other["groups"][group]["sem"])
            for group, r in first["groups"].items()
        }
    if entry == "train":  # a swarm's env steps are M particles' each: no pair floor
        floor, substeps = randn_floor_workload(first["flow"], first["jobs"] * first["num_envs"])
        result["randn_floor_steps_per_s"] = _rate(floor, substeps / make_flow(first["flow"]).config.n_substeps, 0.5)
    return result


def format_sweep(sweep: dict) -> str:
    """One line: the first launcher's wall time and training rate, then each other one's
    wall time, the speed-up over it and the largest difference of a group in SEs."""
    (first, r), *others = sweep["launchers"].items()
    line = f"pirl.{sweep.get('entry', 'train')} sweep ({r['jobs']} jobs) through {first}: {r['wall_s']:.1f} s, "
    line += f"training {r['train_steps_per_s']:.3g} env steps/s"
    if "randn_floor_steps_per_s" in sweep:
        line += f" (randn floor {sweep['randn_floor_steps_per_s']:.3g})"
    for name, other in others:
        z = max(abs(v) for v in sweep[f"z_against_{name}"].values())
        line += f"; {name}: {other['wall_s']:.1f} s ({sweep[f'speedup_over_{name}']:.1f}×), largest |Δ|/SE {z:.2f}"
    return line
