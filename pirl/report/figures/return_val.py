r"""Fig. return_val: the simulated value of prescribed control against the physicist
V_φ = −(B(t)|s|² + C(t)) over (t, |s|), on colored BK and ABC.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from matplotlib.colors import LogNorm, TwoSlopeNorm
from matplotlib.figure import Figure as MplFigure
from tensordict import TensorDict

from pirl.envs.swimmer import SwimmerEnv
from pirl.evaluation import record_trajectories
from pirl.io import save_png
from pirl.modules.physicist import PhysicistValue
from pirl.modules.policies import prescribed_control
from pirl.physics import theory
from pirl.physics.flows import flow_config
from pirl.report.cache import cache_key, cached
from pirl.report.figures.common import SEED, Figure, Sizes, figure_sizes

#: Flow and gain of each column of Fig. return_val, and its bins: steps per time bin, |s| bins.
RETURN_VAL_CASES = (("bk_colored", 0.574), ("abc", 1.1))
RETURN_VAL_STEPS_PER_BIN = 10
RETURN_VAL_S_BINS = 24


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
    sizes = figure_sizes(quick)
    key = cache_key(paths=sizes.return_val_paths, cases=RETURN_VAL_CASES, seed=SEED)
    data = cached(out_dir / "data" / "return_val.npz", key, lambda: _simulate_return_val(sizes))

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
