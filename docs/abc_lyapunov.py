"""The paper's Fig. ABC: the law of the finite-time leading Lyapunov exponent λ₁(T) in
the ABC flow (1, 0.7, 0.43), with the Cramér fit near its minimum.

    python docs/abc_lyapunov.py            # writes docs/abc_lyapunov.png, logs the numbers
"""

import argparse
import logging
import math
from pathlib import Path

import matplotlib
import torch

from pirl import flow_config
from pirl.physics.lyapunov import estimate_lyapunov

matplotlib.use("Agg")
import matplotlib.pyplot as plt

logger = logging.getLogger("abc_lyapunov")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=50_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("abc_lyapunov.png"))
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    flow = flow_config("abc")
    est = estimate_lyapunov(flow, seed=args.seed, samples=args.samples)
    lam = est.exponents[:, 0]
    logger.info("ABC (A, B, C) = (%g, %g, %g), %d paths, t = T = %g", flow.A, flow.B, flow.C, args.samples, est.time)
    logger.info(
        "Cramér fit: λ̄₁ = %.4f ± %.4f, S''₁ = %.2f ± %.2f", est.lambda1, est.lambda1_se, est.curvature, est.curvature_se
    )
    logger.info("D̃ = 2 λ̄₁ (1 + 2/d) = %.4f ± %.4f (the authors used D̃ = 1.0)", est.dtilde, est.dtilde_se)
    logger.info(
        "sample mean λ₁ = %.4f ± %.4f, sd %.4f (1/(t var) = %.2f); spectrum means %s",
        lam.mean(),
        lam.std() / math.sqrt(lam.numel()),
        lam.std(),
        1 / (est.time * lam.var()),
        [round(v, 4) for v in est.exponents.mean(0).tolist()],
    )

    fig, (ax, ax_s) = plt.subplots(1, 2, figsize=(9, 3.6))
    hist, edges, _ = ax.hist(
        lam.numpy(), bins=120, density=True, color="0.75", label=r"$\lambda_1(T)$, tangent dynamics"
    )
    centers, density = torch.tensor((edges[1:] + edges[:-1]) / 2), torch.tensor(hist)
    # the fit fixes the shape near the minimum; its height is matched within one sd of λ̄₁
    near = (centers - est.lambda1).abs() < 1 / math.sqrt(est.time * est.curvature)
    scale = (density[near].sum() / est.fitted_density(centers[near]).sum()).item()
    grid = torch.linspace(float(edges[0]), float(edges[-1]), 400, dtype=torch.float64)
    ax.plot(grid, scale * est.fitted_density(grid), "r", label=r"$\propto e^{-T S''_1(\lambda-\bar\lambda_1)^2/2}$")
    ax.axvline(est.lambda1, color="r", lw=0.8, ls="--")
    ax.set(xlabel=r"$\lambda_1(T)$", ylabel="density", title=f"ABC (1, 0.7, 0.43), T = {est.time:g}")
    ax.legend(fontsize=8)

    seen = density > 0
    peak = scale * est.fitted_density(torch.tensor([est.lambda1], dtype=torch.float64))
    cramer = -torch.log(density[seen] / peak) / est.time
    ax_s.plot(centers[seen], cramer, ".", color="0.4", ms=3, label=r"$-\ln P(\lambda_1)/T$")
    ax_s.plot(grid, est.curvature * (grid - est.lambda1) ** 2 / 2, "r", label=rf"$S''_1 = {est.curvature:.1f}$")
    ax_s.set(xlabel=r"$\lambda_1$", ylabel=r"$S_1(\lambda_1) - S_1(\bar\lambda_1)$", ylim=(-0.05, 0.6))
    ax_s.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    logger.info("wrote %s", args.out)


if __name__ == "__main__":
    main()
