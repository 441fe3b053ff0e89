"""What several figures share: the :class:`Figure` they return, their sample sizes
(:data:`FULL`, :data:`QUICK`), the seed of their own simulations, and the cached
finite-time Lyapunov exponents of a flow (Figs. ABC and s_dist).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import torch

from pirl.physics.config import FlowConfig
from pirl.physics.lyapunov import LyapunovEstimate, tangent_exponents
from pirl.report.cache import cache_key, cached


@dataclass(frozen=True)
class Figure:
    """One figure of the report."""

    name: str  #: the paper's label (``s_dist``, ``return_val``, …)
    path: Path  #: the PNG written
    caption: str  #: what it shows and how it compares with the paper, with the numbers


@dataclass(frozen=True)
class Sizes:
    """Sample sizes of the simulated figures."""

    lyapunov_samples: int  #: tangent-dynamics paths per flow (Fig. ABC, s_dist)
    s_dist_paths: int  #: paths per flow and gain (Fig. s_dist)
    s_dist_burn_in: float  #: time before |s| is sampled
    s_dist_window: float  #: time over which |s| is sampled, once per unit time
    return_val_paths: int  #: episodes per flow (Fig. return_val)
    return_val_min_count: int  #: states a (t, |s|) bin needs to be drawn
    episodes: int  #: evaluation episodes per policy (Figs. return, short, pen_n_sep)


FULL = Sizes(50_000, 4000, 10.0, 10.0, 8192, 30, 1000)
QUICK = Sizes(2000, 256, 5.0, 5.0, 512, 5, 64)
#: Random seed of the figures' own simulations.
SEED = 0


def figure_sizes(quick: bool) -> Sizes:
    """:data:`QUICK` for a smoke run, else :data:`FULL`."""
    return QUICK if quick else FULL


def flow_lyapunov(out_dir: Path, flow: FlowConfig, samples: int) -> LyapunovEstimate:
    """The finite-time Lyapunov exponents at t = T of ``flow``, cached."""
    path = out_dir / "data" / f"lyapunov-{flow.name}-{samples}.npz"
    key = cache_key(flow=dataclasses.asdict(flow), samples=samples, seed=SEED)
    data = cached(path, key, lambda: {"exponents": tangent_exponents(flow, samples, seed=SEED).numpy()})
    return LyapunovEstimate.from_exponents(torch.from_numpy(data["exponents"]), flow.horizon)
