r"""The paper's figures, for ``python -m pirl.report``.

Each ``make_<name>(out_dir, *, quick, ...)`` writes ``out_dir/<name>.png`` and returns
a :class:`Figure` whose caption says what the figure shows and how it compares with
the paper, with the measured numbers. What a figure simulates is cached under
``out_dir/data/`` (``<name>.npz``, or shared files: ``lyapunov-*.npz`` for the
finite-time Lyapunov exponents, ``rollouts/*.npz`` for the recorded episodes of a
policy) with the key of the inputs it came from, so a second call with the same
inputs recomputes nothing; the PNG is redrawn from the data. ``quick=True`` shrinks
every sample (:data:`QUICK`) so that each figure takes seconds.

Returns are the paper's Table II metric, the undiscounted sum of the step rewards
:math:`G = \sum_k r_k` (each step's cost discounted within the step), unless a
caption says otherwise.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from matplotlib.colors import LogNorm, Normalize, TwoSlopeNorm
from matplotlib.figure import Figure as MplFigure
from omegaconf import DictConfig, OmegaConf
from scipy import optimize, special
from tensordict import TensorDict

from pirl.agents import check_run, make_agent
from pirl.agents.baselines import flow_optimal_gain
from pirl.agents.evaluation import evaluation_trajectories
from pirl.envs.swimmer import SwimmerEnv
from pirl.evaluation import record_trajectories
from pirl.io import atomic_write_bytes, save_png
from pirl.modules.physicist import PhysicistValue
from pirl.modules.policies import prescribed_control
from pirl.physics import theory
from pirl.physics.config import FlowConfig
from pirl.physics.flows import flow_config
from pirl.physics.lyapunov import LyapunovEstimate, tangent_exponents
from pirl.schema import compose_config, flow_from

logger = logging.getLogger(__name__)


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

#: The gains of Fig. s_dist and the paper's colours for them.
S_DIST_GAINS = {0.6: "tab:blue", 1.1: "tab:red", 1.6: "tab:green"}
#: Initial |s| of Fig. s_dist: the diffusive scale of BK, so the burn-in is short.
S_DIST_S0 = 0.1
#: Flow and gain of each column of Fig. return_val, and its bins: steps per time bin, |s| bins.
RETURN_VAL_CASES = (("bk_colored", 0.574), ("abc", 1.1))
RETURN_VAL_STEPS_PER_BIN = 10
RETURN_VAL_S_BINS = 24
#: Colours of the methods of Fig. sep, in the order given (the paper: AP red, A2C blue, PPO green).
METHOD_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown")
#: The atypical episode of Fig. pen_n_sep: this quantile of the AP's returns.
ATYPICAL_QUANTILE = 0.01
#: Random seed of the figures' own simulations.
SEED = 0


# ---------------------------------------------------------------- files and cache
def _key(**parts) -> str:
    return json.dumps(parts, sort_keys=True, default=str)


def _stamp(path: Path) -> list:
    """Identify a file's version: its path, size and modification time."""
    stat = path.stat()
    return [str(path.resolve()), stat.st_size, stat.st_mtime_ns]


def _cached(path: Path, key: str, compute: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The arrays stored at ``path`` under ``key``, or ``compute()``'s, stored there."""
    if path.is_file():
        with np.load(path, allow_pickle=False) as stored:
            if str(stored["key"]) == key:
                logger.info("read %s", path)
                return {name: stored[name] for name in stored.files if name != "key"}
    data = {name: np.asarray(value) for name, value in compute().items()}
    buffer = io.BytesIO()
    np.savez(buffer, key=np.array(key), **data)
    atomic_write_bytes(path, buffer.getvalue())
    logger.info("wrote %s", path)
    return data


def _separation_kappa(flow: FlowConfig) -> float:
    """The diffusivity of the separation: κ on BK, 2κ on ABC (both particles diffuse)."""
    return 2 * flow.kappa if flow.name == "abc" else flow.kappa


# ---------------------------------------------------------------- Lyapunov (Figs. ABC, s_dist)
def _lyapunov(out_dir: Path, flow: FlowConfig, samples: int) -> LyapunovEstimate:
    """The finite-time Lyapunov exponents at t = T of ``flow``, cached."""
    path = out_dir / "data" / f"lyapunov-{flow.name}-{samples}.npz"
    key = _key(flow=dataclasses.asdict(flow), samples=samples, seed=SEED)
    data = _cached(path, key, lambda: {"exponents": tangent_exponents(flow, samples, seed=SEED).numpy()})
    return LyapunovEstimate.from_exponents(torch.from_numpy(data["exponents"]), flow.horizon)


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
    return (
        f"Finite-time leading Lyapunov exponent λ₁(T) = ln|W(T) ê|/T at T = {estimate.time:g} in the "
        f"{flow.name} flow (A, B, C = {flow.A:g}, {flow.B:g}, {flow.C:g}) from {n:,} paths of the tangent "
        f"dynamics dW/dt = ∇v W, with the Cramér function fitted near its minimum, "
        f"S₁ ≈ S''₁(λ − λ̄₁)²/2: λ̄₁ = {estimate.lambda1:.4f} ± {estimate.lambda1_se:.4f}, "
        f"S''₁ = {estimate.curvature:.2f} ± {estimate.curvature_se:.2f}. The law is skewed to the right "
        f"(sample mean {lam.mean():.4f} ± {lam.std() / math.sqrt(n):.4f}, standard deviation {lam.std():.4f}, "
        f"1/(T var) = {1 / (estimate.time * lam.var()):.2f}); the mean spectrum is ({spectrum}). "
        f"The paper shows this histogram without numbers and sets D̃ = 2λ̄₁(1 + 2/d), which gives "
        f"D̃ = {estimate.dtilde:.3f} ± {estimate.dtilde_se:.3f}; the authors' code used D̃ = 1.0 (D = 0.1)."
    )


def make_abc(out_dir: Path, *, quick: bool) -> Figure:
    """Fig. ABC: histogram of the finite-time λ₁ at t = T in ABC with the fitted Cramér curve."""
    sizes = QUICK if quick else FULL
    flow = flow_config("abc")
    estimate = _lyapunov(out_dir, flow, sizes.lyapunov_samples)
    png = save_png(plot_lyapunov(estimate, flow), out_dir / "ABC.png")
    return Figure("ABC", png, lyapunov_caption(estimate, flow))


# ---------------------------------------------------------------- Fig. s_dist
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
    sizes = QUICK if quick else FULL
    flows = {name: _s_dist_flow(name, sizes) for name in ("bk_colored", "abc")}
    lyapunov = {name: _lyapunov(out_dir, flow_config(name), sizes.lyapunov_samples) for name in flows}
    key = _key(sizes=dataclasses.asdict(sizes), flows={k: dataclasses.asdict(v) for k, v in flows.items()}, seed=SEED)
    data = _cached(out_dir / "data" / "s_dist.npz", key, lambda: _simulate_s_dist(sizes))

    fig = MplFigure(figsize=(10, 4.2), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    fits, lowest = {}, np.inf
    for ax, (name, flow) in zip(axes, flows.items(), strict=True):
        kappa = _separation_kappa(flow)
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


# ---------------------------------------------------------------- Fig. return_val
def _simulate_return_val(sizes: Sizes) -> dict[str, np.ndarray]:
    """Per flow: (t, |s|) bin edges and, per bin, the count and the mean simulated
    discounted return-to-go G and physicist value V of the states in it."""
    out = {}
    for i, (name, phi) in enumerate(RETURN_VAL_CASES):
        flow = flow_config(name)
        env = SwimmerEnv(flow, num_envs=sizes.return_val_paths, seed=SEED + i)
        paths = record_trajectories(env, prescribed_control(flow, phi), sizes.return_val_paths)
        steps = flow.n_steps
        states = TensorDict(
            {
                "observation": paths.separation[:, :steps].double(),
                "time": paths.time[:steps].expand(len(paths.reward), steps).unsqueeze(-1),
            },
            batch_size=[len(paths.reward), steps],
        )
        value = PhysicistValue.from_config(flow, phi=phi, dtype=torch.float64)(states)["state_value"][..., 0]
        ret = paths.return_to_go()
        distance = paths.distance[:, :steps].double()
        t_edges = np.arange(0, steps + 1, RETURN_VAL_STEPS_PER_BIN) * flow.delta
        low, high = np.quantile(distance.numpy(), [0.002, 0.998])
        s_edges = np.geomspace(low, high, RETURN_VAL_S_BINS + 1)
        t_bin = np.broadcast_to(np.digitize(paths.time[:steps].numpy(), t_edges) - 1, distance.shape)
        s_bin = np.digitize(distance.numpy(), s_edges) - 1
        inside = (s_bin >= 0) & (s_bin < len(s_edges) - 1)
        shape = (len(t_edges) - 1, len(s_edges) - 1)
        flat = np.ravel_multi_index((t_bin[inside], s_bin[inside]), shape)
        count = np.bincount(flat, minlength=math.prod(shape)).reshape(shape)
        for label, x in (("G", ret), ("V", value)):
            total = np.bincount(flat, weights=x.numpy()[inside], minlength=math.prod(shape)).reshape(shape)
            out[f"{name}-{label}"] = total / np.maximum(count, 1)
        out |= {f"{name}-count": count, f"{name}-t_edges": t_edges, f"{name}-s_edges": s_edges}
    return out


def make_return_val(out_dir: Path, *, quick: bool) -> Figure:
    """Fig. return_val: the simulated value of prescribed control, the physicist V_φ and
    their relative difference over (t, |s|), colored BK at φ = 0.574 and ABC at φ = 1.1."""
    sizes = QUICK if quick else FULL
    key = _key(paths=sizes.return_val_paths, cases=RETURN_VAL_CASES, seed=SEED)
    data = _cached(out_dir / "data" / "return_val.npz", key, lambda: _simulate_return_val(sizes))

    fig = MplFigure(figsize=(10, 10), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    stats = {}
    for column, (name, phi) in enumerate(RETURN_VAL_CASES):
        count, G, V = data[f"{name}-count"], data[f"{name}-G"], data[f"{name}-V"]
        t_edges, s_edges = data[f"{name}-t_edges"], data[f"{name}-s_edges"]
        shown = count >= sizes.return_val_min_count
        relative = np.divide(G - V, np.abs(V), out=np.full_like(G, np.nan), where=shown)
        cost_G, cost_V = np.where(shown, -G, np.nan), np.where(shown, -V, np.nan)
        norm = LogNorm(np.nanmin([cost_G, cost_V]), np.nanmax([cost_G, cost_V]))
        limit = max(np.nanpercentile(np.abs(relative), 98), 1e-3)  # robust to the noisiest bins
        weights = count[shown] / count[shown].sum()
        stats[name] = (phi, (weights * relative[shown]).sum(), np.nanmin(relative), np.nanmax(relative), shown.sum())
        panels = (
            (cost_G, norm, "viridis", r"simulated $-V_\phi$: mean discounted cost-to-go"),
            (cost_V, norm, "viridis", r"physicist $-V_\phi = B(t)|s|^2 + C(t)$"),
            (relative, TwoSlopeNorm(0.0, -limit, limit), "RdBu_r", r"$(G - V_\phi)/|V_\phi|$"),
        )
        flow_label = "colored BK" if name == "bk_colored" else "ABC"
        for row, (values, colour_norm, cmap, label) in enumerate(panels):
            ax = axes[row, column]
            mesh = ax.pcolormesh(t_edges, s_edges, values.T, norm=colour_norm, cmap=cmap)
            fig.colorbar(mesh, ax=ax, label=label)
            ax.set(yscale="log", ylabel="|s|", title=f"({'abcdef'[2 * row + column]}) {flow_label}, φ = {phi:g}")
        axes[2, column].set_xlabel("t")
    png = save_png(fig, out_dir / "return_val.png")
    names = {"bk_colored": "colored BK (the paper's BK)", "abc": "ABC"}
    parts = [
        f"{names[name]}, φ = {phi:g}: mean {mean:+.3f}, bins from {low:+.3f} to {high:+.3f} ({bins} bins)"
        for name, (phi, mean, low, high, bins) in stats.items()
    ]
    dtildes = ", ".join(
        f"{theory.dtilde(flow_config(name).D, flow_config(name).dim):g} on {names[name]}"
        for name, _ in RETURN_VAL_CASES
    )
    (left, left_phi), (right, right_phi) = RETURN_VAL_CASES
    caption = (
        f"Value of prescribed control over time t and separation |s|, {names[left]} at φ = {left_phi:g} (left) and "
        f"{names[right]} at φ = {right_phi:g} (right): (a, b) the simulated discounted return-to-go "
        f"G = Σ_(j≥k) γ^(j−k) r_j from the states (t_k, s_k) of {sizes.return_val_paths:,} episodes, averaged in "
        f"bins of {RETURN_VAL_STEPS_PER_BIN} steps × {RETURN_VAL_S_BINS} logarithmic |s| bins (bins with fewer "
        f"than {sizes.return_val_min_count} states are blank), shown as the cost −G; (c, d) the physicist "
        f"−V_φ = B(t)|s|² + C(t) of eq. (b-BK-1) averaged over the same states, with the paper's D̃ = D(d+2)(d−1) "
        f"({dtildes}); (e, f) their relative difference (G − V_φ)/|V_φ| (colour scale clipped at the 98th "
        f"percentile of its magnitude). Relative difference, state-weighted mean and range over the bins — "
        f"{'; '.join(parts)}. The paper reports close agreement on BK and discrepancies only slightly larger on ABC."
    )
    return Figure("return_val", png, caption)


# ---------------------------------------------------------------- Fig. sep
def _binned_curve(episodes: np.ndarray, values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The mean of the values whose episode falls in each bin (NaN where none does)."""
    which = np.clip(np.digitize(episodes, edges) - 1, 0, len(edges) - 2)
    count = np.bincount(which, minlength=len(edges) - 1)
    total = np.bincount(which, weights=values, minlength=len(edges) - 1)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _read_sep(runs: Mapping[str, Mapping[str, Sequence[Path]]]) -> dict[str, np.ndarray]:
    out = {}
    for flow, methods in runs.items():
        for method, jobs in methods.items():
            evals = [json.loads((Path(job) / "eval.json").read_text()) for job in jobs]
            curves = [
                torch.load(Path(job) / "checkpoint.pt", map_location="cpu", weights_only=False)["curve"] for job in jobs
            ]
            # a tiny budget may end before any whole episode (its curve is then empty)
            last = max(1, *(max(c["episodes"], default=0) for c in curves))
            edges = np.linspace(0, last, min(25, last) + 1)
            binned = np.stack(
                [_binned_curve(np.asarray(c["episodes"]), np.asarray(c["mean_return"]), edges) for c in curves]
            )
            out |= {
                f"{flow}|{method}|final": np.array([e["return_paper"]["mean"] for e in evals]),
                f"{flow}|{method}|final_sem": np.array([e["return_paper"]["sem"] for e in evals]),
                f"{flow}|{method}|eval_episodes": np.array([e["episodes"] for e in evals]),
                f"{flow}|{method}|curve_episodes": (edges[1:] + edges[:-1]) / 2,
                f"{flow}|{method}|curve": binned,
            }
    return out


def _mean_and_error(values: np.ndarray, sems: np.ndarray) -> tuple[float, float]:
    """Mean over seeds and its standard error (the seeds' spread, or the one seed's own SE)."""
    if len(values) > 1:
        return values.mean(), values.std(ddof=1) / math.sqrt(len(values))
    return values[0], sems[0]


def make_sep(out_dir: Path, *, quick: bool, runs: Mapping[str, Mapping[str, Sequence[Path]]]) -> Figure:
    """Fig. sep: post-training average return per method and the learning curves (mean
    and the seeds' range), from finished jobs, ``runs[flow][method] = [job dirs]``
    (each with ``eval.json`` and ``checkpoint.pt``); nothing is simulated, and
    ``quick`` changes nothing."""
    stamps = {
        flow: {m: [_stamp(Path(j) / f) for j in jobs for f in ("eval.json", "checkpoint.pt")] for m, jobs in ms.items()}
        for flow, ms in runs.items()
    }
    data = _cached(out_dir / "data" / "sep.npz", _key(runs=stamps), lambda: _read_sep(runs))

    fig = MplFigure(figsize=(5 * len(runs), 7.5), layout="constrained")
    axes = fig.subplots(2, len(runs), squeeze=False)
    parts, episodes = [], set()
    for column, (flow, methods) in enumerate(runs.items()):
        ax_final, ax_curve = axes[0, column], axes[1, column]
        summaries = []
        for i, method in enumerate(methods):
            colour = METHOD_COLOURS[i % len(METHOD_COLOURS)]
            final, sems = data[f"{flow}|{method}|final"], data[f"{flow}|{method}|final_sem"]
            mean, error = _mean_and_error(final, sems)
            ax_final.plot(np.full(len(final), i), -final, "o", color=colour, alpha=0.4, ms=4)
            ax_final.errorbar(i, -mean, yerr=error, fmt="s", color=colour, ms=8, capsize=4, label=method)
            curve = data[f"{flow}|{method}|curve"]
            seen = ~np.isnan(curve).all(0)
            if seen.any():  # a tiny budget may end before any whole training episode
                x, curve = data[f"{flow}|{method}|curve_episodes"][seen], curve[:, seen]
                ax_curve.plot(x, -np.nanmean(curve, 0), color=colour, label=method)
                ax_curve.fill_between(x, -np.nanmin(curve, 0), -np.nanmax(curve, 0), color=colour, alpha=0.2)
            episodes.update(data[f"{flow}|{method}|eval_episodes"].tolist())
            summaries.append(f"{method} {mean:.4f} ± {error:.4f} ({len(final)} seed{'s' * (len(final) > 1)})")
        ax_final.set_xticks(range(len(methods)), list(methods), rotation=20)
        ax_final.set_xlim(-0.5, len(methods) - 0.5)
        ax_final.set(yscale="log", ylabel=r"cost $-\mathcal{G}_\pi$ after training", title=flow)
        ax_curve.set(xlabel="training episodes", ylabel="cost −(mean training return)")
        ax_final.legend(fontsize=8)
        if ax_curve.lines:  # some curve was drawn
            ax_curve.set_yscale("log")
            ax_curve.legend(fontsize=8)
        parts.append(f"{flow}: " + ", ".join(summaries))
    png = save_png(fig, out_dir / "sep.png")
    counts = "–".join(f"{n:,}" for n in sorted({min(episodes), max(episodes)}))
    caption = (
        f"Top: post-training average return 𝒢_π (the paper's metric Σ_k r_k, {counts} deterministic evaluation "
        f"episodes per seed; the paper used 500), drawn as the cost −𝒢_π on a log scale: each seed (dots) and "
        f"the mean over seeds ± its standard error (squares). Bottom: learning curves, the mean return of the "
        f"training episodes (stochastic policy) against training episodes, mean over seeds (line) and the seeds' "
        f"range (band). Mean return after training — {'; '.join(parts)}. The paper finds the actor-physicist "
        f"ahead of A2C and PPO on both flows (its Fig. sep: BK at φ* = 0.574, ABC at φ = 1.1), A2C and PPO "
        f"failing to converge within 250 training episodes."
    )
    return Figure("sep", png, caption)


# ---------------------------------------------------------------- policies of a trained job
def _hydra_value(value) -> str:
    """A value in Hydra's override grammar."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ",".join(_hydra_value(v) for v in value) + "]"
    return "'" + str(value).replace("\\", "\\\\").replace("'", "\\'") + "'"


def _leaf_overrides(node: DictConfig, prefix: str, skip: Sequence[str] = ()) -> list[str]:
    """``prefix.key=value`` for every leaf of ``node`` (lists are leaves), except ``skip``."""
    out = []
    for key, value in OmegaConf.to_container(node, resolve=True).items():
        if key in skip:
            continue
        if isinstance(value, dict):
            out += _leaf_overrides(node[key], f"{prefix}.{key}")
        else:
            out.append(f"{prefix}.{key}={_hydra_value(value)}")
    return out


def _job_configs(job: Path, phi: float | None, labels: Sequence[str]) -> tuple[dict[str, DictConfig], float]:
    """The evaluation configs of the job's actor-physicist (``AP``, always) and of those
    of ``labels`` among prescribed control (``PC``) and the ``hybrid`` at the gain φ
    (default: the job's physicist's), with the job's flow, seed and dtype; and that φ."""
    job = Path(job)
    trained = OmegaConf.load(job / "resolved_config.yaml")
    checkpoint = f"agent.checkpoint={_hydra_value(str((job / 'checkpoint.pt').resolve()))}"
    common = [
        f"flow={trained.flow.name}",
        *_leaf_overrides(trained.flow, "flow", skip=["name"]),
        f"seed={trained.seed}",
        f"dtype={trained.dtype}",
    ]
    baseline = [f"baseline={trained.baseline.name}", *_leaf_overrides(trained.baseline, "baseline", skip=["name"])]
    agent = [f"agent={trained.agent.name}", *_leaf_overrides(trained.agent, "agent", skip=["name", "checkpoint"])]
    configs = {"AP": compose_config("evaluate", [*common, *agent, checkpoint, *baseline])}
    if phi is None:
        phi = make_agent(configs["AP"], flow_from(configs["AP"])).baseline.phi
    others = {
        "PC": ["agent=pc", f"agent.phi={phi!r}"],
        "hybrid": [
            "agent=hybrid",
            *_leaf_overrides(trained.agent.actor, "agent.actor"),
            checkpoint,
            *baseline,
            f"baseline.phi={phi!r}",
        ],
    }
    configs |= {label: compose_config("evaluate", common + others[label]) for label in labels if label != "AP"}
    return configs, phi


def _rollout(out_dir: Path, cfg: DictConfig, job: Path, episodes: int) -> dict[str, np.ndarray]:
    """``episodes`` evaluation episodes of the policy of ``cfg`` (env seeded as
    ``pirl.evaluate`` seeds it, so every policy sees the same noise), cached:
    ``distance`` |s(t_k)| [episodes, K+1] and ``reward`` r_k [episodes, K]."""
    flow = flow_from(cfg)
    checkpoint = cfg.agent.get("checkpoint")
    key = _key(
        cfg=OmegaConf.to_container(cfg, resolve=True),
        episodes=episodes,
        checkpoint=checkpoint and _stamp(Path(checkpoint)),
    )
    path = (
        out_dir
        / "data"
        / "rollouts"
        / f"{flow.name}-{cfg.agent.name}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"
    )

    def simulate() -> dict[str, np.ndarray]:
        agent = check_run(cfg, flow, training=False)
        torch.manual_seed(int(cfg.seed))
        paths = evaluation_trajectories(cfg, flow, agent.policy(cache_dir=Path(job)), episodes)
        return {"distance": paths.distance.numpy(), "reward": paths.reward.numpy()}

    return _cached(path, key, simulate)


def _job_rollouts(out_dir: Path, job: Path, phi: float | None, quick: bool, labels: Sequence[str]):
    """The rollouts of ``labels`` (from ``AP``, ``PC``, ``hybrid``) of one job, the flow and φ."""
    configs, phi = _job_configs(job, phi, labels)
    episodes = (QUICK if quick else FULL).episodes
    rollouts = {label: _rollout(out_dir, cfg, job, episodes) for label, cfg in configs.items()}
    return rollouts, flow_from(configs["AP"]), phi


def _describe(returns: np.ndarray) -> str:
    return (
        f"mean {returns.mean():.4f} ± {returns.std(ddof=1) / math.sqrt(len(returns)):.4f}, "
        f"median {np.median(returns):.4f}"
    )


# ---------------------------------------------------------------- Fig. return
def make_return(out_dir: Path, *, quick: bool, job: Path, phi: float | None = None) -> Figure:
    """Fig. return: the distributions of the return of the actor-physicist of ``job``
    (an ``agent=a2c baseline=physicist`` run directory), of prescribed control and of
    the hybrid at the gain φ (default: the job's physicist's), with mean and median."""
    rollouts, flow, phi = _job_rollouts(out_dir, job, phi, quick, ("AP", "PC", "hybrid"))
    returns = {label: r["reward"].sum(-1) for label, r in rollouts.items()}
    names = {"AP": "actor-physicist", "PC": f"prescribed control, φ = {phi:g}", "hybrid": "hybrid"}
    cost = np.concatenate([-r for r in returns.values()])
    edges = np.geomspace(cost.min(), cost.max(), 50)
    fig = MplFigure(figsize=(6, 8), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    colours = ("tab:blue", "tab:red", "tab:purple")
    for ax, letter, label, colour in zip(axes, "abc", returns, colours, strict=True):
        r = returns[label]
        ax.hist(-r, bins=edges, color=colour, alpha=0.6, label=names[label])
        ax.axvline(-r.mean(), color="k", ls="-", lw=1.2, label=f"mean {r.mean():.3f}")
        ax.axvline(-np.median(r), color="k", ls="--", lw=1.2, label=f"median {np.median(r):.3f}")
        ax.set(xscale="log", ylabel="episodes", title=f"({letter}) {names[label]}")
        ax.legend(fontsize=8)
    axes[-1].set_xlabel(r"cost $-G = -\sum_k r_k$ (log scale)")
    png = save_png(fig, out_dir / "return.png")
    discounted = {
        label: (r["reward"] * flow.gamma ** np.arange(r["reward"].shape[1])).sum(-1).mean()
        for label, r in rollouts.items()
    }
    wins = (returns["AP"] > returns["PC"]).mean()
    caption = (
        f"Distributions of the return G = Σ_k r_k (the paper's Table II metric; its caption writes γ^k) over "
        f"{len(returns['AP']):,} evaluation episodes on {flow.name} at φ = {phi:g}, drawn as the cost −G on a log "
        f"scale, for (a) the trained actor-physicist, (b) prescribed control at φ and (c) the hybrid (the actor, "
        f"falling back to φ while the mean physicist advantage of the last steps is below the threshold); solid: "
        f"mean, dashed: median. Every policy sees the same noise (same env seed). AP: {_describe(returns['AP'])}; "
        f"PC: {_describe(returns['PC'])}; hybrid: {_describe(returns['hybrid'])} (discounted Σ γ^k r_k: "
        f"{discounted['AP']:.4f}, {discounted['PC']:.4f}, {discounted['hybrid']:.4f}). The actor-physicist beats "
        f"prescribed control in {wins:.0%} of the paired episodes. In the paper (ABC, φ = 1.1) the AP's mean is "
        f"below PC's (−0.36321 vs −0.32381) because of rare large failures while its median is above, and the "
        f"hybrid improves on the AP."
    )
    return Figure("return", png, caption)


# ---------------------------------------------------------------- Fig. short
def make_short(out_dir: Path, *, quick: bool, jobs: Mapping[float, Path]) -> Figure:
    """Fig. short: the average return over horizons t ≤ T of the trained actor-physicist
    and of prescribed control at the same φ, for the jobs ``jobs[φ]`` (one φ near the
    flow's φ*, drawn solid, and suboptimal ones, dashed)."""
    curves = {}
    for phi, job in jobs.items():
        rollouts, flow, _ = _job_rollouts(out_dir, job, phi, quick, ("AP", "PC"))
        curves[phi] = {label: r["reward"].cumsum(-1) for label, r in rollouts.items()}
    phi_star = flow_optimal_gain(flow)
    order = sorted(curves, key=lambda phi: abs(phi - phi_star))
    styles = {phi: ("-", "--", ":", "-.")[i % 4] for i, phi in enumerate(order)}
    t = np.arange(1, flow.n_steps + 1) * flow.delta
    fig = MplFigure(figsize=(10, 4.2), layout="constrained")
    ax, ax_diff = fig.subplots(1, 2)
    parts = []
    marks = [round(h / flow.delta) for h in (1.0, 2.5, 5.0) if h < flow.horizon] + [flow.n_steps]
    for phi in order:
        ap, pc = curves[phi]["AP"], curves[phi]["PC"]
        ax.plot(t, ap.mean(0), styles[phi], color="tab:blue", label=f"actor-physicist, φ = {phi:g}")
        ax.plot(t, pc.mean(0), styles[phi], color="tab:red", label=f"prescribed control, φ = {phi:g}")
        diff = ap - pc
        mean, se = diff.mean(0), diff.std(0, ddof=1) / math.sqrt(len(diff))
        ax_diff.plot(t, mean, styles[phi], color="k", label=f"φ = {phi:g}")
        ax_diff.fill_between(t, mean - 2 * se, mean + 2 * se, color="0.6", alpha=0.3)
        ahead = ", ".join(f"t = {t[k - 1]:g}: {mean[k - 1]:+.4f} ± {se[k - 1]:.4f}" for k in marks)
        parts.append(f"φ = {phi:g}{' (φ*)' if phi == order[0] else ''}: {ahead}")
    ax.set(xlabel="horizon t", ylabel=r"average return $\mathcal{G}_\pi(t) = E\sum_{k<t/\Delta} r_k$")
    ax_diff.axhline(0, color="0.5", lw=0.8)
    ax_diff.set(xlabel="horizon t", ylabel=r"$\mathcal{G}_{AP}(t) - \mathcal{G}_{PC}(t)$ (± 2 SE)")
    ax.legend(fontsize=8)
    ax_diff.legend(fontsize=8)
    png = save_png(fig, out_dir / "short.png")
    episodes = len(next(iter(curves.values()))["AP"])
    caption = (
        f"Average return over shorter horizons on {flow.name}: (left) 𝒢_π(t), the mean return collected up to the "
        f"horizon t ≤ T over {episodes:,} episodes, for the trained actor-physicist (blue) and prescribed control "
        f"(red) at the gain of its physicist, φ near the flow's φ* = {phi_star:.3g} (solid) and suboptimal "
        f"(dashed); (right) the paired difference AP − PC (same noise) with ± 2 standard errors. The horizon is "
        f"shortened by truncating the T = {flow.horizon:g} episodes, as for the paper's time-blind actor (ours "
        f"observes the time to go of T). AP − PC — {'; '.join(parts)}. The paper finds the "
        f"trained agent ahead of its baseline over short horizons even at φ*, where PC wins at T."
    )
    return Figure("short", png, caption)


# ---------------------------------------------------------------- Fig. pen_n_sep
def make_pen_n_sep(out_dir: Path, *, quick: bool, job: Path, phi: float | None = None) -> Figure:
    """Fig. pen_n_sep: |s|(t) of a typical (median-return) and an atypical (tail)
    episode of the actor-physicist of ``job`` and of prescribed control at φ in the
    same noise, coloured by the return accumulated so far."""
    rollouts, flow, phi = _job_rollouts(out_dir, job, phi, quick, ("AP", "PC"))
    ap_returns = rollouts["AP"]["reward"].sum(-1)
    order = np.argsort(ap_returns)
    picks = {
        "typical": int(np.argmin(np.abs(ap_returns - np.median(ap_returns)))),
        "atypical": int(order[int(ATYPICAL_QUANTILE * len(order))]),
    }
    t = np.arange(flow.n_steps + 1) * flow.delta
    accumulated = {
        label: np.concatenate([np.zeros((len(r["reward"]), 1)), r["reward"].cumsum(-1)], 1)
        for label, r in rollouts.items()
    }
    chosen = [accumulated[label][i] for i in picks.values() for label in rollouts]
    norm = Normalize(min(c.min() for c in chosen), 0.0)
    fig = MplFigure(figsize=(11, 4.2), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    every = max(1, flow.n_steps // 50)
    parts = []
    for ax, letter, (kind, i) in zip(axes, "ab", picks.items(), strict=True):
        for label, marker in (("AP", "^"), ("PC", "o")):
            s = rollouts[label]["distance"][i]
            ax.plot(t, s, color="0.7", lw=0.8, zorder=1)
            points = ax.scatter(
                t[::every],
                s[::every],
                c=accumulated[label][i][::every],
                cmap="viridis",
                norm=norm,
                marker=marker,
                s=22,
                zorder=2,
                label="actor-physicist" if label == "AP" else f"prescribed control, φ = {phi:g}",
            )
        rank = int(np.searchsorted(np.sort(ap_returns), ap_returns[i]))
        ax.set(yscale="log", xlabel="t", title=f"({letter}) {kind}: AP return at rank {rank + 1}/{len(ap_returns)}")
        ax.legend(fontsize=8)
        one = min(round(1 / flow.delta), flow.n_steps)
        parts.append(
            f"{kind} (AP return rank {rank + 1} of {len(ap_returns)}): G_AP = {accumulated['AP'][i][-1]:.4f}, "
            f"G_PC = {accumulated['PC'][i][-1]:.4f}, |s|(t = {t[one]:g}) = "
            f"{rollouts['AP']['distance'][i][one]:.3f} (AP) vs {rollouts['PC']['distance'][i][one]:.3f} (PC)"
        )
    axes[0].set_ylabel("separation |s|")
    fig.colorbar(points, ax=axes, label=r"return so far $G(t) = \sum_{k < t/\Delta} r_k$")
    png = save_png(fig, out_dir / "pen_n_sep.png")
    caption = (
        f"Separation |s|(t) in two evaluation episodes on {flow.name} of the actor-physicist (triangles) and of "
        f"prescribed control at φ = {phi:g} (circles), the same noise realisation for both (same env seed and "
        f"episode), marker colour the return accumulated so far G(t) = Σ_(k<t/Δ) r_k (the paper's caption "
        f"discounts it by γ^k): (a) a typical episode, the one whose AP return is closest to the AP median, and "
        f"(b) an atypical one from the AP's tail, at its {ATYPICAL_QUANTILE:.0%} quantile. {'; '.join(parts)}. "
        f"In the paper the AP is much more efficient than PC in the typical episode, while in the atypical one "
        f"it is overly energy-conservative, converges slowly and even drifts away at the start."
    )
    return Figure("pen_n_sep", png, caption)
