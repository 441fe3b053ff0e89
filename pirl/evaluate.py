"""``python -m pirl.evaluate``: evaluate an agent and write ``eval.json``.

Example::

    python -m pirl.evaluate flow=abc agent=pc agent.phi=1.1 eval.episodes=1000 seed=0

``eval.json`` (a contract other tools read) holds, for each of ``return_paper`` (the
paper's metric: the undiscounted sum of the step rewards) and ``return_discounted``
(Σ γ^k r_k, γ = e^{−νΔ}), the keys ``mean``, ``sem`` and ``median``; and
``episodes``, ``terminated_episodes``, ``flow``, ``agent``, ``phi``, ``seed``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from pirl.conf import agent_phi, flow_from, register_configs, validate_common
from pirl.envs.swimmer import SwimmerEnv
from pirl.evaluation import episode_returns, summary
from pirl.io import write_json
from pirl.modules.policies import optimal_control, prescribed_control

log = logging.getLogger(__name__)
register_configs()


def build_fixed_policy(cfg: DictConfig, flow):
    """The policy of a non-learning agent (``pc`` or ``optimal``) and its gain φ."""
    if cfg.agent.name == "optimal":
        return optimal_control(flow), None
    phi = agent_phi(cfg, flow)
    return prescribed_control(flow, phi), phi


def run(cfg: DictConfig, out_dir: Path, progress: bool = True) -> dict:
    """Evaluate ``cfg.agent`` on ``cfg.flow``; write and return the ``eval.json`` dict."""
    flow = flow_from(cfg)
    validate_common(cfg)
    policy, phi = build_fixed_policy(cfg, flow)
    torch.manual_seed(cfg.seed)
    env = SwimmerEnv(
        flow, num_envs=min(cfg.eval.episodes, cfg.eval.num_envs), device=cfg.device, dtype=cfg.dtype, seed=cfg.seed
    )
    returns = episode_returns(
        env, policy.to(env.device), cfg.eval.episodes, deterministic=cfg.eval.deterministic, progress=progress
    )
    result = {
        "return_paper": summary(returns.paper),
        "return_discounted": summary(returns.discounted),
        "episodes": int(returns.paper.numel()),
        "terminated_episodes": int(returns.terminated.sum()),
        "flow": flow.name,
        "agent": cfg.agent.name,
        "phi": phi,
        "seed": int(cfg.seed),
    }
    write_json(out_dir / "eval.json", result)
    log.info("wrote %s", out_dir / "eval.json")
    return result


def summary_line(result: dict) -> str:
    """The one line the CLI prints."""
    p, d = result["return_paper"], result["return_discounted"]
    phi = "" if result["phi"] is None else f" phi={result['phi']:.4g}"
    return (
        f"{result['flow']} {result['agent']}{phi} seed={result['seed']}: "
        f"return_paper={p['mean']:.5f} ± {p['sem']:.5f} (median {p['median']:.5f}), "
        f"return_discounted={d['mean']:.5f} ± {d['sem']:.5f}, "
        f"{result['episodes']} episodes, {result['terminated_episodes']} terminated"
    )


@hydra.main(version_base="1.3", config_path="../conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    result = run(cfg, Path(HydraConfig.get().runtime.output_dir))
    print(summary_line(result))


if __name__ == "__main__":
    main()
