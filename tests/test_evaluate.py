"""``pirl.evaluate``: the eval.json contract, the CLI output, and Table II's PC column."""

import json
import math
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_module

from pirl.evaluate import run

#: DESIGN.md, Table II: prescribed control, the paper's figures.
PAPER_PC = [
    ("bk_colored", 0.3, -0.21477),
    ("bk_colored", 0.574, -0.17589),
    ("bk_colored", 0.9, -0.21680),
    ("bk_colored", 1.2, -0.26607),
    ("abc", 0.6, -0.40784),
    ("abc", 1.1, -0.32381),
    ("abc", 1.6, -0.40041),
    ("abc", 2.1, -0.49141),
]
KEYS = {"return_paper", "return_discounted", "episodes", "terminated_episodes"}
KEYS |= {"flow", "agent", "baseline", "phi", "seed"}


def _compose(*overrides):
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        return compose(config_name="evaluate", overrides=list(overrides))


@pytest.mark.parametrize(("flow", "phi", "paper"), PAPER_PC)
def test_table_ii_prescribed_control(tmp_path, flow, phi, paper):
    """Each PC figure within 4·√2·SE of the paper's (its figure carries the same noise)."""
    cfg = _compose(f"flow={flow}", "agent=pc", f"agent.phi={phi}", "eval.episodes=1000", "seed=0")
    result = run(cfg, tmp_path, progress=False)
    assert set(result) == KEYS
    assert json.loads((tmp_path / "eval.json").read_text()) == result
    r = result["return_paper"]
    assert result["episodes"] == 1000 and result["terminated_episodes"] == 0
    assert abs(r["mean"] - paper) < 4 * math.sqrt(2) * r["sem"]
    # the discounted return weighs late steps less: smaller in magnitude
    assert r["mean"] < result["return_discounted"]["mean"] < 0


def test_optimal_agent_beats_prescribed_on_white_bk(tmp_path):
    pc = run(_compose("flow=bk", "agent=pc", "eval.episodes=4000"), tmp_path / "pc", progress=False)
    opt = run(_compose("flow=bk", "agent=optimal", "eval.episodes=4000"), tmp_path / "opt", progress=False)
    d = opt["return_discounted"]["mean"] - pc["return_discounted"]["mean"]
    se = math.hypot(opt["return_discounted"]["sem"], pc["return_discounted"]["sem"])
    assert d > -4 * se  # the optimum is never worse than φ*, to the resolution of the sample
    assert opt["phi"] is None and opt["agent"] == "optimal"


def test_optimal_on_other_flows_is_an_error(tmp_path):
    with pytest.raises(
        ValueError, match="agent=optimal needs a flow whose optimal control is known, flow=bk; got flow='abc'"
    ):
        run(_compose("flow=abc", "agent=optimal"), tmp_path)


def test_cli_writes_eval_json_and_prints_one_line(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pirl.evaluate",
            "flow=abc",
            "agent.phi=1.1",
            "eval.episodes=50",
            "seed=3",
            f"hydra.run.dir={tmp_path}",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("abc pc phi=1.1 seed=3: return_paper=")
    result = json.loads((tmp_path / "eval.json").read_text())
    assert result["episodes"] == 50 and result["seed"] == 3 and result["phi"] == 1.1
    assert "episodes" in out.stderr  # the tqdm bar


def test_cli_bad_value_names_the_key(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "pirl.evaluate", "flow.kappa=-1", f"hydra.run.dir={tmp_path}"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 1
    assert out.stderr.strip().splitlines()[-1] == "error: flow.kappa must be in [0, 100], got -1.0"
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "eval.json").exists()
