"""pirl.report.figures: every figure in quick mode from tiny jobs, its cache, and the
library pieces the figures rely on (recorded trajectories, the separation law and its fit)."""

import json
import math

import matplotlib.image
import numpy as np
import pytest
import torch
from fixture_runs import write_curve, write_eval
from scipy import stats

from pirl import SwimmerEnv
from pirl.evaluation import episode_returns, record_trajectories
from pirl.modules.policies import prescribed_control
from pirl.physics import theory
from pirl.physics.lyapunov import LyapunovEstimate
from pirl.report import runs as report_runs
from pirl.report.figures import abc, common, hybrid_grid, pen_n_sep, return_val, returns, s_dist, sep, short, tail
from pirl.schema import compose_config
from pirl.train import run as train

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: A tiny actor-physicist on ABC; the short horizon (40 steps) also checks that the
#: figures evaluate with the job's own flow overrides.
TINY_AP = [
    "flow=abc",
    "flow.horizon=2.0",
    "agent=a2c",
    "baseline=physicist",
    "baseline.phi=1.1",
    "baseline.dtilde=null",
    "train.episodes=4",
    "collector.num_envs=4",
    "eval.episodes=8",
    "logger=none",
]
#: Where each figure's inputs are computed or read: none may run when its cache is there.
COMPUTATIONS = [
    (common, "tangent_exponents"),
    (s_dist, "record_trajectories"),
    (return_val, "record_trajectories"),
    (report_runs, "evaluation_trajectories"),
    (report_runs, "check_run"),
    (sep, "read_curve"),
]


#: The actor-physicist with a wider state (Figs. tail and pen_n_sep).
WIDE = ["flow.observe=[separation,relative_velocity]", "agent.actor.observe_separation=true"]


@pytest.fixture(scope="module")
def ap_job(tmp_path_factory):
    job = tmp_path_factory.mktemp("ap_job")
    train(compose_config("train", TINY_AP), job, progress=False)
    return job


@pytest.fixture(scope="module")
def wide_job(tmp_path_factory):
    job = tmp_path_factory.mktemp("wide_job")
    train(compose_config("train", [*TINY_AP, *WIDE]), job, progress=False)
    return job


def _fake_job(path, mean, curve):
    """A finished job as Fig. sep reads it: eval.json and curve.csv (a whole episode per iteration)."""
    write_eval(path, mean)
    write_curve(path, list(range(1, len(curve) + 1)), curve)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory, ap_job):
    root = tmp_path_factory.mktemp("sep_jobs")
    return {
        "abc": {
            "actor-physicist": [ap_job, _fake_job(root / "ap1", -0.33, [-0.5, -0.4, -0.36, -0.34])],
            "A2C": [_fake_job(root / f"a2c{i}", -2.0 - i, [-3.0, -2.5, -2.2, -2.0 - i]) for i in range(2)],
            "PPO": [_fake_job(root / "ppo0", -1.5, [-2.0, -1.8, -1.6, -1.5, -1.5, -1.5])],
        }
    }


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    """One report directory for all figures, so that they share their caches as in a report."""
    return tmp_path_factory.mktemp("report")


def _calls(ap_job, wide_job, runs):
    return {
        "ABC": lambda out: abc.make_abc(out, quick=True),
        "s_dist": lambda out: s_dist.make_s_dist(out, quick=True),
        "return_val": lambda out: return_val.make_return_val(out, quick=True),
        "sep": lambda out: sep.make_sep(out, quick=True, runs=runs),
        "return": lambda out: returns.make_return(out, quick=True, job=ap_job),
        "short": lambda out: short.make_short(out, quick=True, jobs={1.1: ap_job, 1.6: ap_job}),
        "pen_n_sep": lambda out: pen_n_sep.make_pen_n_sep(
            out, quick=True, job=ap_job, phi=1.1, wide={"AP (s, u)": wide_job}
        ),
        "hybrid_grid": lambda out: hybrid_grid.make_hybrid_grid(
            out, jobs=[ap_job], phi=1.1, references={"actor-physicist": [-0.3], "PC": [-0.32]}, episodes=16
        ),
        "tail": lambda out: tail.make_tail(
            out, quick=True, jobs={"actor-physicist": [ap_job], "AP (s, u)": [wide_job]}, phi=1.1
        ),
    }


def _recomputing(*args, **kwargs):
    raise AssertionError("a cached figure recomputed its data")


@pytest.mark.parametrize(
    "name", ["ABC", "s_dist", "return_val", "sep", "return", "short", "pen_n_sep", "tail", "hybrid_grid"]
)
def test_figure_in_quick_mode_and_from_its_cache(name, out_dir, ap_job, wide_job, runs, monkeypatch):
    make = _calls(ap_job, wide_job, runs)[name]
    figure = make(out_dir)
    stamps = {path: path.stat().st_mtime_ns for path in out_dir.joinpath("data").rglob("*.npz")}
    assert figure.name == name and figure.path == out_dir / f"{name}.png"
    assert figure.path.read_bytes()[:8] == PNG_SIGNATURE
    image = matplotlib.image.imread(figure.path)
    assert image.ndim == 3 and min(image.shape[:2]) > 200 and image.std() > 0
    assert len(figure.caption) > 200 and "\n" not in figure.caption and any(c.isdigit() for c in figure.caption)
    assert stamps
    for module, target in COMPUTATIONS:
        monkeypatch.setattr(module, target, _recomputing)
    monkeypatch.setattr(torch, "load", _recomputing)
    again = make(out_dir)
    assert again.caption == figure.caption
    assert {path: path.stat().st_mtime_ns for path in out_dir.joinpath("data").rglob("*.npz")} == stamps


def test_job_figures_evaluate_with_the_jobs_flow(out_dir, ap_job):
    """The AP/PC/hybrid rollouts run the job's 2-unit horizon (40 steps), not the default T."""
    returns.make_return(out_dir, quick=True, job=ap_job)
    rollouts = sorted(out_dir.joinpath("data", "rollouts").glob("abc-*.npz"))
    assert {p.name.split("-")[1] for p in rollouts} >= {"a2c", "pc", "hybrid"}
    for path in rollouts:
        with np.load(path) as stored:
            assert stored["reward"].shape == (common.QUICK.episodes, 40)
            assert stored["distance"].shape == (common.QUICK.episodes, 41)
            assert json.loads(str(stored["key"]))["cfg"]["flow"]["horizon"] == 2.0


def test_tail_statistics_by_hand():
    """PC's costs 1…100: its 90% quantile is 90.1 (linear interpolation); an agent with 5 of
    its 50 costs above it has 10% ± √(0.1·0.9/50) atypical episodes."""
    costs = {tail.PC: np.arange(1.0, 101.0), "AP": np.r_[np.ones(45), np.full(5, 200.0)]}
    threshold, stats = tail.tail_statistics(costs)
    assert threshold == pytest.approx(90.1)
    assert stats["AP"]["atypical"] == pytest.approx((0.1, math.sqrt(0.1 * 0.9 / 50)))
    assert stats[tail.PC]["atypical"][0] == pytest.approx(0.1)
    assert stats["AP"]["tail"][0] == pytest.approx(200.0) and stats["AP"]["mean"][0] == pytest.approx(20.9)


def test_sep_caption_has_each_methods_mean(out_dir, runs):
    caption = sep.make_sep(out_dir, quick=True, runs=runs).caption
    assert "A2C -2.5000 ± 0.5000 (2 seeds)" in caption and "PPO -1.5000 ± 0.0100 (1 seed)" in caption


def test_sep_reads_the_curves_of_curve_csv_and_recomputes_when_it_changes(tmp_path):
    """The learning curve is the mean return of the rows of curve.csv where whole episodes
    ended, binned on the episodes (4 episodes: bins [0, 1), …, [3, 4], the last closed);
    a changed curve.csv or eval.json is read again; no checkpoint.pt is needed."""
    jobs = [tmp_path / "jobs" / "a", tmp_path / "jobs" / "b"]
    for job, mean in zip(jobs, (-0.4, -0.6), strict=True):
        write_eval(job, mean)
    write_curve(jobs[0], [0, 1, 1, 2, 4], [math.nan, -0.5, math.nan, -0.4, -0.3])
    write_curve(jobs[1], [1, 2, 3, 4], [-0.9, -0.8, -0.7, -0.6])
    runs = {"abc": {"AP": jobs}}

    def stored_curve():
        with np.load(tmp_path / "out" / "data" / "sep.npz") as data:
            return data["abc|AP|curve"]

    caption = sep.make_sep(tmp_path / "out", quick=True, runs=runs).caption
    nan = np.nan
    np.testing.assert_allclose(stored_curve(), [[nan, -0.5, -0.4, -0.3], [nan, -0.9, -0.8, -0.65]])
    assert "AP -0.5000 ± 0.1000 (2 seeds)" in caption

    write_curve(jobs[1], [1, 2, 3, 4], [-0.8, -0.7, -0.6, -0.5])
    sep.make_sep(tmp_path / "out", quick=True, runs=runs)
    np.testing.assert_allclose(stored_curve()[1], [nan, -0.8, -0.7, -0.55])
    write_eval(jobs[1], -0.8)
    assert "AP -0.6000 ± 0.2000 (2 seeds)" in sep.make_sep(tmp_path / "out", quick=True, runs=runs).caption


# ---------------------------------------------------------------- library pieces
def test_recorded_trajectories_are_the_evaluated_episodes():
    """Same draws as episode_returns (cuts included); the return-to-go is the
    discounted sum of the recorded rewards G_k = r_k + γ G_{k+1} (G_K = 0), computed here
    by a plain loop, and the returns are those of episode_returns on the same seed."""
    env_kwargs = dict(num_envs=16, seed=4, max_separation=0.7)
    config = SwimmerEnv("bk", **env_kwargs).config
    policy = prescribed_control(config, 0.3)
    returns = episode_returns(SwimmerEnv("bk", **env_kwargs), policy, 40, progress=False)
    paths = record_trajectories(SwimmerEnv("bk", **env_kwargs), policy, 40)
    assert paths.separation.shape == (40, 201, 2) and paths.reward.shape == (40, 200)
    assert returns.cut.any() and torch.equal(paths.cut, returns.cut)
    rewards, gamma = paths.reward.numpy(), paths.gamma
    assert gamma == pytest.approx(math.exp(-config.nu * config.delta), rel=1e-12)
    expected = np.zeros_like(rewards)
    later = np.zeros(len(rewards))
    for k in reversed(range(rewards.shape[1])):
        later = rewards[:, k] + gamma * later
        expected[:, k] = later
    np.testing.assert_allclose(paths.return_to_go().numpy(), expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(returns.paper.numpy(), rewards.sum(1), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(returns.discounted.numpy(), expected[:, 0], rtol=1e-12, atol=1e-15)
    assert torch.equal(paths.accumulated(discounted=False)[:, -1], returns.paper)
    assert torch.equal(paths.accumulated()[:, -1], returns.discounted)
    assert (~paths.alive[returns.cut].all(-1)).any() and paths.alive[~returns.cut].all()
    assert (paths.reward[~paths.alive] == 0).all()
    torch.testing.assert_close(paths.distance[:, 0], torch.full((40,), paths.distance[0, 0].item()))


@pytest.mark.parametrize("d", [2, 3])
def test_separation_law_is_eq_psw_with_the_bk_lyapunov_statistics(d):
    lam, curvature = theory.lyapunov_bk(0.1, d)
    estimate = LyapunovEstimate(10.0, d, torch.zeros(4, d), lam, 0.0, curvature, 0.0)
    s = torch.logspace(-3, 0, 13, dtype=torch.float64)
    for phi in (0.6, 1.1):
        expected = theory.radial_pdf(s, phi, 0.1, 1e-3, d)
        torch.testing.assert_close(estimate.separation_pdf(s, phi, 1e-3), expected, rtol=1e-12, atol=0)
        alpha = theory.stationary_tail_exponent(phi, 0.1, d) - (d - 1)
        assert estimate.separation_tail_exponent(phi) == pytest.approx(alpha)
        assert estimate.separation_tail_exponent(phi) == pytest.approx(1 + 2 * (phi - lam) * curvature)


@pytest.mark.parametrize(("d", "b"), [(2, 5.0), (3, 3.0)])
def test_fit_of_the_separation_law_recovers_its_tail_exponent(d, b):
    """On exact samples (|s|²/a² beta-prime), α = 2b + 1 within 4 standard errors;
    repeating each path's sample adds no information, and the clustered error says so."""
    rng = np.random.default_rng(1)
    s = np.sqrt(stats.betaprime.rvs(d / 2, b, scale=0.01, size=(4000, 1), random_state=rng))
    alpha, se = s_dist.fit_separation_law(s, d)
    assert abs(alpha - (2 * b + 1)) < 4 * se and 0 < se < 0.1 * alpha
    _, clustered = s_dist.fit_separation_law(np.repeat(s, 4, axis=1), d)
    assert clustered == pytest.approx(se, rel=1e-4)


def test_sep_draws_a_calibrated_physicists_dtilde_and_phi_against_training_episodes(tmp_path):
    """The calibrated physicist's constants, binned on the episodes as the returns are; their
    last iteration's mean over the two seeds ± their SE in the caption."""
    jobs = [tmp_path / "jobs" / "a", tmp_path / "jobs" / "b"]
    for job, mean, (dtilde, phi) in zip(jobs, (-0.4, -0.6), ((0.5, 1.0), (0.7, 1.2)), strict=True):
        write_eval(job, mean)
        write_curve(
            job,
            [1, 2, 3, 4],
            [-0.9, -0.8, -0.7, -0.6],
            physicist_dtilde=[1.0, 0.8, 0.6, dtilde],
            physicist_phi=[1.1, 1.1, 1.05, phi],
        )
    write_eval(tmp_path / "jobs" / "c", -0.5)
    write_curve(tmp_path / "jobs" / "c", [1, 2, 3, 4], [-0.9, -0.8, -0.7, -0.6])
    runs = {"abc": {"calibrated": jobs, "fixed": [tmp_path / "jobs" / "c"]}}
    figure = sep.make_sep(tmp_path / "out", quick=True, runs=runs)
    assert "abc, calibrated: D̃ = 0.600 ± 0.100, φ = 1.100 ± 0.100" in figure.caption
    assert "fixed:" not in figure.caption.split("Third row")[1]
    with np.load(tmp_path / "out" / "data" / "sep.npz") as data:
        # the last bin holds episodes 3 and 4
        np.testing.assert_allclose(data["abc|calibrated|physicist_dtilde"][:, -1], [0.55, 0.65])
        assert "abc|fixed|physicist_dtilde" not in data
