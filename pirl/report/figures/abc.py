r"""Fig. ABC: the law of the finite-time leading Lyapunov exponent λ₁(T) in the ABC flow,
with the Cramér function fitted near its minimum (also drawn by ``docs/abc_lyapunov.py``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure as MplFigure

from pirl.io import save_png
from pirl.physics.config import FlowConfig
from pirl.physics.flows import flow_config
from pirl.physics.lyapunov import LyapunovEstimate
from pirl.report.figures.common import Figure, figure_sizes, flow_lyapunov
from pirl.stats import mean_se


def plot_lyapunov(estimate: LyapunovEstimate, flow: FlowConfig) -> MplFigure:
    """The law of λ₁(t) with the fitted Cramér density, and the empirical Cramér
    function :math:`−\\ln P(λ_1)/t` against the quadratic fit."""
    lam = estimate.exponents[:, 0]
    fig = MplFigure(figsize=(9, 3.6), layout="constrained")
    ax, ax_s = fig.subplots(1, 2)
    hist, edges = np.histogram(lam.numpy(), bins=120, density=True)
    centers, density = torch.tensor((edges[1:] + edges[:-1]) / 2), torch.tensor(hist)
    ax.stairs(hist, edges, fill=True, color="0.75", label=r"$\lambda_1(T)$, tangent dynamics")
    # the fit fixes the shape near the minimum; its height is matched within one sd of λ̄₁
    near = (centers - estimate.lambda1).abs() < 1 / math.sqrt(estimate.time * estimate.curvature)
    scale = (density[near].sum() / estimate.fitted_density(centers[near]).sum()).item()
    grid = torch.linspace(float(edges[0]), float(edges[-1]), 400, dtype=torch.float64)
    ax.plot(
        grid, scale * estimate.fitted_density(grid), "r", label=r"$\propto e^{-T S''_1(\lambda-\bar\lambda_1)^2/2}$"
    )
    ax.axvline(estimate.lambda1, color="r", lw=0.8, ls="--", label=r"$\bar\lambda_1$")
    title = f"{flow.name}, T = {estimate.time:g}"
    if flow.name == "abc":
        title = f"ABC ({flow.A:g}, {flow.B:g}, {flow.C:g}), T = {estimate.time:g}"
    ax.set(xlabel=r"$\lambda_1(T)$ (1/time)", ylabel="probability density", title=title)
    ax.legend(fontsize=8)
    seen = density > 0
    peak = scale * estimate.fitted_density(torch.tensor([estimate.lambda1], dtype=torch.float64))
    cramer = -torch.log(density[seen] / peak) / estimate.time
    ax_s.plot(centers[seen], cramer, ".", color="0.4", ms=3, label=r"$-\ln [P(\lambda_1)/P(\bar\lambda_1)]/T$")
    ax_s.plot(
        grid,
        estimate.curvature * (grid - estimate.lambda1) ** 2 / 2,
        "r",
        label=rf"$S''_1(\lambda-\bar\lambda_1)^2/2$, $S''_1 = {estimate.curvature:.1f}$",
    )
    ax_s.set(
        xlabel=r"$\lambda_1$ (1/time)", ylabel=r"$S_1(\lambda_1) - S_1(\bar\lambda_1)$ (1/time)", ylim=(-0.05, 0.6)
    )
    ax_s.legend(fontsize=8)
    return fig


def lyapunov_caption(estimate: LyapunovEstimate, flow: FlowConfig) -> str:
    """The numbers of :func:`plot_lyapunov`'s figure, in words."""
    lam = estimate.exponents[:, 0].double()
    n = lam.numel()
    spectrum = ", ".join(f"{v:+.4f}" for v in estimate.exponents.mean(0).tolist())
    mean, se = mean_se(lam)
    return (
        f"Finite-time leading Lyapunov exponent λ₁(T) = ln|W(T) ê|/T at T = {estimate.time:g} in the "
        f"{flow.name} flow (A, B, C = {flow.A:g}, {flow.B:g}, {flow.C:g}) from {n:,} paths of the tangent "
        f"dynamics dW/dt = ∇v W, with the Cramér function fitted near its minimum, "
        f"S₁ ≈ S''₁(λ − λ̄₁)²/2: λ̄₁ = {estimate.lambda1:.4f} ± {estimate.lambda1_se:.4f}, "
        f"S''₁ = {estimate.curvature:.2f} ± {estimate.curvature_se:.2f}. The law is skewed to the right "
        f"(sample mean {mean:.4f} ± {se:.4f}, standard deviation {lam.std():.4f}, "
        f"1/(T var) = {1 / (estimate.time * lam.var()):.2f}); the mean spectrum is ({spectrum}). "
        f"The paper shows this histogram without numbers and sets D̃ = 2λ̄₁(1 + 2/d), which gives "
        f"D̃ = {estimate.dtilde:.3f} ± {estimate.dtilde_se:.3f}; the authors' code used D̃ = 1.0 (D = 0.1)."
    )


def make_abc(out_dir: Path, *, quick: bool) -> Figure:
    """Fig. ABC: histogram of the finite-time λ₁ at t = T in ABC with the fitted Cramér curve."""
    flow = flow_config("abc")
    estimate = flow_lyapunov(out_dir, flow, figure_sizes(quick).lyapunov_samples)
    png = save_png(plot_lyapunov(estimate, flow), out_dir / "ABC.png")
    return Figure("ABC", png, lyapunov_caption(estimate, flow))
