"""Print the regret table of docs/swarm_training.md from pirl.swarm sweep directories.

    python docs/swarm_training_table.py <sweep dir> [<sweep dir> ...]

One row per job: the overrides that differ between the jobs (those they share are
printed first), J (return_discounted, mean ± SE over the evaluation episodes), the regret
against the team optimum (eval.json's, paired Monte Carlo) and the training seconds.
"""

import json
import sys
from pathlib import Path

import yaml


def jobs(sweeps: list[str]) -> list[tuple[list[str], dict]]:
    found = []
    for sweep in sweeps:
        for path in sorted(Path(sweep).glob("*/eval.json"), key=lambda p: int(p.parent.name)):
            overrides = yaml.safe_load((path.parent / ".hydra" / "overrides.yaml").read_text())
            found.append((overrides, json.loads(path.read_text())))
    return found


if __name__ == "__main__":
    found = jobs(sys.argv[1:])
    shared = set.intersection(*(set(overrides) for overrides, _ in found))
    print(f"shared overrides: {' '.join(o for o in found[0][0] if o in shared)}\n")
    print("| overrides | J (return_discounted) | regret | cut | train s |")
    print("|---|---|---|---|---|")
    for overrides, result in found:
        j, r = result["return_discounted"], result["regret"]
        own = " ".join(o for o in overrides if o not in shared)
        regret = f"{100 * r['mean']:.2f} ± {100 * r['sem']:.2f} %"
        print(
            f"| {own} | {j['mean']:.5f} ± {j['sem']:.5f} | {regret} | {result['cut_episodes']} "
            f"| {result['train_seconds']:.0f} |"
        )
