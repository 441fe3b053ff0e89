"""Profile one population training of ``python -m pirl.bench --sweep``'s AP sweep (20
members × 64 envs, bk_colored, a2c + physicist at φ = 0.3, 0.574, 0.9, 1.2 × seeds 0–4,
250 episodes each) and print where its time goes, as the table of
docs/population-profile.md.

    OMP_NUM_THREADS=1 python docs/population_profile.py /tmp/profile

cProfile of ``Population.train`` in CPU seconds (``time.process_time``: on a shared
machine the load inflates wall time more than CPU time), the D̃ estimates cached
before the clock starts. Run it with ``PYTHONPATH=<checkout>`` to profile another commit.
"""

import cProfile
import pstats
import re
import sys
import time
from pathlib import Path

from pirl.agents.population import Population, member
from pirl.schema import compose_config


def profile(out: Path) -> pstats.Stats:
    """The stats of one population training in ``out``; prints its speed."""
    overrides = ["flow=bk_colored", "agent=a2c", "baseline=physicist", "logger=none", f"baseline.cache_dir={out}/cache"]
    configs = [
        compose_config("train", [*overrides, f"baseline.phi={phi}", f"seed={seed}"])
        for phi in (0.3, 0.574, 0.9, 1.2)
        for seed in range(5)
    ]
    members = [member(cfg, out / f"m{i}", training=True) for i, cfg in enumerate(configs)]
    for m in members:
        m.out_dir.mkdir(parents=True, exist_ok=True)
    population = Population(members)  # estimates (and caches) each member's D̃
    profiler = cProfile.Profile(time.process_time)
    cpu = time.process_time()
    profiler.enable()
    seconds = population.train(progress=False)
    profiler.disable()
    cpu = time.process_time() - cpu
    steps = len(members) * 250 * members[0].flow.n_steps
    print(f"train: {seconds:.2f} s wall, {cpu:.2f} s CPU; {steps / seconds:.3g} env steps/s", file=sys.stderr)
    return pstats.Stats(profiler)


def parts(stats: pstats.Stats) -> list[tuple[str, float]]:
    """The training's CPU seconds by part, from the cumulative times of the functions."""
    table = stats.stats  # (file, line, name) -> (calls, primitive calls, own time, cumulative time, callers)

    def key(pattern: str) -> tuple:
        (found,) = [k for k in table if re.search(pattern, f"{k[0]}:{k[1]}({k[2]})")]
        return found

    def cumulative(pattern: str, caller: str | None = None) -> float:
        entry = table[key(pattern)]
        return entry[3] if caller is None else entry[4].get(key(caller), (0, 0, 0, 0.0))[3]

    train = cumulative(r"agents/population.py:\d+\(train\)")
    rollout = cumulative(r"collectors/_single.py:\d+\(rollout\)")
    stepping = cumulative(r"envs/common.py:\d+\(step_and_maybe_reset\)")
    step = cumulative(r"envs/common.py:\d+\(step\)$")
    reset = cumulative(r"envs/common.py:\d+\(reset\)$", r"envs/common.py:\d+\(maybe_reset\)")
    policy = cumulative(r"nn/modules/module.py:\d+\(_wrapped_call_impl\)", r"_single.py:\d+\(rollout\)")
    optimise = cumulative(r"agents/population.py:\d+\(_optimise\)")
    advantage = cumulative(r"actor_critic.py:\d+\(estimate_advantage\)")
    physicist = cumulative(r"modules/physicist.py:\d+\(forward\)")
    checkpoint = cumulative(r"agents/population.py:\d+\(checkpoint\)")
    return [
        ("partial resets (EnvBase.reset from maybe_reset)", reset),
        ("env step (EnvBase.step, TorchRL's step machinery included)", step),
        ("the rest of step_and_maybe_reset", stepping - step - reset),
        ("policy (the stacked actor, in the collector)", policy),
        ("the collector's own bookkeeping", rollout - stepping - policy),
        ("the physicist (in the advantage)", physicist),
        ("GAE besides the physicist", advantage - physicist),
        ("loss, backward, clipping, MemberAdam", optimise - advantage),
        ("checkpoints (population.pt every 10, the members' files at the end)", checkpoint),
        ("the loop's own (curves, logs, weights update)", train - rollout - optimise - checkpoint),
        ("train (under cProfile)", train),
    ]


if __name__ == "__main__":
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    print("| part | CPU seconds |\n|---|---|")
    for name, seconds in parts(profile(out)):
        print(f"| {name} | {seconds:.2f} |")
