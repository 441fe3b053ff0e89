"""``pirl.stats.summary`` (the mean ± SE and median every eval.json reports) against numpy."""

import math

import numpy as np
import pytest
import torch

from pirl.stats import summary


def _sample(n: int) -> np.ndarray:
    """A fixed, skewed sample shaped like episode returns (negative, heavy left tail)."""
    return -np.exp(np.random.default_rng(3).normal(-2.0, 0.8, size=n))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_summary_is_numpy_mean_sem_and_median(dtype):
    x = torch.tensor(_sample(1001), dtype=dtype)
    reference = x.double().numpy()  # what summary sees: the sample as float64
    got = summary(x)
    assert set(got) == {"mean", "sem", "median"}
    assert got["mean"] == pytest.approx(np.mean(reference), rel=1e-13, abs=0)
    assert got["sem"] == pytest.approx(np.std(reference, ddof=1) / math.sqrt(reference.size), rel=1e-12, abs=0)
    assert got["median"] == np.median(reference)  # odd n: the middle order statistic itself


def test_summary_of_a_hand_sample():
    got = summary(torch.tensor([-1.0, -4.0, -2.0]))
    # mean −7/3, deviations 4/3, −5/3, 1/3: variance (16 + 25 + 1)/9/2 = 7/3, SE √(7/9)
    assert got["mean"] == pytest.approx(-7 / 3, rel=1e-15)
    assert got["sem"] == pytest.approx(math.sqrt(7 / 9), rel=1e-15)
    assert got["median"] == -2.0


def test_summary_of_one_value_has_no_standard_error():
    got = summary(torch.tensor([-0.3], dtype=torch.float64))
    assert got["mean"] == -0.3 and got["median"] == -0.3 and math.isnan(got["sem"])


def test_summary_median_of_an_even_sample_is_the_mean_of_the_two_middle_values():
    assert summary(torch.tensor([3.0, 1.0, 4.0, 2.0]))["median"] == 2.5
    sample = np.random.default_rng(3).standard_normal(1000)
    assert summary(sample)["median"] == pytest.approx(np.median(sample), rel=1e-15)
