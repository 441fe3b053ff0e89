"""``python -m pirl.bench [--json] [--sweep] [--swarm-sweep] [--sb3] [--device cuda]``: throughput of the
environments, as ratios against baselines measured in the same run.

For each flow: Euler–Maruyama substeps per second through ``SwimmerEnv.step`` at
several batch sizes; the *randn floor* (``torch.randn`` float32 normals per second,
drawn in the env's own call shape at the largest batch, divided by the normals the
flow draws per substep); and, at small batches, env steps per second of
``SwimmerEnv`` with 1 and 64 envs, of the gymnasium single env and of the *numpy
single env* (the flow's float64 scalar loop, one normal draw per env step), the
fair baseline of one env stepped at a time. The largest batch, its compiled twin and
the floor are measured in turn, as are the small-batch rates, best of three rounds,
so that the ratios between them hold on a shared machine whose speed drifts between
seconds. ``--sb3`` adds stable-baselines3's PPO on the gymnasium env against PPO on
an env that does nothing (its ceiling). ``--device`` measures instead the env at large
batches and a population's training on that device and on the CPU (:mod:`pirl.bench_device`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import torch

from pirl.envs.swimmer import SwimmerEnv
from pirl.physics.flows import FLOWS, make_flow
from pirl.validation import check_int, check_real

BATCH_SIZES = (1, 1024, 16384)
#: The batch sizes of the small-batch comparison against one env stepped at a time.
SMALL_BATCHES = (1, 64)


Workload = tuple[Callable[[], None], float]


def _timed(fn: Callable[[], None], work: float, min_time: float) -> float:
    """``work`` units per second of ``fn``, called repeatedly for at least ``min_time``."""
    calls, start = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_time:
            return calls * work / elapsed


def _rates(workloads: dict[str, Workload], min_time: float, rounds: int = 3) -> dict[str, float]:
    """Best-of-``rounds`` rate of each workload, the workloads measured in turn within
    each round, so that a rate and the baseline it is divided by see the same load."""
    for fn, _ in workloads.values():
        fn()  # warm-up
    best = dict.fromkeys(workloads, 0.0)
    for _ in range(rounds):
        for key, (fn, work) in workloads.items():
            best[key] = max(best[key], _timed(fn, work, min_time))
    return best


def _rate(fn: Callable[[], None], work: float, min_time: float) -> float:
    """Best-of-three rate of ``work`` units per second of ``fn``, each run ≥ ``min_time``."""
    return _rates({"": (fn, work)}, min_time)[""]


def synchronized(fn: Callable[[], None], device: torch.device | str = "cpu") -> Callable[[], None]:
    """``fn``, then (on a CUDA device) a wait for the device's queued work, so that a timed
    call counts the work it launched, not only its launches."""
    device = torch.device(device)
    if device.type != "cuda":
        return fn

    def run() -> None:
        fn()
        torch.cuda.synchronize(device)

    return run


def env_workload(name: str, num_envs: int, compile_flow: bool = False, device: torch.device | str = "cpu") -> Workload:
    """20 steps of ``SwimmerEnv.step`` at gain φ = 1 after a reset on ``device``, and their
    substeps (summed over the batch); with ``compile_flow``, of the ``torch.compile``-d
    substep loop (the first call, the warm-up, pays the compile)."""
    env = SwimmerEnv(name, num_envs=num_envs, seed=0, compile_flow=compile_flow, device=device)
    td = env.reset()
    td["action"] = torch.ones(num_envs, 1, device=env.device)
    steps = 20

    def run() -> None:
        env.reset()
        for _ in range(steps):
            env.step(td)

    return synchronized(run, env.device), steps * num_envs * env.config.n_substeps


def randn_floor_workload(name: str, num_envs: int, device: torch.device | str = "cpu") -> Workload:
    """One ``torch.randn`` call in the flow's call shape on ``device`` (from a generator
    there), and the substeps its normals serve."""
    flow = make_flow(name)
    shape = (flow.config.n_substeps, flow.normals_per_substep, num_envs)
    generator = torch.Generator(device=device).manual_seed(0)
    draw = synchronized(lambda: torch.randn(shape, generator=generator, device=device), device)
    return draw, math.prod(shape) / flow.normals_per_substep


def env_substeps_per_s(name: str, num_envs: int, min_time: float) -> float:
    """Substeps per second of :func:`env_workload`."""
    return _rate(*env_workload(name, num_envs), min_time)


def numpy_workload(name: str) -> Workload:
    """20 steps of one environment stepped by the flow's numpy stepper
    (:meth:`~pirl.physics.flows.base.Flow.numpy_stepper`: float64 scalar math per
    substep, all the step's normals drawn in one numpy call, scaled in the draw) at gain
    φ = 1, and their substeps: what one env written for speed in numpy and Python does."""
    flow = make_flow(name)
    config = flow.config
    state = flow.initial_state(1, torch.Generator().manual_seed(0), dtype=torch.float64)
    step = flow.numpy_stepper({key: value[..., 0].numpy() for key, value in state.items()})
    rng, shape, action = np.random.default_rng(0), (config.n_substeps, flow.normals_per_substep), np.ones(1)
    steps, normal, std = 20, rng.normal, flow.noise_std

    def run() -> None:
        for _ in range(steps):
            step(action, normal(0.0, std, shape))

    return run, steps * config.n_substeps


def gym_single_env_workload(env_id: str, gain: float = 1.0, **kwargs: Any) -> Workload:
    """One step of ``gymnasium.make(env_id, **kwargs)`` at a constant gain, resetting as
    the vector env's next-step autoreset does: the call after an episode's end is a
    reset, and counts as a step."""
    env = gymnasium.make(env_id, **kwargs)  # pirl's ids are registered on import
    action = np.full(env.action_space.shape, gain, dtype=env.action_space.dtype)
    env.reset(seed=0)
    ended = [False]

    def single_step() -> None:
        if ended[0]:
            env.reset()
            ended[0] = False
        else:
            _, _, terminated, truncated, _ = env.step(action)
            ended[0] = terminated or truncated

    return single_step, 1


def bench_small_batches(name: str, min_time: float, compiled: bool = True) -> dict:
    """Env steps per second at small batches, measured in turn: ``SwimmerEnv.step`` with 1
    and 64 envs, the gymnasium single env (and, with ``compiled``, its ``compile_flow=True``
    twin, the compile paid in the warm-up) and the flow's numpy single env; the ratios of
    the gymnasium and 1-env rates to the numpy one."""
    n_substeps = make_flow(name).config.n_substeps
    gym_id = FLOWS[name].gym_id
    workloads = {f"env_{n}": env_workload(name, n) for n in SMALL_BATCHES}
    workloads["gym"] = gym_single_env_workload(gym_id)
    if compiled:
        workloads["gym_compiled"] = gym_single_env_workload(gym_id, compile_flow=True)
    workloads["numpy"] = numpy_workload(name)
    rates = _rates(workloads, min_time)
    per_env_step = {"numpy": n_substeps} | {f"env_{n}": n_substeps for n in SMALL_BATCHES}
    steps = {key: rate / per_env_step.get(key, 1) for key, rate in rates.items()}
    result = {
        "env_steps_per_s": {str(n): steps[f"env_{n}"] for n in SMALL_BATCHES},
        "gym_single_env_steps_per_s": steps["gym"],
        "numpy_single_env_steps_per_s": steps["numpy"],
        "gym_over_numpy": steps["gym"] / steps["numpy"],
    }
    if compiled:
        result["gym_single_env_steps_per_s_compiled"] = steps["gym_compiled"]
    return result


def training_steps_per_s(overrides: list[str], episodes: int) -> float:
    """Env steps per second of ``pirl.train`` (collection plus updates, no evaluation)
    at the default config with ``overrides``, over ``episodes`` episodes. The
    physicist's D̃ (a Lyapunov estimate of a few seconds, cached per flow and seed in
    a run) is estimated before the clock starts: it is not training."""
    import tempfile

    from pirl.agents import check_run
    from pirl.agents.actor_critic import training_frames
    from pirl.schema import compose_config, validate_run

    cfg = compose_config("train", [*overrides, f"train.episodes={episodes}", "logger=none"])
    flow = validate_run(cfg)
    agent = check_run(cfg, flow)
    with tempfile.TemporaryDirectory() as out:
        agent.baseline.value(agent.gamma, cache_dir=Path(out))  # caches D̃ in out
        start = time.perf_counter()
        agent.train(Path(out), progress=False)
        elapsed = time.perf_counter() - start
    return training_frames(cfg, flow.n_steps) / elapsed


def bench_training(episodes: int = 250, single_env_episodes: int = 5) -> dict:
    """The default actor-physicist training against the same algorithm run one
    environment at a time (``collector.num_envs=1``), in the same run."""
    batched = training_steps_per_s([], episodes)
    single = training_steps_per_s(["collector.num_envs=1"], single_env_episodes)
    return {"steps_per_s": batched, "single_env_steps_per_s": single, "speedup": batched / single}


def bench_gym(
    env_id: str = "pirl/ABC-v0", num_envs: int = 64, min_time: float = 0.5, repeats: int = 3, gain: float = 1.1
) -> dict[str, float]:
    """Environment steps per second of ``gymnasium.make(env_id)`` and of the native
    ``gymnasium.make_vec(env_id, num_envs=num_envs)``, at a constant gain, in one run.

    Each rate is the best of ``repeats`` runs of at least ``min_time`` seconds, the
    single-env and vector runs interleaved so that a change of load hits both. Both
    reset as the vector env's next-step autoreset does: the call after an episode's
    end is a reset, and counts as a step. Returns ``single_env_steps_per_s``,
    ``vector_<num_envs>_steps_per_s`` and their ratio ``speedup``.
    """
    check_int("num_envs", num_envs, low=1)
    check_int("repeats", repeats, low=1)
    check_real("min_time", min_time, low=0.0, low_open=True, high=600.0)
    envs = gymnasium.make_vec(env_id, num_envs=num_envs)
    actions = np.full(envs.action_space.shape, gain, dtype=envs.action_space.dtype)
    envs.reset(seed=0)
    workloads = {"single": gym_single_env_workload(env_id, gain), "vector": (lambda: envs.step(actions), num_envs)}
    rates = _rates(workloads, min_time, repeats)
    envs.close()
    single, vector = rates["single"], rates["vector"]
    return {"single_env_steps_per_s": single, f"vector_{num_envs}_steps_per_s": vector, "speedup": vector / single}


class _NullEnv(gymnasium.Env):
    """An env that does nothing, with the spaces of ``like`` and its episode length:
    what stable-baselines3 costs on its own."""

    def __init__(self, like: gymnasium.Env, episode_steps: int):
        self.observation_space, self.action_space = like.observation_space, like.action_space
        self._obs = np.zeros(self.observation_space.shape, self.observation_space.dtype)
        self._episode_steps, self._k = episode_steps, 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._k = 0
        return self._obs, {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._k += 1
        return self._obs, 0.0, False, self._k >= self._episode_steps, {}


def bench_sb3(env_id: str = "pirl/BKColored-v0", timesteps: int = 4096) -> dict[str, float]:
    """Env steps per second of stable-baselines3's PPO (its defaults, CPU, ``timesteps``
    steps of ``learn``; rollouts of ``timesteps`` where that is below its 2,048) on
    ``gymnasium.make(env_id)`` and on an env that does nothing with the same spaces and
    episodes (the ceiling SB3 itself sets), in one run; their ratio
    ``fraction_of_ceiling``. Empty where stable-baselines3 is not importable."""
    try:
        from stable_baselines3 import PPO
    except ImportError:
        return {}
    check_int("timesteps", timesteps, low=1)
    env = gymnasium.make(env_id)
    envs = {"pirl": env, "null": _NullEnv(env, env.unwrapped.swimmer.config.n_steps)}
    rates = {}
    for key, target in envs.items():
        rollout = min(timesteps, 2048)
        model = PPO("MlpPolicy", target, n_steps=rollout, batch_size=min(rollout, 64), seed=0, device="cpu")
        start = time.perf_counter()
        model.learn(total_timesteps=timesteps)
        rates[key] = model.num_timesteps / (time.perf_counter() - start)
    return {
        "ppo_steps_per_s": rates["pirl"],
        "ppo_null_env_steps_per_s": rates["null"],
        "fraction_of_ceiling": rates["pirl"] / rates["null"],
    }


def run_benchmarks(
    flows=None,
    batch_sizes=BATCH_SIZES,
    min_time: float = 0.5,
    training_episodes: int = 250,
    gym: bool = True,
    compiled: bool = True,
    sweep: bool = False,
    swarm_sweep: bool = False,
    sb3: bool = False,
    swarm: tuple[int, int] | None = None,
) -> dict:
    """All measurements, as the JSON object ``python -m pirl.bench --json`` prints, for
    ``flows`` (names; default: every registered flow); ``sweep``: the AP sweep of
    :func:`pirl.bench_sweep.bench_sweep` too (minutes); ``swarm_sweep``: its sweep of swarm
    learners through the population and the basic launcher (minutes); ``sb3``:
    :func:`bench_sb3` too (tens of seconds); ``swarm``: the swarm env at (M, N) against as
    many pairs (:mod:`pirl.bench_swarm`; its default ``SWARM`` unless given)."""
    from pirl import bench_swarm

    result = {"threads": torch.get_num_threads(), "torch_version": torch.__version__, "flows": {}}
    top = max(batch_sizes)
    for name in FLOWS if flows is None else flows:
        if compiled:
            # every flow's compiled step is one code object (Flow._advance) to torch.compile,
            # whose recompile limit the flows and batch sizes of a run would exhaust (the
            # steps past it run eager): each flow starts from an empty cache
            torch._dynamo.reset()
        # the largest batch, its compiled twin and the randn floor in turn: their ratios
        # are the figures to read, so they share each round's load
        workloads = {"env": env_workload(name, top), "floor": randn_floor_workload(name, top)}
        if compiled:
            workloads["compiled"] = env_workload(name, top, compile_flow=True)
        rates = _rates(workloads, min_time)
        small = bench_small_batches(name, min_time, compiled)
        n_substeps = make_flow(name).config.n_substeps
        measured = {n: rate * n_substeps for n, rate in small["env_steps_per_s"].items()}
        result["flows"][name] = {
            "substeps_per_s": {
                str(n): measured.get(str(n)) or env_substeps_per_s(name, n, min_time) for n in batch_sizes
            }
            | {str(top): rates["env"]},
            "randn_floor_substeps_per_s": rates["floor"],
            "numpy_single_env_substeps_per_s": small["numpy_single_env_steps_per_s"] * n_substeps,
            **small,
        }
        if compiled:
            result["flows"][name]["substeps_per_s_compiled"] = {str(top): rates["compiled"]}
    if gym:
        result["gym"] = bench_gym(min_time=min_time)
    if training_episodes:
        result["train"] = bench_training(training_episodes, max(1, training_episodes // 50))
    if sweep or swarm_sweep:
        from pirl.bench_sweep import SWARM_SWEEP, bench_sweep

        if sweep:
            result["sweep"] = bench_sweep()
        if swarm_sweep:
            result["swarm_sweep"] = bench_sweep(SWARM_SWEEP, ("population", "basic"), entry="swarm")
    if sb3:
        result["sb3"] = bench_sb3()
    result["swarm"] = bench_swarm.bench_swarm(flows, swarm or bench_swarm.SWARM, min_time)
    return result


def format_table(result: dict) -> str:
    """Markdown tables of the env throughput and its ratios to the baselines: the batches
    against the randn floor and one numpy env, the small batches and the gymnasium env
    against the numpy env."""
    sizes = list(next(iter(result["flows"].values()))["substeps_per_s"])
    top = sizes[-1]
    lines = [
        "| flow | " + " | ".join(f"substeps/s @ {n}" for n in sizes) + f" | randn floor | @{top} / floor | numpy 1-env"
        f" | @{top} / numpy | compiled @{top} (/ floor) |",
        "|---" * (len(sizes) + 6) + "|",
    ]
    for name, r in result["flows"].items():
        rates, floor = r["substeps_per_s"], r["randn_floor_substeps_per_s"]
        numpy_rate = r["numpy_single_env_substeps_per_s"]
        cells = [f"{rates[n]:.3g}" for n in sizes]
        cells += [f"{floor:.3g}", f"{rates[top] / floor:.2f}", f"{numpy_rate:.3g}", f"{rates[top] / numpy_rate:.0f}×"]
        compiled = r.get("substeps_per_s_compiled", {}).get(top)
        cells += [f"{compiled:.3g} ({compiled / floor:.2f})" if compiled else "—"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| flow | " + " | ".join(f"SwimmerEnv @{n} env steps/s" for n in SMALL_BATCHES) + " | numpy 1-env "
        "| gymnasium 1-env | gymnasium / numpy | gymnasium compiled |",
        "|---" * (len(SMALL_BATCHES) + 5) + "|",
    ]
    for name, r in result["flows"].items():
        cells = [f"{r['env_steps_per_s'][str(n)]:.3g}" for n in SMALL_BATCHES]
        cells += [f"{r['numpy_single_env_steps_per_s']:.3g}", f"{r['gym_single_env_steps_per_s']:.3g}"]
        compiled = r.get("gym_single_env_steps_per_s_compiled")
        cells += [f"{r['gym_over_numpy']:.3g}", f"{compiled:.3g}" if compiled else "—"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if "gym" in result:
        g = result["gym"]
        lines.append(
            f"\ngymnasium ABC: make_vec(64) {g['vector_64_steps_per_s']:.3g} steps/s, "
            f"single env {g['single_env_steps_per_s']:.3g} steps/s: {g['speedup']:.0f}×"
        )
    if "train" in result:
        t = result["train"]
        lines.append(
            f"training (default a2c + physicist): {t['steps_per_s']:.3g} env steps/s, "
            f"one env at a time {t['single_env_steps_per_s']:.3g}: {t['speedup']:.0f}×"
        )
    for key in ("sweep", "swarm_sweep"):
        if key in result:
            from pirl.bench_sweep import format_sweep

            lines.append(format_sweep(result[key]))
    if "swarm" in result:
        from pirl.bench_swarm import format_swarm

        lines.append(format_swarm(result["swarm"]))
    if result.get("sb3"):
        sb3 = result["sb3"]
        lines.append(
            f"stable-baselines3 PPO on pirl/BKColored-v0: {sb3['ppo_steps_per_s']:.3g} env steps/s, on a "
            f"do-nothing env {sb3['ppo_null_env_steps_per_s']:.3g}: {sb3['fraction_of_ceiling']:.2f} of its ceiling"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--min-time", type=float, default=0.5, help="seconds per measurement (best of 3)")
    parser.add_argument("--training-episodes", type=int, default=250, help="budget of the training entry (0: skip)")
    parser.add_argument(
        "--sweep", action="store_true", help="the AP sweep through the population and joblib launchers too (minutes)"
    )
    parser.add_argument(
        "--swarm-sweep",
        action="store_true",
        help="a sweep of swarm learners' seeds through the population and the basic launcher too (minutes)",
    )
    parser.add_argument(
        "--sb3", action="store_true", help="stable-baselines3's PPO on the gymnasium env and on a do-nothing env too"
    )
    from pirl import bench_device

    bench_device.add_arguments(parser)
    args = parser.parse_args(argv)
    if args.device is not None:
        try:
            options = bench_device.from_arguments(args)
        except ValueError as err:
            parser.error(str(err))
        result, table = bench_device.bench_device(**options), bench_device.format_device_table
    else:
        result = run_benchmarks(
            min_time=args.min_time,
            training_episodes=args.training_episodes,
            sweep=args.sweep,
            swarm_sweep=args.swarm_sweep,
            sb3=args.sb3,
        )
        table = format_table
    sys.stdout.write((json.dumps(result, indent=2) if args.json else table(result)) + "\n")


if __name__ == "__main__":
    main()
