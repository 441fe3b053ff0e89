"""PhysicistValue: the module contract, and Monte-Carlo returns against it (Fig. return_val)."""

import logging
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives.value.functional import reward2go

from pirl import PhysicistValue, SwimmerEnv, flow_config
from pirl.modules import prescribed_control
from pirl.physics import theory

logger = logging.getLogger(__name__)

BK = flow_config("bk")
KWARGS = dict(beta=0.1, kappa=0.001, nu=0.99, horizon=10.0, delta=0.05, d=2, dtilde=0.4)


def _batch(shape, d=2, extra=0, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn((*shape, d + extra), generator=g, dtype=torch.float64)
    time = torch.randint(0, 201, (*shape, 1), generator=g).double() * 0.05
    return TensorDict({"observation": obs, "time": time}, batch_size=shape)


def test_from_config_defaults_to_phi_star_and_the_flow_dtilde():
    value = PhysicistValue.from_config(BK)
    assert value.dtilde == pytest.approx(0.4)
    assert value.phi == pytest.approx(theory.optimal_gain(0.4, 0.1))
    assert value.phi == pytest.approx(0.574, abs=5e-4)
    assert value.gamma == pytest.approx(math.exp(-0.99 * 0.05))
    abc = PhysicistValue.from_config(flow_config("abc"), phi=1.1)
    assert (abc.phi, abc.dtilde, abc.module.d) == (pytest.approx(1.1), pytest.approx(1.0), 3)
    assert PhysicistValue.from_config(BK, dtilde=0.3).phi == pytest.approx(theory.optimal_gain(0.3, 0.1))


def test_no_trainable_parameters_only_buffers():
    value = PhysicistValue.from_config(BK)
    assert list(value.parameters()) == []
    assert {name.split(".")[-1] for name, _ in value.named_buffers()} == {
        "phi",
        "beta",
        "kappa",
        "nu",
        "horizon",
        "dtilde",
    }


@pytest.mark.parametrize("shape", [(7,), (3, 5), (2, 3, 4), ()])
def test_value_equals_the_closed_form_for_any_batch_shape(shape):
    value = PhysicistValue(0.7, dtype=torch.float64, **KWARGS)
    td = _batch(shape, extra=2)  # extra components (e.g. a relative velocity) are ignored
    out = value(td.clone())["state_value"]
    assert out.shape == (*shape, 1) and out.dtype == torch.float64
    s2 = td["observation"][..., :2].square().sum(-1, keepdim=True)
    expected = theory.value(10.0 - td["time"], s2, 0.7, 0.1, 0.001, 0.99, 0.4, 2)
    torch.testing.assert_close(out, expected, rtol=1e-14, atol=0)


def test_zero_at_and_past_the_horizon():
    value = PhysicistValue(0.7, dtype=torch.float64, **KWARGS)
    td = _batch((4,))
    td["time"] = torch.tensor([[10.0], [10.5], [10.0], [12.0]], dtype=torch.float64)
    assert (value(td)["state_value"] == 0).all()


def test_follows_the_module_dtype():
    value = PhysicistValue.from_config(BK)
    td = _batch((6,))
    assert value(td.clone())["state_value"].dtype == torch.float32
    value = value.to(torch.float64)
    assert value.module.phi.dtype == torch.float64
    out = value(td.float())["state_value"]
    assert out.dtype == torch.float64
    exact = PhysicistValue.from_config(BK, dtype=torch.float64)(td.clone())["state_value"]
    torch.testing.assert_close(out, exact, rtol=1e-6, atol=0)


def test_keys_are_configurable():
    value = PhysicistValue.from_config(BK, in_keys=[("agent", "obs"), "clock"], out_keys=[("agent", "value")])
    td = _batch((5,))
    td2 = TensorDict({("agent", "obs"): td["observation"].float(), "clock": td["time"].float()}, batch_size=[5])
    expected = PhysicistValue.from_config(BK)(td.float())["state_value"]
    torch.testing.assert_close(value(td2)["agent", "value"], expected, rtol=0, atol=0)
    assert value.in_keys == [("agent", "obs"), "clock"] and value.out_keys == [("agent", "value")]


@pytest.mark.parametrize(
    "change, name",
    [
        ({"phi": 0.2}, "phi"),
        ({"phi": 0.1}, "phi"),
        ({"phi": -1.0}, "phi"),
        ({"beta": -0.1}, "beta"),
        ({"kappa": -1e-3}, "kappa"),
        ({"nu": -0.5}, "nu"),
        ({"d": 1}, "d"),
        ({"d": 4}, "d"),
        ({"horizon": 0.0}, "horizon"),
        ({"delta": 0.0}, "delta"),
        ({"dtilde": -0.1}, "dtilde"),
    ],
)
def test_bad_parameters_fail_at_construction_naming_them(change, name):
    kwargs = {"phi": 0.7, **KWARGS, **change}
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        PhysicistValue(kwargs.pop("phi"), **kwargs)


def test_regime_error_names_phi_dtilde_and_the_bound():
    with pytest.raises(ValueError, match=r"2\*phi > dtilde \(phi > 0\.5\).*phi=0\.4 with dtilde=1\.0"):
        PhysicistValue.from_config(flow_config("abc"), phi=0.4)


def test_observation_too_short_is_an_error():
    value = PhysicistValue.from_config(flow_config("abc"), phi=1.1)
    with pytest.raises(ValueError, match="3-dimensional separation"):
        value(_batch((2,), d=2).float())


# ---------------------------------------------------------------- Monte Carlo
STEPS = [10, 50, 90, 130, 170]  # time slices k: each path gives one state per slice
BINS_PER_STEP = 5  # |s| quantile bins per slice
PATHS = 8192
Z = 4.0


def _return_to_go_bins(flow: str, phi: float, dtilde: float | None = None, seed: int = 0):
    """Roll out prescribed control, bin the states by (t_k, |s|), and return per bin the
    mean discounted return-to-go G, the mean physicist value V and the standard error
    of the mean of G − V (paths are independent, one state per path and slice)."""
    cfg = flow_config(flow)
    env = SwimmerEnv(cfg, num_envs=PATHS, seed=seed)
    with torch.no_grad():
        td = env.rollout(cfg.n_steps, prescribed_control(cfg, phi))
    assert td.shape == (PATHS, cfg.n_steps) and not td["next", "terminated"].any()
    G = reward2go(td["next", "reward"].double(), td["next", "done"], cfg.gamma, time_dim=-2)[:, STEPS, 0]
    states = td[:, STEPS].select("observation", "time").double()
    physicist = PhysicistValue.from_config(cfg, phi=phi, dtilde=dtilde, dtype=torch.float64)
    V = physicist(states)["state_value"][..., 0]
    s = states["observation"][..., : cfg.dim].norm(dim=-1)
    rows = []
    for i, k in enumerate(STEPS):
        edges = torch.quantile(s[:, i], torch.linspace(0, 1, BINS_PER_STEP + 1, dtype=torch.float64))
        which = torch.bucketize(s[:, i].contiguous(), edges[1:-1])
        for b in range(BINS_PER_STEP):
            mask = which == b
            diff = G[mask, i] - V[mask, i]
            rows.append(
                {
                    "k": k,
                    "s": s[mask, i].mean().item(),
                    "G": G[mask, i].mean().item(),
                    "V": V[mask, i].mean().item(),
                    "se": diff.std().item() / math.sqrt(mask.sum().item()),
                    "n": int(mask.sum()),
                }
            )
    return rows


def test_monte_carlo_return_matches_the_physicist_on_white_bk():
    """Fig. return_val (a, c, e): exact on white BK, so every bin agrees within 4 SE."""
    rows = _return_to_go_bins("bk", 0.574)
    assert len(rows) >= 20 and min(r["n"] for r in rows) >= PATHS // BINS_PER_STEP - 1
    for r in rows:
        z = (r["G"] - r["V"]) / r["se"]
        logger.info("bk k=%d |s|=%.4f G=%.6f V=%.6f SE=%.1e z=%+.2f", r["k"], r["s"], r["G"], r["V"], r["se"], z)
        assert abs(r["G"] - r["V"]) < Z * r["se"], r


@pytest.mark.parametrize("flow, phi", [("bk_colored", 0.574), ("abc", 1.1)])
def test_monte_carlo_discrepancy_on_the_other_flows_is_reported(flow, phi, record_property):
    """Fig. return_val (f): the physicist is an approximation here; the relative
    discrepancy (G − V)/|V| per bin is reported (``-o log_cli=true``), not asserted."""
    rows = _return_to_go_bins(flow, phi)
    assert len(rows) >= 20 and all(r["se"] > 0 and math.isfinite(r["G"]) for r in rows)
    relative = [(r["G"] - r["V"]) / abs(r["V"]) for r in rows]
    mean = sum(relative) / len(relative)
    worst = max(relative, key=abs)
    record_property(f"{flow}_relative_discrepancy", relative)
    logger.info("%s φ=%g: (G − V)/|V| mean %+.3f, largest %+.3f over %d bins", flow, phi, mean, worst, len(rows))
