r"""Finite-time Lyapunov exponents of any flow by tangent dynamics, and the D̃ they imply.

Along a Lagrangian path the tangent map obeys :math:`dW/dt = ∇v\, W` (eq. W of the
paper). It is integrated with the flows' own Euler–Maruyama scheme and substep dt,
:math:`W ← (I + ∫_{dt} ∇v)\, W` (for ABC this is the linearisation of the env's
separation update), from a uniformly random orthonormal frame, and re-orthonormalised
by a QR decomposition :math:`W = QR` once per unit time so that nothing overflows;
the finite-time exponents are :math:`λ_i(t) = t^{−1} \sum \ln|R_{ii}|`. The leading
one, :math:`λ_1(t) = \ln|W(t)\, \hat{\mathbf e}|/t`, is the growth rate of a random
direction — the one the separation of the env follows — and its law is
:math:`P(λ_1|t) ∝ e^{−t S_1(λ_1)}` (eq. Cramer-1).

:func:`fit_cramer` fits :math:`S_1` near its minimum by the quadratic
:math:`S_1 ≈ S''_1 (λ_1 − \bar λ_1)^2/2`, and the paper's closure
:math:`\tilde D = 2\bar λ_1 (1 + 2/d)` (:func:`pirl.physics.theory.dtilde_from_lyapunov`)
turns :math:`\bar λ_1` into the D̃ of the physicist. On white BK the exact values are
:math:`\bar λ_1 = d(d−1)D/2` and :math:`S''_1 = 1/((d−1)D)`
(:func:`pirl.physics.theory.lyapunov_bk`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from pirl.io import write_json
from pirl.physics import theory
from pirl.physics.config import FlowConfig
from pirl.physics.flows import Flow, make_flow
from pirl.physics.flows.base import float64_normals
from pirl.validation import check_int, check_real

logger = logging.getLogger(__name__)

#: Time between two re-orthonormalisations of the tangent frame.
REORTHONORMALISATION_TIME = 1.0
#: Half-width of the fit window of :func:`fit_cramer`, in robust standard deviations.
FIT_HALF_WIDTH = 2.0
#: Histogram bins inside the fit window (the binning biases S'' by −(width/σ)²/12 = −0.08%).
FIT_BINS = 40


@dataclass(frozen=True)
class LyapunovEstimate:
    r"""Finite-time Lyapunov statistics of a flow at time :attr:`time`.

    Attributes:
        time: the time t of the finite-time exponents.
        dim: the space dimension d.
        exponents: λ_i(t) of every path, [samples, d], in Gram–Schmidt order
            (column 0 is λ₁, the growth rate of a random direction).
        lambda1: :math:`\bar λ_1`, the minimum of the fitted Cramér function.
        lambda1_se: its standard error.
        curvature: :math:`S''_1(\bar λ_1)`.
        curvature_se: its standard error.
    """

    time: float
    dim: int
    exponents: Tensor
    lambda1: float
    lambda1_se: float
    curvature: float
    curvature_se: float

    @property
    def dtilde(self) -> float:
        r""":math:`\tilde D = 2 \bar λ_1 (1 + 2/d)`."""
        return theory.dtilde_from_lyapunov(self.lambda1, self.dim)

    @property
    def dtilde_se(self) -> float:
        """Standard error of :attr:`dtilde`, 2(1 + 2/d) × :attr:`lambda1_se`."""
        return theory.dtilde_from_lyapunov(self.lambda1_se, self.dim)

    def fitted_density(self, lam: Tensor) -> Tensor:
        r"""The fitted law of λ₁(t), :math:`\sqrt{tS''/2π}\, e^{−t S''(λ − \bar λ_1)^2/2}`."""
        rate = self.time * self.curvature
        return math.sqrt(rate / (2 * math.pi)) * torch.exp(-rate * (lam - self.lambda1) ** 2 / 2)

    @classmethod
    def from_exponents(cls, exponents: Tensor, time: float) -> LyapunovEstimate:
        """The estimate from sampled exponents λ_i(t), [samples, d], by :func:`fit_cramer` of λ₁."""
        lam, lam_se, curvature, curvature_se = fit_cramer(exponents[:, 0], time)
        return cls(time, exponents.shape[1], exponents, lam, lam_se, curvature, curvature_se)

    def _equivalent_bk(self, phi: float) -> tuple[float, float]:
        r"""The gain and D of the white BK flow whose stationary law (eq. P-sw) has this
        flow's tail and diffusive scale: :math:`D' = 1/((d−1)S''_1)` (so its S'' is
        this one) and :math:`φ' = φ − \bar λ_1 + d/(2S''_1)` (so its φ' − λ̄'₁ is φ − λ̄₁).
        On white BK itself, :math:`(φ', D') = (φ, D)`."""
        return phi - self.lambda1 + self.dim / (2 * self.curvature), 1 / ((self.dim - 1) * self.curvature)

    def separation_tail_exponent(self, phi: float) -> float:
        r"""α of the stationary law of |s| under the gain φ, :math:`P(|s|) ∝ |s|^{−α}` for
        :math:`|s| ≫ s_d`: eq. (s_dist), :math:`α = 1 + 2(φ − \bar λ_1) S''_1(\bar λ_1)`."""
        phi_bk, D_bk = self._equivalent_bk(phi)
        return theory.stationary_tail_exponent(phi_bk, D_bk, self.dim) - (self.dim - 1)

    def separation_pdf(self, s: Tensor, phi: float, kappa: float) -> Tensor:
        r"""Density of |s| under the gain φ: eq. (s_dist)'s tail joined to the diffusive
        core :math:`s_d^2 = κ S''_1` as in eq. (P-sw), :math:`∝ s^{d−1}(1 + s^2/s_d^2)^{−q}`,
        :math:`q = d/2 + (φ − \bar λ_1) S''_1`, normalised (the radial law of the
        equivalent white BK flow, :func:`pirl.physics.theory.radial_pdf`). ``kappa`` is
        the separation's diffusivity (2κ on ABC, where both particles diffuse). Needs
        :math:`φ − \bar λ_1 > 1/S''_1` (a finite second moment)."""
        phi_bk, D_bk = self._equivalent_bk(phi)
        return theory.radial_pdf(s, phi_bk, D_bk, kappa, self.dim)

    def summary(self) -> dict[str, float]:
        """The scalar results, for logs and the cache."""
        return {
            "time": self.time,
            "samples": self.exponents.shape[0],
            "lambda1": self.lambda1,
            "lambda1_se": self.lambda1_se,
            "curvature": self.curvature,
            "curvature_se": self.curvature_se,
            "dtilde": self.dtilde,
            "dtilde_se": self.dtilde_se,
        }


def _random_frames(n: int, d: int, generator: torch.Generator, device) -> Tensor:
    """``n`` Haar-random orthonormal frames, component-first [d, d, n]."""
    Q, R = torch.linalg.qr(float64_normals((n, d, d), generator, device))
    Q = Q * R.diagonal(dim1=-2, dim2=-1).sign().unsqueeze(-2)
    return Q.permute(1, 2, 0).contiguous()


def _reorthonormalise(W: Tensor) -> tuple[Tensor, Tensor]:
    """QR of component-first frames [d, d, n]: the orthonormal Q and ln|R_ii|, [d, n]."""
    Q, R = torch.linalg.qr(W.permute(2, 0, 1))
    return Q.permute(1, 2, 0).contiguous(), R.diagonal(dim1=-2, dim2=-1).abs().log().T


@contextmanager
def _one_cpu_thread():
    """Run torch's CPU ops on one thread, then restore the setting. The tangent
    dynamics is thousands of small ops: a second intra-op thread gains little and,
    on a busy machine, stalls each op (10× slower measured on a shared 2-core box)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def tangent_exponents(
    flow: str | FlowConfig | Flow,
    samples: int,
    *,
    seed: int,
    time: float | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    r"""Finite-time Lyapunov exponents :math:`λ_i(t) = t^{−1}\sum \ln|R_{ii}|` of
    ``samples`` independent paths, [samples, d] in Gram–Schmidt order, computed in
    float64 by the tangent dynamics :math:`W ← (I + ∫_{dt}∇v)\,W`, on one CPU thread.

    Args:
        flow: a flow name, config or built flow (the control settings are ignored), whose
            :meth:`~pirl.physics.flows.base.Flow.tangent_increments` give ∫∇v dt per substep.
        samples: number of paths.
        seed: seed of the generator that draws the starts and the noise.
        time: t, a positive multiple of the flow's dt (default: the horizon T).
        device: where to compute.
    """
    flow = flow if isinstance(flow, Flow) else make_flow(flow)
    cfg = flow.config
    check_int("samples", samples, low=2)
    time = cfg.horizon if time is None else check_real("time", time, low=cfg.dt, high=1e6)
    n_substeps = round(time / cfg.dt)
    if abs(n_substeps * cfg.dt - time) > 1e-9 * time:
        raise ValueError(f"time must be a multiple of flow.dt={cfg.dt!r}, got {time!r}")
    every = max(1, round(REORTHONORMALISATION_TIME / cfg.dt))
    generator = torch.Generator(device=device if device is not None else "cpu").manual_seed(seed)
    with _one_cpu_thread():
        W = _random_frames(samples, flow.dim, generator, device)
        log_growth = torch.zeros((flow.dim, samples), device=device, dtype=torch.float64)
        path = flow.tangent_increments(samples, generator, device)
        for j in range(1, n_substeps + 1):
            dA = next(path)
            W = W + sum(dA[:, k].unsqueeze(1) * W[k].unsqueeze(0) for k in range(flow.dim))
            if j % every == 0 or j == n_substeps:
                W, log_r = _reorthonormalise(W)
                log_growth += log_r
    return (log_growth / time).T


def fit_cramer(lambda1: Tensor, time: float) -> tuple[float, float, float, float]:
    r"""Fit the Cramér function of samples of λ₁(t) near its minimum.

    The histogram of the samples within ``FIT_HALF_WIDTH`` robust standard deviations
    (IQR/1.349) of the median is fitted, by Poisson maximum likelihood, with
    :math:`\ln E[n_i] = c − t S''(λ_i − \bar λ)^2/2`, i.e. :math:`S(λ) ≈ S''(λ − \bar λ)^2/2`.

    Returns:
        :math:`\bar λ`, its standard error, :math:`S''(\bar λ)` and its standard error
        (from the inverse Fisher information and the delta method).
    """
    check_real("time", time, low=0.0, low_open=True)
    x = lambda1.detach().to(torch.float64).flatten().cpu()
    if x.numel() < 100 or not torch.isfinite(x).all():
        raise ValueError(f"lambda1 must hold at least 100 finite samples, got {x.numel()}")
    center = x.median().item()
    q25, q75 = torch.quantile(x, torch.tensor([0.25, 0.75], dtype=torch.float64)).tolist()
    width = (q75 - q25) / 1.349
    if not width > 0:
        raise ValueError("lambda1 has no spread: the flow does not stretch (is it chaotic, D > 0?)")
    edges = torch.linspace(-FIT_HALF_WIDTH, FIT_HALF_WIDTH, FIT_BINS + 1, dtype=torch.float64)
    u = (x - center) / width
    counts = torch.histogram(u[u.abs() <= FIT_HALF_WIDTH], bins=edges).hist
    mid = (edges[1:] + edges[:-1]) / 2
    X = torch.stack((torch.ones_like(mid), mid, mid * mid), dim=1)
    coef = torch.tensor([math.log(counts.max().item()), 0.0, -0.5], dtype=torch.float64)
    for _ in range(100):
        mu = torch.exp(X @ coef)
        information = X.T @ (mu.unsqueeze(1) * X)
        step = torch.linalg.solve(information, X.T @ (counts - mu))
        coef = coef + step
        if step.abs().max() < 1e-12:
            break
    else:
        raise RuntimeError("the Poisson fit of the Cramér function did not converge")
    covariance = torch.linalg.inv(X.T @ (torch.exp(X @ coef).unsqueeze(1) * X))
    _, a1, a2 = coef.tolist()
    if not a2 < 0:
        raise RuntimeError("the fitted Cramér function is not convex near its minimum")
    # vertex u* = −a1/(2 a2) and S'' = −2 a2/(t w²); gradients for the delta method
    vertex_grad = torch.tensor([0.0, -1 / (2 * a2), a1 / (2 * a2 * a2)], dtype=torch.float64)
    lam = center + width * (-a1 / (2 * a2))
    lam_se = width * math.sqrt(vertex_grad @ covariance @ vertex_grad)
    curvature = -2 * a2 / (time * width * width)
    curvature_se = 2 * math.sqrt(covariance[2, 2].item()) / (time * width * width)
    return lam, lam_se, curvature, curvature_se


def estimate_lyapunov(
    flow: str | FlowConfig | Flow,
    *,
    seed: int,
    samples: int = 10_000,
    time: float | None = None,
    device: torch.device | str | None = None,
) -> LyapunovEstimate:
    """The finite-time Lyapunov exponents of ``flow`` at ``time`` (default T) from
    ``samples`` paths (:func:`tangent_exponents`) and the Cramér fit of λ₁ (:func:`fit_cramer`)."""
    flow = flow if isinstance(flow, Flow) else make_flow(flow)
    time = flow.config.horizon if time is None else time
    exponents = tangent_exponents(flow, samples, seed=seed, time=time, device=device).cpu()
    return LyapunovEstimate.from_exponents(exponents, time)


#: The estimates this process has made, by :func:`estimate_dtilde`'s cache key: the jobs
#: of a population (or any caller) with one flow and seed estimate D̃ once.
_ESTIMATES: dict[str, dict[str, float]] = {}


def estimate_dtilde(
    flow: str | FlowConfig,
    *,
    seed: int,
    samples: int = 10_000,
    cache_dir: str | Path | None = None,
) -> float:
    r""":math:`\tilde D = 2\bar λ_1(1 + 2/d)` of ``flow`` from :func:`estimate_lyapunov` at t = T.

    With ``cache_dir`` the result is stored there as ``dtilde-<hash>.json`` (the hash
    covers the flow parameters, ``seed`` and ``samples``) with λ̄₁, S'' and their
    standard errors, and read back by later calls with the same arguments; within one
    process an estimate is made once per flow, seed and ``samples``.
    """
    config = make_flow(flow).config if isinstance(flow, str) else flow.validate()
    key = json.dumps({"flow": dataclasses.asdict(config), "seed": seed, "samples": samples}, sort_keys=True)
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"dtilde-{hashlib.sha256(key.encode()).hexdigest()[:16]}.json"
        if path.is_file():
            cached = json.loads(path.read_text())
            logger.info(
                "flow %s: D̃ = %.4f ± %.4f read from %s", config.name, cached["dtilde"], cached["dtilde_se"], path
            )
            return cached["dtilde"]
    result = _ESTIMATES.get(key)
    if result is None:
        estimate = estimate_lyapunov(config, seed=seed, samples=samples)
        result = _ESTIMATES[key] = estimate.summary()
        logger.info(
            "flow %s: λ̄₁(T=%g) = %.4f ± %.4f, S'' = %.3f ± %.3f, D̃ = %.4f ± %.4f",
            config.name,
            estimate.time,
            estimate.lambda1,
            estimate.lambda1_se,
            estimate.curvature,
            estimate.curvature_se,
            estimate.dtilde,
            estimate.dtilde_se,
        )
    if path is not None:
        write_json(path, {"key": json.loads(key), **result})
    return result["dtilde"]
