"""The sample statistics pirl reports, each computed in one place."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch


def _as_float64(values: Sequence[float] | np.ndarray | torch.Tensor) -> torch.Tensor:
    x = torch.as_tensor(np.asarray(values, dtype=np.float64) if not torch.is_tensor(values) else values)
    return x.detach().to(torch.float64).flatten().cpu()


def mean_se(values: Sequence[float] | np.ndarray | torch.Tensor) -> tuple[float, float]:
    """The mean of a sample and its standard error ``std(ddof=1)/√n`` (NaN for one value)."""
    x = _as_float64(values)
    if x.numel() == 0:
        raise ValueError("mean_se needs at least one value, got none")
    sem = x.std(unbiased=True).item() / math.sqrt(x.numel()) if x.numel() > 1 else float("nan")
    return x.mean().item(), sem


def mean_se_along(values: np.ndarray, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`mean_se` of each slice of ``values`` along ``axis`` (e.g. each time of many episodes)."""
    x = np.asarray(values, dtype=np.float64)
    if x.shape[axis] < 2:
        raise ValueError(f"mean_se_along needs at least two values along axis {axis}, got shape {x.shape}")
    return x.mean(axis), x.std(axis, ddof=1) / math.sqrt(x.shape[axis])


def summary(values: Sequence[float] | np.ndarray | torch.Tensor) -> dict[str, float]:
    """``mean``, ``sem`` (:func:`mean_se`) and ``median`` of a sample, as ``eval.json`` holds them
    (the median of an even sample is the mean of its two middle values, as numpy's;
    ``torch.median`` would give the lower one)."""
    mean, sem = mean_se(values)
    return {"mean": mean, "sem": sem, "median": _as_float64(values).quantile(0.5).item()}


def share_se(flags: Sequence[bool] | np.ndarray) -> tuple[float, float]:
    """The share p of true values in a sample of n and its binomial standard error √(p(1 − p)/n)."""
    x = np.asarray(flags, dtype=bool).ravel()
    if x.size == 0:
        raise ValueError("share_se needs at least one value, got none")
    p = float(x.mean())
    return p, math.sqrt(p * (1 - p) / x.size)


def quantile_se(
    values: Sequence[float] | np.ndarray, q: float, resamples: int = 400, seed: int = 0
) -> tuple[float, float]:
    """The ``q`` quantile of a sample and its bootstrap standard error (the standard deviation of
    the quantile over ``resamples`` resamples with replacement, drawn from ``seed``): a tail
    quantile has no simple closed-form error."""
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size < 2:
        raise ValueError(f"quantile_se needs at least two values, got {x.size}")
    rng = np.random.default_rng(seed)
    boot = np.quantile(x[rng.integers(0, x.size, size=(resamples, x.size))], q, axis=1)
    return float(np.quantile(x, q)), float(boot.std(ddof=1))
