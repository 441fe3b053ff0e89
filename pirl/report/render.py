"""The text of ``REPORT.md``, and ``runs.json``, the record of the report's own runs
(date, commit, machine, jobs run and reused, seconds) that its first lines list.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from omegaconf import DictConfig

from pirl.io import write_json
from pirl.report.figures.common import Figure
from pirl.report.plan import Plan, flow_overrides


def _commit() -> str:
    """The short hash of the checkout pirl runs from (``unknown`` outside git)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent
        )
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _machine() -> str:
    """The OS, architecture, CPU count and torch version, for the runs' record."""
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}"


def record_run(out_dir: Path, entry: dict) -> list[dict]:
    """Append this run (date, commit, machine, jobs, seconds) to ``runs.json``; return them all."""
    path = out_dir / "runs.json"
    runs = json.loads(path.read_text()) if path.is_file() else []
    runs.append({"date": time.strftime("%Y-%m-%d %H:%M"), "commit": _commit(), "machine": _machine(), **entry})
    write_json(path, runs)
    return runs


def render(
    cfg: DictConfig,
    plan: Plan,
    table_md: str,
    refs_md: str,
    figures: Sequence[Figure],
    runs: list[dict],
    regret_md: str = "",
    differences_md: str = "",
    swarm_md: str = "",
    questions_md: str = "",
) -> str:
    """``REPORT.md``: the runs, Table II with its protocol, its paired differences and the
    references, the regret table (where the experiment has them), then each figure with
    its caption."""
    sizes = plan.sizes
    episode_length = "" if sizes.horizon is None else f" of T = {sizes.horizon:g}, not the flow's own"
    command = (
        f"python -m pirl.report experiment={cfg.experiment.name}{' report.quick=true' if cfg.report.quick else ''}"
    )
    parts = [
        f"# {cfg.experiment.name}: Table II and figures{' (quick)' if cfg.report.quick else ''}",
        "",
        f"Produced by `{command}`; its runs in this directory (`runs.json`):",
        "",
        *(
            f"- {r['date']}, commit `{r['commit']}`, {r['machine']}: {r['jobs_run']} jobs run, "
            f"{r['jobs_reused']} reused, {r['seconds']:.0f} s"
            for r in runs
        ),
        "",
        "## Table II, extended",
        "",
        f"`return_paper` (the paper's metric: the undiscounted sum of the step rewards over an "
        f"episode{episode_length}), mean ± SE over {sizes.seeds} seeds, each seed a "
        f"{sizes.eval_episodes}-episode "
        f"evaluation of the deterministic policy; learning agents trained for {sizes.train_episodes} "
        f"episodes (`ap_paper`: {sizes.ap_paper_episodes}). Columns: the paper's PC and AP, then ours: "
        "PC (prescribed control at φ), the actor-physicist (A2C with the physicist at φ as the "
        "baseline), the actor-physicist with the self-consistent physicist (`baseline.track=true`: "
        "the physicist's φ follows the actor's mean gain after each update, starting at φ), with the "
        "TD(0) advantage (`loss.lmbda=0`, the learning rate annealed from 5e-3, the actor's gain "
        "φ(t, log|s|): `baseline=tracking baseline.calibrate=false`) and with A2C's λ = 1 (gain φ(t)), "
        "the calibrated physicist (`baseline=tracking`: that, with D̃ refitted to each batch), `ap_paper` (the "
        "authors' published update: their actor, their cross-term loss, lr 1e-5, one update per "
        "step; mean ± SE over its learners, then their "
        "median and how many diverged: Fig. ap_paper_gains), A2C and PPO with learned critics "
        "(actors started at the gain φ), PPO with the physicist, and the hybrid (the "
        "actor-physicist's actor with the fixed-φ fallback). AP − PC compares gains over PC "
        "measured in one simulator, the comparison DESIGN.md asks for. The paper's AP column "
        "is not what its published loop gives: `ap_paper`, like a literal port of the authors' "
        "code that shares only the env, ends with its gains spread below φ "
        "(`docs/ap_paper.md`, 20 learners per row, the two compared by distribution).",
        "",
        table_md,
        *(
            [
                "Paired differences of `return_paper`, seed by seed (the same training seed and the same "
                "evaluation episodes): mean ± SE over the seeds both methods finished (their number in "
                "parentheses).",
                "",
                differences_md,
            ]
            if differences_md
            else []
        ),
        "References, mean ± SE over seeds: the best constant gain of each flow over PC's gains, "
        "in both metrics (`return_discounted` is Σ γ^k r_k with γ = e^{−νΔ}), and the cells "
        "outside Table II.",
        "",
        refs_md,
    ]
    if questions_md:
        parts += [
            "## The paper's open questions",
            "",
            "(1) Would a wider state let the agent tell atypical episodes apart? (2) Would a principled "
            "choice of the hybrid's window and threshold improve it? The hybrid (auto threshold) falls back "
            "where the actor's window mean of the physicist's advantage is below what prescribed control's "
            "own falls below in 5% of its episodes (`agent.threshold=auto`, `docs/baselines.md`); Fig. "
            "hybrid_grid sweeps n and a normal-theory threshold. Each row below holds it to the better of "
            "its two parts, the actor-physicist and PC at φ.",
            "",
            questions_md,
        ]
    if regret_md:
        experiment = cfg.experiment
        against = experiment.methods[experiment.regret_against].label
        described = ", ".join(f"`{f}` ({' '.join(flow_overrides(experiment, f))})" for f in plan.regret_flows)
        parts += [
            "## Regret against the known optimum",
            "",
            f"On {described}, where the optimal control is known, under the discounted objective it "
            f"solves: each agent's `return_discounted` J against J* of {against} on the same "
            f"evaluation episodes (the same seed); mean ± SE over {sizes.seeds} seeds of J and of the "
            "seeds' regrets. The learners are trained for that objective with `loss.gamma=null` "
            "(γ = e^{−νΔ}, a physicist at the flow's ν), their actors starting at the gain φ*, the "
            "flow's stationary optimum of the undiscounted cost, where their overrides leave them; "
            f"each method's overrides are in `conf/experiment/{experiment.name}.yaml`.",
            "",
            regret_md,
        ]
    if swarm_md:
        methods = cfg.experiment.methods
        budgets = {plan.train_episodes(s) for s in methods.values() if s.table == "swarm" and "marl=ppo" in s.overrides}
        learners = " or ".join(str(b) for b in sorted(budgets)) or "no"
        parts += [
            "## Swarms",
            "",
            "M swimmers after one target in one flow realisation (`pirl.SwarmEnv`, `python -m pirl.swarm`; the "
            "physics and its checks in `docs/swarm.md`), each swimmer's cost β|s_i|² + |a_i|² + λ|s_i − s̄|² "
            "with the cohesion weight λ around the swarm's mean separation s̄. Each cell is the return per "
            "swimmer (`return_paper`, averaged over the swarm's swimmers), mean ± SE over the method's seeds "
            f"(at most {sizes.seeds}), each a {sizes.eval_episodes}-episode evaluation; on white BK, each "
            "method's regret "
            "(J* − J)/|J*| of `return_discounted` against the team optimum (φ_∥(t) = P(t; β) on s̄, "
            "φ_⊥(t) = P(t; β + λ) on s_i − s̄) on the same evaluation episodes, mean ± SE over seeds. "
            f"Learners (`marl=ppo`) trained for {learners} episodes; each method's overrides and grid in "
            f"`conf/experiment/{cfg.experiment.name}.yaml`.",
            "",
            swarm_md,
        ]
    for fig in figures:
        parts += [f"## Fig. {fig.name}", "", f"![{fig.name}]({fig.path.name})", "", fig.caption, ""]
    return "\n".join(parts)
