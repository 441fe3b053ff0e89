"""Finite-time Lyapunov exponents by tangent dynamics, the Cramér fit and the D̃ they imply."""

import json
import math

import pytest
import torch

from pirl import flow_config
from pirl.physics import lyapunov, theory
from pirl.physics.flows import FLOWS, make_flow
from pirl.physics.flows.advected import AdvectedPair

Z = 4.0


@pytest.mark.parametrize("name", [name for name, flow in FLOWS.items() if issubclass(flow, AdvectedPair)])
def test_velocity_gradient_is_the_jacobian_of_the_velocity(name):
    flow = make_flow(name)
    d = flow.dim
    x = (torch.rand(d, 6, dtype=torch.float64) * 2 - 1) * math.pi
    grad = flow.velocity_gradient(x, scale=0.3)
    assert grad.shape == (d, d, 6)
    for n in range(6):
        jacobian = torch.autograd.functional.jacobian(
            lambda p: flow.velocity(p.unsqueeze(-1), 0.3).squeeze(-1), x[:, n]
        )
        torch.testing.assert_close(grad[..., n], jacobian, rtol=1e-14, atol=1e-15)
    assert grad.diagonal(dim1=0, dim2=1).sum(-1).abs().max() < 1e-15  # traceless: incompressible


@pytest.mark.parametrize("d, samples", [(2, 4000), (3, 1500)])
def test_white_bk_recovers_the_exact_lyapunov_statistics(d, samples):
    """λ̄₁ = d(d−1)D/2 and S''₁ = 1/((d−1)D) (and D̃ = D(d+2)(d−1)), each within 4 of
    the estimator's own standard errors; the whole spectrum D d(d − 2i + 1)/2 too."""
    cfg = flow_config("bk", dim=d)
    estimate = lyapunov.estimate_lyapunov(cfg, seed=0, samples=samples)
    lam, curvature = theory.lyapunov_bk(cfg.D, d)
    assert estimate.time == cfg.horizon and estimate.exponents.shape == (samples, d)
    assert abs(estimate.lambda1 - lam) < Z * estimate.lambda1_se
    assert abs(estimate.curvature - curvature) < Z * estimate.curvature_se
    assert abs(estimate.dtilde - theory.dtilde(cfg.D, d)) < Z * estimate.dtilde_se
    spectrum = torch.tensor([cfg.D * d * (d - 2 * i + 1) / 2 for i in range(1, d + 1)], dtype=torch.float64)
    mean = estimate.exponents.mean(0)
    se = estimate.exponents.std(0) / math.sqrt(samples)
    assert ((mean - spectrum).abs() < Z * se).all(), (mean, spectrum, se)


@pytest.mark.parametrize("name", [name for name in FLOWS if name != "bk"])
def test_the_other_flows_stretch_pairs_with_an_ordered_spectrum(name):
    """Every flow but white BK (whose exact statistics are tested above): λ̄₁(T) > 0, the
    Gram–Schmidt spectrum in order, D̃ = 2λ̄₁(1 + 2/d)."""
    estimate = lyapunov.estimate_lyapunov(name, seed=1, samples=1000)
    assert estimate.lambda1 > Z * estimate.lambda1_se
    mean = estimate.exponents.mean(0)
    assert (mean[:-1] > mean[1:]).all()
    assert estimate.dtilde == pytest.approx(2 * estimate.lambda1 * (1 + 2 / estimate.dim))


def test_fit_cramer_standard_errors_are_calibrated():
    """On Gaussian samples λ ~ N(μ, 1/(tS'')) the fit is unbiased and its z-scores have unit spread."""
    t, mu, curvature, n, repeats = 10.0, 0.15, 8.0, 2000, 200
    g = torch.Generator().manual_seed(0)
    z_lam, z_curv = [], []
    for _ in range(repeats):
        x = mu + torch.randn(n, generator=g, dtype=torch.float64) / math.sqrt(t * curvature)
        lam, lam_se, c, c_se = lyapunov.fit_cramer(x, t)
        z_lam.append((lam - mu) / lam_se)
        z_curv.append((c - curvature) / c_se)
    for z in (torch.tensor(z_lam), torch.tensor(z_curv)):
        assert abs(z.mean()) < Z / math.sqrt(repeats)
        assert abs(z.std() - 1) < Z / math.sqrt(2 * repeats)


def test_estimate_dtilde_caches_in_the_run_directory_and_the_process(tmp_path, monkeypatch):
    monkeypatch.setattr(lyapunov, "_ESTIMATES", {})
    cfg = flow_config("bk")
    first = lyapunov.estimate_dtilde(cfg, seed=3, samples=500, cache_dir=tmp_path)
    (path,) = tmp_path.glob("dtilde-*.json")
    stored = json.loads(path.read_text())
    assert stored["dtilde"] == first and stored["key"]["seed"] == 3 and stored["lambda1_se"] > 0

    def not_again(*args, **kwargs):
        raise AssertionError("recomputed despite the cache")

    monkeypatch.setattr(lyapunov, "estimate_lyapunov", not_again)
    assert lyapunov.estimate_dtilde(cfg, seed=3, samples=500, cache_dir=tmp_path) == first
    # another run directory of the same process: the estimate is written there, not redone
    assert lyapunov.estimate_dtilde(cfg, seed=3, samples=500, cache_dir=tmp_path / "other") == first
    assert json.loads(next((tmp_path / "other").glob("dtilde-*.json")).read_text())["dtilde"] == first
    with pytest.raises(AssertionError, match="recomputed"):
        lyapunov.estimate_dtilde(cfg, seed=4, samples=500, cache_dir=tmp_path)


def test_bad_arguments_are_value_errors():
    with pytest.raises(ValueError, match="samples"):
        lyapunov.tangent_exponents("bk", 1, seed=0)
    with pytest.raises(ValueError, match=r"time must be a multiple of flow\.dt"):
        lyapunov.tangent_exponents("bk", 10, seed=0, time=0.0123)
    with pytest.raises(ValueError, match="at least 100"):
        lyapunov.fit_cramer(torch.zeros(10), 1.0)
    with pytest.raises(ValueError, match="no spread"):
        lyapunov.fit_cramer(torch.zeros(1000), 1.0)
    with pytest.raises(ValueError, match="time"):
        lyapunov.fit_cramer(torch.randn(1000), 0.0)
