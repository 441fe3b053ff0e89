"""``baseline.calibrate``: the physicist's D̃ (and κ) refitted to its batches by least
squares of the closed form (pirl.modules.calibration), in single runs and populations."""

import json
import math

import pytest
import torch
from tensordict.nn import TensorDictModule

from pirl import SwimmerEnv
from pirl.agents import check_run
from pirl.curve import read_curve
from pirl.modules.calibration import fit_constants, value_targets
from pirl.modules.physicist import PhysicistValue
from pirl.physics import theory
from pirl.schema import compose_config, validate_run
from pirl.train import run as train


def _gain_policy(phi: float) -> TensorDictModule:
    """Prescribed control at the gain ``phi`` (the gain action of white BK)."""
    return TensorDictModule(
        lambda o: torch.full((*o.shape[:-1], 1), phi, dtype=o.dtype), in_keys=["observation"], out_keys=["action"]
    )


def test_noise_free_targets_give_back_the_constants_that_made_them():
    """Targets that are the closed form itself at (D̃, κ) = (0.37, 0.02): the fit from a
    physicist at (0.8, 0.001) returns both, to the search's resolution."""
    env = SwimmerEnv("bk", num_envs=16, seed=0, dtype="float64")
    data = env.rollout(60, _gain_policy(0.9), break_when_any_done=False)
    truth = PhysicistValue.from_env(env, 0.9, 0.37, kappa=0.02, nu=0.0)
    targets = truth(data.select("observation", "time").clone())["state_value"]
    start = PhysicistValue.from_env(env, 0.9, 0.8, kappa=0.001, nu=0.0)
    dtilde, kappa = fit_constants(start, data, targets, high=torch.tensor([1.7]), fit_kappa=True)
    assert dtilde.item() == pytest.approx(0.37, abs=1e-7) and kappa.item() == pytest.approx(0.02, rel=1e-6)
    # κ held: the fit of D̃ alone at the true κ is the same D̃
    dtilde, kappa = fit_constants(truth, data, targets, high=torch.tensor([1.7]))
    assert dtilde.item() == pytest.approx(0.37, abs=1e-7) and kappa.item() == pytest.approx(0.02, rel=1e-12)


@pytest.mark.parametrize(("dim", "phi", "start"), [(2, 1.0, 0.8), (3, 1.2, 2.0)])
def test_on_white_bk_the_calibrated_physicist_finds_the_true_dtilde(dim, phi, start):
    """White BK, where V_φ is exact at D̃ = D(d+2)(d−1): prescribed control at φ, batches of
    the first half of an episode (so TD(1) bootstraps with V at the batch's end), the
    physicist started at a wrong D̃ and updated on its batch to its fixed point. Over 8
    seeds the mean D̃ is within 2 SE (of the 8) of the truth, and the start is forgotten."""
    overrides = ["flow=bk", f"flow.dim={dim}", "baseline.calibrate=true", "baseline.calibrate_rate=1.0"]
    cfg = compose_config("train", [*overrides, f"baseline.phi={phi}", f"baseline.dtilde={start}"])
    flow = validate_run(cfg)
    baseline = check_run(cfg, flow).baseline
    fits = []
    for seed in range(8):
        env = SwimmerEnv(flow, num_envs=64, seed=seed, dtype="float64")
        data = env.rollout(flow.n_steps // 2, _gain_policy(phi), break_when_any_done=False)
        value = baseline.value(1.0)
        for _ in range(5):
            baseline.after_update(value, None, data)
        fits.append(value.dtilde)
    fits = torch.tensor(fits)
    truth = theory.dtilde(flow.D, dim)
    se = fits.std().item() / math.sqrt(len(fits))
    assert abs(fits.mean().item() - truth) < 2 * se, (fits.mean().item(), se, truth)
    assert se < 0.1 * truth  # an informative fit: 2 SE is within 20% of the truth


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["baseline.calibrate=true", "baseline.calibrate_rate=0"], r"baseline\.calibrate_rate must be in \(0, 1\]"),
        (["baseline.calibrate=true", "baseline.calibrate_rate=1.5"], r"baseline\.calibrate_rate must be in \(0, 1\]"),
        (["baseline.calibrate_kappa=true"], r"baseline\.calibrate_kappa is read with baseline\.calibrate=true only"),
        (["baseline.calibrate_rate=0.5"], r"baseline\.calibrate_rate is read with baseline\.calibrate=true only"),
        (["baseline.calibrate_target=td0"], r"baseline\.calibrate_target is read with baseline\.calibrate=true"),
        (["baseline=tracking", "baseline.calibrate_target=td2"], r"baseline\.calibrate_target must be one of"),
        (
            ["agent=ap_paper", "baseline.calibrate=true"],
            r"baseline\.calibrate=true refits .* use agent=a2c\|hybrid\|ppo, got agent=ap_paper",
        ),
    ],
)
def test_a_bad_calibration_config_is_named_before_any_compute(overrides, message):
    cfg = compose_config("train", overrides)
    with pytest.raises(ValueError, match=message):
        check_run(cfg, validate_run(cfg))


def test_the_tracking_preset_is_the_reports_settings_and_the_command_line_still_wins():
    cfg = compose_config("train", ["baseline=tracking", "baseline.phi=1.2"])
    assert cfg.baseline.track and cfg.baseline.calibrate and cfg.baseline.phi == 1.2
    assert (cfg.loss.lmbda, cfg.optim.lr, cfg.optim.anneal_lr) == (0.0, 0.005, True)
    assert cfg.agent.actor.observe_separation
    overrides = ["loss.lmbda=0.5", "optim.lr=0.01", "optim.anneal_lr=false", "agent.actor.observe_separation=false"]
    cfg = compose_config("train", ["baseline=tracking", *overrides])
    assert (cfg.loss.lmbda, cfg.optim.lr, cfg.optim.anneal_lr) == (0.5, 0.01, False)
    assert not cfg.agent.actor.observe_separation
    assert compose_config("train", ["agent=ppo", "baseline=tracking"]).agent.actor.observe_separation
    plain = compose_config("train", [])
    assert not plain.baseline.calibrate and not plain.agent.actor.observe_separation
    assert (plain.loss.lmbda, plain.optim.lr, plain.optim.anneal_lr) == (1.0, 0.003, False)


def test_td0_targets_are_one_step_and_td1_the_return_to_go():
    """On a hand-checkable batch: TD(0) is r + γV(s'), TD(1) the discounted sum of the
    batch's rewards plus γⁿ V at its end."""
    env = SwimmerEnv("bk", num_envs=2, seed=1, dtype="float64")
    data = env.rollout(5, _gain_policy(0.8), break_when_any_done=False)
    value = PhysicistValue.from_env(env, 0.8, 0.4, nu=1.0)
    following = value(data["next"].select("observation", "time").clone())["state_value"]
    reward, gamma = data["next", "reward"], value.gamma
    torch.testing.assert_close(value_targets(value, data, "td0"), reward + gamma * following)
    powers = gamma ** torch.arange(5, dtype=torch.float64).reshape(1, 5, 1)
    first = (powers * reward).sum(1) + gamma**5 * following[:, -1]
    torch.testing.assert_close(value_targets(value, data, "td1")[:, 0], first)


TINY = ["collector.num_envs=4", "train.episodes=8", "flow.horizon=1.0", "eval.episodes=8", "eval.num_envs=4"]
TINY += ["logger=none", "eval.reference=false", "baseline.dtilde=0.8"]


def test_the_fitted_constants_are_in_curve_csv_and_eval_json(tmp_path):
    result = train(compose_config("train", [*TINY, "baseline=tracking", "baseline.calibrate_kappa=true"]), tmp_path)
    curve = read_curve(tmp_path)
    assert curve.physicist_dtilde[0] == pytest.approx(0.8) and len(set(curve.physicist_dtilde)) == len(curve)
    assert all(math.isfinite(k) and k >= 0 for k in curve.physicist_kappa)
    assert json.loads((tmp_path / "eval.json").read_text()) == result
    assert result["final_dtilde"] != 0.8 and math.isfinite(result["final_kappa"]) and "final_phi" in result
    plain = train(compose_config("train", TINY), tmp_path / "plain")
    curve = read_curve(tmp_path / "plain")
    assert all(math.isnan(x) for x in curve.physicist_dtilde + curve.physicist_kappa)
    assert not {"final_phi", "final_dtilde", "final_kappa"} & plain.keys()
