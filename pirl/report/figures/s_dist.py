r"""Fig. s_dist: the stationary law of the separation |s| under prescribed control on
colored BK and ABC, against eq. (P-sw) of white BK and eq. (s_dist) with each flow's own
finite-time Lyapunov statistics, with the tail exponents fitted by maximum likelihood.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure as MplFigure
from scipy import optimize, special

from pirl.envs.swimmer import SwimmerEnv
from pirl.evaluation import record_trajectories
from pirl.io import save_png
from pirl.modules.policies import prescribed_control
from pirl.physics import theory
from pirl.physics.config import FlowConfig
from pirl.physics.flows import flow_config, make_flow
from pirl.report.cache import cache_key, cached
from pirl.report.figures.common import SEED, Figure, Sizes, figure_sizes, flow_lyapunov

#: The gains of Fig. s_dist and the paper's colours for them.
S_DIST_GAINS = {0.6: "tab:blue", 1.1: "tab:red", 1.6: "tab:green"}
#: Initial |s| of Fig. s_dist: the diffusive scale of BK, so the burn-in is short.
S_DIST_S0 = 0.1


def fit_separation_law(s: np.ndarray, d: int) -> tuple[float, float]:
    r"""Maximum-likelihood fit of the law :math:`P(|s|) ∝ s^{d−1}(1 + s^2/a^2)^{−q}` of
    eq. (P-sw) with free scale a and exponent q to samples ``s`` [paths, per path];
    returns its tail exponent α = 2q − d + 1 (:math:`P ∝ |s|^{−α}` for s ≫ a) and the
    standard error, from a sandwich over paths (samples of one path are correlated).

    :math:`s^2/a^2` is beta-prime(d/2, b) distributed with b = q − d/2, so α = 2b + 1.
    """
    x = np.asarray(s, dtype=np.float64).reshape(len(s), -1) ** 2
    a0 = d / 2

    def terms(theta):
        b, scale = np.exp(theta)
        y = x / scale
        ratio = y / (1 + y)
        log_like = (a0 - 1) * np.log(y) - (a0 + b) * np.log1p(y) - special.betaln(a0, b) - np.log(scale)
        d_b = -np.log1p(y) - special.digamma(b) + special.digamma(a0 + b)
        d_log_scale = (a0 + b) * ratio - a0
        return b, y, ratio, log_like, d_b, d_log_scale

    def loss(theta):
        b, _, _, log_like, d_b, d_log_scale = terms(theta)
        return -log_like.sum(), -np.array([b * d_b.sum(), d_log_scale.sum()])

    fit = optimize.minimize(loss, np.log([2.0, np.median(x)]), jac=True, method="L-BFGS-B")
    if not fit.success:
        raise RuntimeError(f"the fit of the separation law did not converge: {fit.message}")
    b, y, ratio, _, d_b, d_log_scale = terms(fit.x)
    off = ratio.sum()
    hessian = np.array(
        [
            [x.size * (special.polygamma(1, a0 + b) - special.polygamma(1, b)), off],
            [off, -((a0 + b) * ratio / (1 + y)).sum()],
        ]
    )
    scores = np.stack([d_b.sum(1), d_log_scale.sum(1)], 1)
    inverse = np.linalg.inv(hessian)
    covariance = inverse @ (scores.T @ scores) @ inverse
    return 2 * b + 1, 2 * math.sqrt(covariance[0, 0])


def _s_dist_flow(name: str, sizes: Sizes) -> FlowConfig:
    """The flow ``name`` started at |s| = :data:`S_DIST_S0`, run for the burn-in and the sampling window."""
    return flow_config(name, s0=S_DIST_S0, horizon=sizes.s_dist_burn_in + sizes.s_dist_window)


def _simulate_s_dist(sizes: Sizes) -> dict[str, np.ndarray]:
    """|s| of prescribed control after the burn-in, once per unit time, [paths, samples]."""
    out = {}
    for i, name in enumerate(("bk_colored", "abc")):
        flow = _s_dist_flow(name, sizes)
        start, every = round(sizes.s_dist_burn_in / flow.delta), round(1.0 / flow.delta)
        for j, phi in enumerate(S_DIST_GAINS):
            env = SwimmerEnv(flow, num_envs=sizes.s_dist_paths, seed=SEED + 10 * i + j)
            paths = record_trajectories(env, prescribed_control(flow, phi), sizes.s_dist_paths)
            out[f"{name}-{phi}"] = paths.distance[:, start + every :: every].numpy()
    return out


def make_s_dist(out_dir: Path, *, quick: bool) -> Figure:
    """Fig. s_dist: the stationary law of |s| under prescribed control at φ = 0.6, 1.1,
    1.6 on colored BK and ABC, log–log, against eq. (P-sw) and eq. (s_dist)."""
    sizes = figure_sizes(quick)
    flows = {name: _s_dist_flow(name, sizes) for name in ("bk_colored", "abc")}
    lyapunov = {name: flow_lyapunov(out_dir, flow_config(name), sizes.lyapunov_samples) for name in flows}
    key = cache_key(
        sizes=dataclasses.asdict(sizes), flows={k: dataclasses.asdict(v) for k, v in flows.items()}, seed=SEED
    )
    data = cached(out_dir / "data" / "s_dist.npz", key, lambda: _simulate_s_dist(sizes))

    fig = MplFigure(figsize=(10, 4.2), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    fits, lowest = {}, np.inf
    for ax, (name, flow) in zip(axes, flows.items(), strict=True):
        kappa = make_flow(flow).separation_diffusivity
        est = lyapunov[name]
        for phi, colour in S_DIST_GAINS.items():
            s = data[f"{name}-{phi}"]
            edges = np.geomspace(s.min(), s.max(), 40)
            density, _ = np.histogram(s, bins=edges, density=True)
            centers = np.sqrt(edges[1:] * edges[:-1])
            seen = density > 0
            lowest = min(lowest, density[seen].min())
            ax.plot(centers[seen], density[seen], "o", ms=3, color=colour, label=f"simulation, φ = {phi:g}")
            grid = torch.from_numpy(np.geomspace(edges[0], edges[-1], 200))
            lyapunov_law = est.separation_pdf(grid, phi, kappa).numpy()
            if name == "bk_colored":
                bk_law = theory.radial_pdf(grid, phi, flow.D, kappa, flow.dim).numpy()
                ax.plot(grid, bk_law, "-", color=colour, lw=1)
                ax.plot(grid, lyapunov_law, "--", color=colour, lw=1)
                bk_alpha = theory.stationary_tail_exponent(phi, flow.D, flow.dim) - (flow.dim - 1)
            else:
                ax.plot(grid, lyapunov_law, "-", color=colour, lw=1)
                bk_alpha = None
            fits[name, phi] = (*fit_separation_law(s, flow.dim), est.separation_tail_exponent(phi), bk_alpha)
        ax.set(xscale="log", yscale="log", xlabel="|s|", title="colored BK (τ = 1)" if name == "bk_colored" else "ABC")
    axes[0].set_ylim(bottom=lowest / 3)
    axes[0].set_ylabel("probability density of |s|")
    axes[0].plot([], [], "k-", lw=1, label="eq. (P-sw), D = 0.1")
    axes[0].plot([], [], "k--", lw=1, label="eq. (s_dist), λ̄₁, S''₁ of the flow")
    axes[1].plot([], [], "k-", lw=1, label="eq. (s_dist), λ̄₁, S''₁ of the flow")
    for ax in axes:
        ax.legend(fontsize=7, loc="lower left")
    png = save_png(fig, out_dir / "s_dist.png")

    def exponents(name: str) -> str:
        parts = []
        for phi in S_DIST_GAINS:
            alpha, se, cramer, bk = fits[name, phi]
            bk_text = f", eq. (P-sw) {bk:.1f}" if bk is not None else ""
            parts.append(f"φ = {phi:g}: {alpha:.1f} ± {se:.1f} (eq. (s_dist) {cramer:.1f}{bk_text})")
        return "; ".join(parts)

    bk, abc = lyapunov["bk_colored"], lyapunov["abc"]
    paths, samples = data["abc-0.6"].shape
    caption = (
        f"Stationary law of the separation |s| under prescribed control a = φ s at φ = 0.6 (blue), 1.1 (red) and "
        f"1.6 (green), log–log, on the colored BK flow (left: the paper's BK, which is what the authors' code "
        f"simulates, an Ornstein–Uhlenbeck gradient with τ = {flows['bk_colored'].tau:g}) and on ABC (right). "
        f"Markers: {paths:,} paths per gain started at |s| = {S_DIST_S0:g}, |s| sampled once per unit time over "
        f"t ∈ [{sizes.s_dist_burn_in:g}, {sizes.s_dist_burn_in + sizes.s_dist_window:g}] ({paths * samples:,} "
        f"samples). Lines: on BK, eq. (P-sw) of white BK with D = {flows['bk_colored'].D:g} (solid, the paper's "
        f"lines) and eq. (s_dist) with the colored flow's own finite-time Lyapunov statistics (dashed, "
        f"λ̄₁ = {bk.lambda1:.4f}, S''₁ = {bk.curvature:.2f}); on ABC, eq. (s_dist) with λ̄₁ = {abc.lambda1:.4f} and "
        f"S''₁ = {abc.curvature:.2f} from the Lyapunov estimator (Fig. ABC) and the separation's diffusivity 2κ; "
        f"each eq. (s_dist) line is joined to the diffusive core s_d² = κS''₁ as in eq. (P-sw) and normalised. "
        f"Tail exponents α of P(|s|) ∝ |s|^(−α), fitted by maximum likelihood of the (P-sw) form with free scale "
        f"and exponent (± standard error), against theory — colored BK: {exponents('bk_colored')}; ABC: "
        f"{exponents('abc')}. Beyond α ≈ 20 the sample does not resolve a power-law tail (the density falls by "
        f"decades within a factor 2 in |s|): there the fit measures the shape of the core. The paper reports good "
        f"qualitative agreement for both flows, slightly better on BK."
    )
    return Figure("s_dist", png, caption)
