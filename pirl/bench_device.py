"""``python -m pirl.bench --device cuda``: the env at large batches and a population's
training on a device, each against the randn floor measured on the same device, and the
same figures on the CPU in the same run (their ratio, device over CPU).

- **env**: substeps per second through ``SwimmerEnv.step`` at each of
  :data:`LARGE_BATCHES` envs, and the *randn floor* there (``torch.randn`` normals per
  second in the env's own call shape, from a generator on that device, divided by the
  normals a substep draws), measured in turn (:func:`pirl.bench._rates`);
- **population**: env steps per second of :class:`~pirl.agents.population.Population`'s
  training (P members of the default actor-physicist, collection and updates, one env of
  P × ``num_envs``), against the randn floor of that batch as env steps per second.

Every timed call ends with a wait for the device's queued work (:func:`pirl.bench.synchronized`).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from pirl.bench import _rate, _rates, env_workload, randn_floor_workload, synchronized
from pirl.physics.flows import FLOWS, make_flow
from pirl.validation import check_device, check_int

#: The env batch sizes measured on the device and on the CPU.
LARGE_BATCHES = (16384, 131072)
#: The population: P members (the AP sweep's 4 gains × 5 seeds) of ``num_envs`` envs each.
POPULATION_MEMBERS, POPULATION_ENVS = 20, 256


def _devices(device: torch.device) -> list[torch.device]:
    """The device, then the CPU to compare with (the CPU once where it is the device)."""
    return [device] if device.type == "cpu" else [device, torch.device("cpu")]


def env_rates(name: str, num_envs: int, device: torch.device, min_time: float) -> dict[str, float]:
    """Substeps per second of ``flow`` at ``num_envs`` envs on ``device``, its randn floor
    there, and their ratio."""
    rates = _rates(
        {"env": env_workload(name, num_envs, device=device), "floor": randn_floor_workload(name, num_envs, device)},
        min_time,
    )
    return {
        "substeps_per_s": rates["env"],
        "randn_floor_substeps_per_s": rates["floor"],
        "over_floor": rates["env"] / rates["floor"],
    }


def population_rates(
    device: torch.device, members: int, num_envs: int, episodes: int, min_time: float
) -> dict[str, float | int]:
    """Env steps per second (all members') of a population of ``members`` default
    actor-physicists (gains 0.3 … 1.2, seeds 0 …, D̃ = D(d+2)(d−1): no Lyapunov estimate)
    of ``num_envs`` envs each trained for ``episodes`` episodes on ``device``; the randn
    floor of its batch, as env steps per second; their ratio."""
    from pirl.agents.actor_critic import training_frames
    from pirl.agents.population import Population, member
    from pirl.schema import compose_config

    gains = (0.3, 0.574, 0.9, 1.2)
    sizes = [f"collector.num_envs={num_envs}", f"train.episodes={episodes}", "logger=none", "baseline.dtilde=null"]
    cfg = compose_config("train", [*sizes, f"device={device}"])
    with tempfile.TemporaryDirectory() as out:
        runs = []
        for i in range(members):
            own = cfg.copy()
            own.seed, own.baseline.phi = i, gains[i % len(gains)]
            runs.append(member(own, Path(out) / str(i), training=True))
        population = Population(runs)
        train = synchronized(lambda: population.train(progress=False), device)
        start = time.perf_counter()
        train()
        seconds = time.perf_counter() - start
    steps = members * training_frames(runs[0].cfg, runs[0].flow.n_steps)
    flow = runs[0].flow.name
    floor, substeps = randn_floor_workload(flow, members * num_envs, device)
    floor_steps = _rate(floor, substeps / make_flow(flow).config.n_substeps, min_time)
    return {
        "members": members,
        "num_envs": num_envs,
        "steps_per_s": steps / seconds,
        "randn_floor_steps_per_s": floor_steps,
        "over_floor": steps / seconds / floor_steps,
    }


def bench_device(
    device: torch.device | str,
    flows=None,
    batch_sizes=LARGE_BATCHES,
    min_time: float = 0.5,
    members: int = POPULATION_MEMBERS,
    num_envs: int = POPULATION_ENVS,
    episodes: int | None = None,
) -> dict:
    """:func:`env_rates` of ``flows`` (default: every flow) at ``batch_sizes`` and
    :func:`population_rates` (``episodes``: default 2 × ``num_envs``, ten iterations of
    the default collector), on ``device`` and on the CPU; ``device_over_cpu``, each rate
    on the device over the CPU's. The JSON object ``python -m pirl.bench --device`` prints."""
    device = torch.device(device)
    devices = _devices(device)
    result: dict = {
        "device": str(device),
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "threads": torch.get_num_threads(),
        "torch_version": torch.__version__,
        "flows": {},
    }
    for name in FLOWS if flows is None else flows:
        result["flows"][name] = {}
        for n in batch_sizes:
            rates = {str(d): env_rates(name, n, d, min_time) for d in devices}
            rates["device_over_cpu"] = rates[str(device)]["substeps_per_s"] / rates["cpu"]["substeps_per_s"]
            result["flows"][name][str(n)] = rates
    episodes = 2 * num_envs if episodes is None else episodes
    population = {str(d): population_rates(d, members, num_envs, episodes, min_time) for d in devices}
    population["device_over_cpu"] = population[str(device)]["steps_per_s"] / population["cpu"]["steps_per_s"]
    result["population"] = population
    return result


def format_device_table(result: dict) -> str:
    """A markdown table of :func:`bench_device`'s env rates and a line for the population."""
    device = result["device"]
    lines = [
        f"{device} ({result['device_name']}) against the CPU ({result['threads']} threads), "
        f"torch {result['torch_version']}",
        "",
        f"| flow | envs | {device} substeps/s | {device} randn floor | / floor | cpu substeps/s | cpu randn floor "
        f"| / floor | {device} / cpu |",
        "|---" * 9 + "|",
    ]
    for name, sizes in result["flows"].items():
        for n, rates in sizes.items():
            on, cpu = rates[device], rates["cpu"]
            cells = [on["substeps_per_s"], on["randn_floor_substeps_per_s"], on["over_floor"]]
            cells += [cpu["substeps_per_s"], cpu["randn_floor_substeps_per_s"], cpu["over_floor"]]
            cells += [rates["device_over_cpu"]]
            lines.append(f"| {name} | {n} | " + " | ".join(f"{c:.3g}" for c in cells) + " |")
    population = result["population"]
    on, cpu = population[device], population["cpu"]
    lines.append(
        f"\npopulation of {on['members']} × {on['num_envs']} envs (default actor-physicist): {device} "
        f"{on['steps_per_s']:.3g} env steps/s ({on['over_floor']:.3g} of its randn floor "
        f"{on['randn_floor_steps_per_s']:.3g}), "
        f"cpu {cpu['steps_per_s']:.3g} ({cpu['over_floor']:.3g} of {cpu['randn_floor_steps_per_s']:.3g}): "
        f"{population['device_over_cpu']:.3g}×"
    )
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``python -m pirl.bench``'s options of this bench: ``--device`` and its sizes."""
    parser.add_argument(
        "--device",
        help="instead: the env at large batches and a population's training on this device (cpu, cuda[:N]) "
        "against its randn floor, and on the CPU",
    )
    parser.add_argument("--batch-sizes", type=int, nargs="+", help="with --device: the env batch sizes (16384 131072)")
    parser.add_argument(
        "--population",
        type=int,
        nargs=2,
        metavar=("MEMBERS", "ENVS"),
        help=f"with --device: the population's members and envs per member ({POPULATION_MEMBERS} {POPULATION_ENVS})",
    )


def from_arguments(args: argparse.Namespace) -> dict:
    """:func:`bench_device`'s keyword arguments from the parsed options, each checked
    (``ValueError`` naming the option) before any compute."""
    check_device(args.device, "--device")
    for name, values in (("--batch-sizes", args.batch_sizes or []), ("--population", args.population or [])):
        for value in values:
            check_int(name, value, low=1, high=10_000_000)
    sizes = {"device": args.device, "min_time": args.min_time}
    if args.batch_sizes:
        sizes["batch_sizes"] = tuple(args.batch_sizes)
    if args.population:
        sizes |= dict(zip(("members", "num_envs"), args.population, strict=True))
    return sizes
