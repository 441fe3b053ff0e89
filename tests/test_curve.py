"""The curve.csv contract: what training writes, what it reads back as, and its plot."""

import math

import pytest

from pirl.curve import CURVE_FILE, LearningCurve, plot_learning_curve, read_curve
from pirl.schema import compose_config
from pirl.train import run as train

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_a_curve_reads_back_as_written_with_empty_cells_for_nan(tmp_path):
    curve = LearningCurve()
    curve.append(iteration=1, env_steps=640, episodes=0, mean_gain=0.5)
    curve.append(
        iteration=2,
        env_steps=1280,
        episodes=3,
        mean_return=-0.25,
        mean_gain=0.625,
        physicist_phi=0.3,
        physicist_dtilde=0.45,
        physicist_kappa=0.125,
    )
    curve.write(tmp_path)
    text = (tmp_path / CURVE_FILE).read_text()
    assert text.splitlines() == [
        "iteration,env_steps,episodes,mean_return,mean_gain,physicist_phi,physicist_dtilde,physicist_kappa",
        "1,640,0,,0.5,,,",
        "2,1280,3,-0.25,0.625,0.3,0.45,0.125",
    ]
    again = read_curve(tmp_path)
    assert again.to_csv() == text and again.returns() == ([3], [-0.25]) and math.isnan(again.mean_return[0])
    with pytest.raises(ValueError, match=r"has no curve\.csv: it is not the directory of a finished training run"):
        read_curve(tmp_path / "elsewhere")


def test_training_writes_its_curve_and_the_reference_it_is_drawn_against(tmp_path):
    # three batches of 20 steps of 64 envs, on episodes of 20 steps: whole ones end in the later two
    overrides = ["flow.horizon=1.0", "collector.rollout_steps=20", "train.episodes=192", "eval.episodes=20"]
    overrides += ["logger=none", "baseline.dtilde=null"]
    result = train(compose_config("train", overrides), tmp_path, progress=False)
    curve = read_curve(tmp_path)
    assert curve.iteration == list(range(1, len(curve) + 1)) and curve.env_steps[-1] == len(curve) * 1280 == 3840
    assert curve.episodes == sorted(curve.episodes) and curve.episodes[-1] > 0
    assert all(0 < g < 5 for g in curve.mean_gain)
    # the gain the float32 physicist holds: the run's φ to float32 rounding
    assert len(set(curve.physicist_phi)) == 1 and curve.physicist_phi[0] == pytest.approx(result["phi"], rel=6e-8)
    reference = result["reference"]
    assert reference["phi"] == result["phi"] and reference["return_paper"]["mean"] < 0
    assert (tmp_path / "learning_curve.png").read_bytes()[:8] == PNG_SIGNATURE


def test_the_plot_has_a_gain_panel_for_gain_actors_only(tmp_path):
    curve = LearningCurve()
    for i in range(1, 4):
        curve.append(iteration=i, env_steps=10 * i, episodes=i, mean_return=-0.2, mean_gain=1.0)
    reference = {"phi": 0.9, "return_paper": {"mean": -0.22}}
    plot_learning_curve(curve, tmp_path / "gain.png", "gain", reference)
    vector = LearningCurve()
    for i in range(1, 4):
        vector.append(iteration=i, env_steps=10 * i, episodes=i, mean_return=-0.2)
    plot_learning_curve(vector, tmp_path / "vector.png", "vector")
    from matplotlib.image import imread

    assert imread(tmp_path / "gain.png").shape[0] > imread(tmp_path / "vector.png").shape[0]  # two panels
