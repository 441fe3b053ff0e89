"""``pirl.evaluate``: the eval.json contract, the CLI output, and Table II's PC column."""

import json
import math
import subprocess
import sys

import pytest
import torch
from hydra import compose, initialize_config_module
from scipy.integrate import solve_ivp

from pirl import SwimmerEnv, flow_config
from pirl.evaluate import run
from pirl.evaluation import completed_returns, episode_returns
from pirl.modules.policies import optimal_control, prescribed_control
from pirl.stats import mean_se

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
KEYS = {"return_paper", "return_discounted", "return_paper_completed", "episodes", "cut_episodes"}
KEYS |= {"flow", "agent", "baseline", "phi", "seed"}
#: DESIGN.md: the initial separation |s0| = 2π/10.
S0 = 2 * math.pi / 10


def _compose(*overrides):
    with initialize_config_module(config_module="pirl.conf", version_base="1.3"):
        return compose(config_name="evaluate", overrides=list(overrides))


#: The rows the device subset runs (one per flow; pirl.evaluate with device=...).
DEVICE_ROWS = {("bk_colored", 0.574), ("abc", 1.1)}


@pytest.mark.parametrize(
    ("flow", "phi", "paper"),
    [pytest.param(*row, marks=pytest.mark.device) if row[:2] in DEVICE_ROWS else row for row in PAPER_PC],
)
def test_table_ii_prescribed_control(tmp_path, flow, phi, paper, device):
    """Each PC figure within 4·√2·SE of the paper's (its figure carries the same noise)."""
    overrides = [f"flow={flow}", "agent=pc", f"agent.phi={phi}", "eval.episodes=1000", "seed=0", f"device={device}"]
    cfg = _compose(*overrides)
    result = run(cfg, tmp_path, progress=False)
    assert set(result) == KEYS
    assert json.loads((tmp_path / "eval.json").read_text()) == result
    r = result["return_paper"]
    assert result["episodes"] == 1000 and result["cut_episodes"] == 0
    assert result["return_paper_completed"] == r  # no cut: nothing to complete
    assert abs(r["mean"] - paper) < 4 * math.sqrt(2) * r["sem"]
    # the discounted return weighs late steps less: smaller in magnitude
    assert r["mean"] < result["return_discounted"]["mean"] < 0


def _riccati(
    dim: int, nu: float = 0.99, beta: float = 0.1, kappa: float = 0.001, D: float = 0.1, horizon: float = 10.0
):
    """The optimal cost-to-go P(t)|s|² + q(t) of white BK, by integrating
    dP/dt = P² + (ν − D̃)P − β and dq/dt = νq − dκP backwards from P(T) = q(T) = 0
    (D̃ = D(d+2)(d−1)); the solution is dense in t."""
    dtilde = D * (dim + 2) * (dim - 1)

    def rhs(t, y):
        P, q = y
        return [P * P + (nu - dtilde) * P - beta, nu * q - dim * kappa * P]

    sol = solve_ivp(rhs, (horizon, 0.0), [0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-15, dense_output=True)
    assert sol.success
    return sol.sol


def _scheme_return(gain, dim: int, nu=0.99, beta=0.1, kappa=0.001, D=0.1, delta=0.05, dt=0.005, steps=200):
    """E[Σ γ^k r_k] of the env's own discretisation under the gain φ_k = gain(kΔ) held
    over each step: Euler–Maruyama has the exact moment recursion
    E|s_{j+1}|² = ((1 − φ dt)² + D̃ dt) E|s_j|² + dκ dt, and the cost is the
    right-endpoint sum of dt e^{−ν t_j} (φ² + β) E|s_j|²."""
    dtilde = D * (dim + 2) * (dim - 1)
    m, total = S0**2, 0.0
    for k in range(steps):
        phi = gain(k * delta)
        for j in range(1, round(delta / dt) + 1):
            m = ((1 - phi * dt) ** 2 + dtilde * dt) * m + dim * kappa * dt
            total -= dt * math.exp(-nu * (k * delta + j * dt)) * (phi * phi + beta) * m
    return total


@pytest.mark.parametrize(("dim", "episodes"), [(2, 5000), (3, 2000)])
def test_optimal_agent_attains_the_riccati_cost_to_go_on_white_bk(tmp_path, dim, episodes):
    """agent=optimal's mean discounted return equals −(P(0)|s0|² + q(0)) within 4 SE."""
    overrides = ("flow=bk", f"flow.dim={dim}", "flow.max_separation=1e5", "agent=optimal")
    overrides += (f"eval.episodes={episodes}", f"eval.num_envs={episodes}")
    result = run(_compose(*overrides, "seed=0"), tmp_path, progress=False)
    assert result["phi"] is None and result["agent"] == "optimal" and result["cut_episodes"] == 0
    riccati = _riccati(dim)
    P0, q0 = riccati(0.0)
    expected = -(P0 * S0**2 + q0)
    if dim == 2:  # the reference itself: V(0, s0) ≈ −0.05453 with P(0) ≈ 0.1374
        assert abs(P0 - 0.1374) < 5e-5 and abs(expected - -0.05453) < 5e-6
    r = result["return_discounted"]
    assert abs(r["mean"] - expected) < 4 * r["sem"], (r, expected)
    # The scheme's O(dt) bias (Euler–Maruyama, right-endpoint cost), from its exact
    # moment recursion under the same gains, is below one SE (about 0.3 SE at d = 2,
    # 0.05 SE at d = 3): the comparison resolves the continuous-time optimum.
    assert abs(_scheme_return(lambda t: riccati(t)[0], dim) - expected) < r["sem"]


def test_optimal_control_beats_prescribed_phi_star_on_the_same_noise():
    """The paired difference of the discounted returns, optimal minus PC at φ*, over
    the same episodes (one env seed: the same initial directions and normals, since
    every step draws the same normals whatever the action), exceeds 4 SE of the
    per-episode differences."""
    config = SwimmerEnv("bk").config
    phi_star = (0.4 + math.sqrt(0.4**2 + 4 * 0.1)) / 2  # D̃ = 0.4, β = 0.1
    episodes = 1000

    def returns(policy):
        env = SwimmerEnv("bk", num_envs=episodes, seed=11)
        return episode_returns(env, policy, episodes, progress=False).discounted

    difference = returns(optimal_control(config)) - returns(prescribed_control(config, phi_star))
    se = difference.std().item() / math.sqrt(episodes)
    assert difference.mean().item() > 4 * se, (difference.mean().item(), se)


def test_the_completed_return_of_cut_episodes_is_the_uncut_return_on_white_bk():
    """On white BK the physicist's V_φ (ν = 0) is the exact expected cost to go of
    prescribed control at φ, so cut episodes completed with it average what the same
    control pays with no cut (max_separation 10⁵, other noise): within 4 SE of the
    difference, while the paper's return of the cut episodes (the rewards until the cut)
    falls short of it by more. Uncut episodes keep their return; a list of L gains is
    read as episode e's gain phi[e mod L]."""
    episodes, phi = 2000, 1.0
    cut_flow, whole_flow = flow_config("bk", max_separation=0.7), flow_config("bk", max_separation=1e5)
    cut = episode_returns(
        SwimmerEnv(cut_flow, num_envs=episodes, seed=3), prescribed_control(cut_flow, phi), episodes, progress=False
    )
    whole = episode_returns(
        SwimmerEnv(whole_flow, num_envs=episodes, seed=4), prescribed_control(whole_flow, phi), episodes, progress=False
    )
    completed = completed_returns(cut, cut_flow, phi)
    assert cut.cut.sum() > 100 and not whole.cut.any()
    assert torch.equal(completed[~cut.cut], cut.paper[~cut.cut]) and (completed[cut.cut] < cut.paper[cut.cut]).all()
    (m, se), (m_paper, _), (m_whole, se_whole) = mean_se(completed), mean_se(cut.paper), mean_se(whole.paper)
    tolerance = 4 * math.hypot(se, se_whole)
    assert abs(m - m_whole) < tolerance < abs(m_paper - m_whole)
    assert torch.equal(completed_returns(cut, cut_flow, [phi, phi]), completed)
    other = completed_returns(cut, cut_flow, [phi, 2.0])  # odd episodes completed at φ = 2
    assert torch.equal(other[0::2], completed[0::2]) and not torch.equal(other[1::2], completed[1::2])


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
