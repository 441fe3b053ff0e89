"""The paper's Fig. ABC: the law of the finite-time leading Lyapunov exponent λ₁(T) in
the ABC flow (1, 0.7, 0.43), with the Cramér fit near its minimum (the figure
``pirl.report.figures.abc.make_abc`` draws for the report).

    python docs/abc_lyapunov.py            # writes docs/abc_lyapunov.png, logs the numbers
"""

import argparse
import logging
from pathlib import Path

from pirl import flow_config
from pirl.io import save_png
from pirl.physics.lyapunov import estimate_lyapunov
from pirl.report.figures.abc import lyapunov_caption, plot_lyapunov

logger = logging.getLogger("abc_lyapunov")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--samples", type=int, default=50_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("abc_lyapunov.png"))
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    flow = flow_config("abc")
    estimate = estimate_lyapunov(flow, seed=args.seed, samples=args.samples)
    logger.info("%s", lyapunov_caption(estimate, flow))
    save_png(plot_lyapunov(estimate, flow), args.out)
    logger.info("wrote %s", args.out)


if __name__ == "__main__":
    main()
