"""PhysicistValue: the module contract, and Monte-Carlo returns against it (Fig. return_val)."""

import logging
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, DoubleToFloat, ObservationNorm, StepCounter, TransformedEnv
from torchrl.objectives.value import GAE, TD0Estimator
from torchrl.objectives.value.functional import reward2go

from pirl import PhysicistValue, SwimmerEnv, flow_config
from pirl.modules import prescribed_control
from pirl.physics import theory

logger = logging.getLogger(__name__)

BK = flow_config("bk")
WITH_VELOCITY = ["separation", "relative_velocity"]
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


def _reference_value(tau, s2, phi, beta, kappa, nu, dtilde, d, steps):
    """−J(τ), J = ∫₀^τ e^{−νu}(β+φ²) m(u) du with dm/du = (D̃ − 2φ) m + dκ, m(0) = |s|², by
    classical RK4 on the pair (m, J) in u = τx, x ∈ [0, 1], ``steps`` steps (float64
    numpy arrays of any shape): an integration independent of the closed form."""
    weight = beta + phi * phi

    def rhs(x, m):
        return tau * ((dtilde - 2 * phi) * m + d * kappa), tau * np.exp(-nu * tau * x) * weight * m

    m, J, h = s2, np.zeros_like(s2), 1.0 / steps
    for k in range(steps):
        x = k * h
        dm1, dJ1 = rhs(x, m)
        dm2, dJ2 = rhs(x + h / 2, m + h / 2 * dm1)
        dm3, dJ3 = rhs(x + h / 2, m + h / 2 * dm2)
        dm4, dJ4 = rhs(x + h, m + h * dm3)
        m = m + h / 6 * (dm1 + 2 * dm2 + 2 * dm3 + dm4)
        J = J + h / 6 * (dJ1 + 2 * dJ2 + 2 * dJ3 + dJ4)
    return -J


RK4_STEPS = 500


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(
    "shape, phi, d, dtilde",
    [
        ((), 0.7, 2, 0.4),
        ((7,), 0.7, 2, 0.4),
        ((3, 5), 0.7, 2, 0.4),
        ((2, 3, 4), 0.7, 2, 0.4),
        ((7,), 1.1, 3, 1.0),
        ((3, 5), [0.3, 0.5, 0.7, 1.0, 1.5], 2, 0.4),  # one gain per trailing batch element
    ],
)
def test_value_matches_the_integrated_second_moment_ode(shape, phi, d, dtilde, dtype):
    """V_φ against −∫₀^τ e^{−νu}(β+φ²) E|s(u)|² du, the ODE of E|s|² integrated by RK4 with
    Richardson's estimate of its error; t runs over k Δ including 0 and exactly T."""
    kwargs = {**KWARGS, "d": d, "dtilde": dtilde}
    value = PhysicistValue(phi, dtype=dtype, **kwargs)
    td = _batch(shape, d=d).to(dtype)
    flat = td["time"].view(-1)
    flat[0] = 0.0
    flat[-1] = kwargs["horizon"] if flat.numel() > 1 else 0.0
    out = value(td.clone())["state_value"]
    assert out.shape == (*shape, 1) and out.dtype == dtype
    # the reference takes the parameters as the module's buffers hold them (rounded to
    # dtype) and the inputs exactly, so that only the output's rounding is dtype's
    p = {name: getattr(value.module, name).double().numpy() for name in ("phi", "beta", "kappa", "nu", "dtilde")}
    tau = (value.module.horizon.double() - td["time"].double()).numpy()
    s2 = td["observation"].double().square().sum(-1, keepdim=True).numpy()
    coarse, fine = (_reference_value(tau, s2, d=d, steps=n, **p) for n in (RK4_STEPS, 2 * RK4_STEPS))
    reference = fine + (fine - coarse) / 15  # Richardson: the error of ``fine`` is ≈ (fine − coarse)/15
    eps64, eps = torch.finfo(torch.float64).eps, torch.finfo(dtype).eps
    # truncation (bounded by the estimate of the unextrapolated value) + RK4's rounding
    # over its 2n steps + the output's rounding to dtype
    tolerance = np.abs(fine - coarse) / 15 + (2 * RK4_STEPS * eps64 + eps) * np.abs(reference)
    error = np.abs(out.double().numpy() - reference)
    assert (error <= tolerance).all(), (error.max(), tolerance[error > tolerance])
    if flat.numel() > 1:
        assert out.view(-1)[-1] == 0  # t = T


def test_separation_slice_selects_the_separation_in_a_wider_observation():
    layout = PhysicistValue(0.7, separation_slice=slice(2, 4), observation_width=5, dtype=torch.float64, **KWARGS)
    plain = PhysicistValue(0.7, dtype=torch.float64, **KWARGS)
    td = _batch((6,), extra=3)
    expected = plain(td.clone().set("observation", td["observation"][..., 2:4]))["state_value"]
    torch.testing.assert_close(layout(td)["state_value"], expected, rtol=0, atol=0)
    assert layout.observation_width == 5 and layout.separation_slice == slice(2, 4)


def test_from_config_reads_the_layout_of_flow_observe():
    flow = flow_config("abc", observe=WITH_VELOCITY)
    value = PhysicistValue.from_config(flow, phi=1.1, dtype=torch.float64)
    assert (value.observation_width, value.separation_slice) == (6, slice(0, 3))
    td = SwimmerEnv(flow, num_envs=5, seed=0).reset().double()
    separation_only = PhysicistValue.from_config("abc", phi=1.1, dtype=torch.float64)
    expected = separation_only(td.clone().set("observation", td["observation"][..., :3]))["state_value"]
    torch.testing.assert_close(value(td)["state_value"], expected, rtol=0, atol=0)


def test_zero_at_the_horizon_and_at_its_float32_rounding():
    value = PhysicistValue(0.7, **KWARGS)
    td = _batch((2,)).float()
    td["time"] = torch.tensor([[10.0], [10.0]]).nextafter(torch.tensor([[10.0], [11.0]]))
    assert td["time"][0] == 10.0 and td["time"][1] > 10.0  # T, and one float32 ulp past it
    assert (value(td)["state_value"] == 0).all()
    # a horizon whose float32 k Δ rounds above T: the env's last times pass unchanged
    flow = flow_config("bk", horizon=7.3)
    env = SwimmerEnv(flow, num_envs=3, seed=0)
    rollout = env.rollout(flow.n_steps, prescribed_control(flow, 0.7))
    assert (rollout["next", "time"][:, -1].double() > 7.3).all()
    assert (PhysicistValue.from_config(flow)(rollout["next"])["state_value"][:, -1] == 0).all()


@pytest.mark.device
def test_estimators_evaluate_episode_ends_at_t_equal_T_under_vmap(device):
    """TorchRL's TD(0) calls the critic under vmap on (s_k, s_{k+1}); s_{k+1} at the
    episode's end has t = T and value 0, so the advantage there is r − V(s_k); a time
    past T is refused there too (on ``device``: its input checks read the device's values)."""
    flow = BK
    env = SwimmerEnv(flow, num_envs=4, seed=0, device=device)
    rollout = env.rollout(flow.n_steps, prescribed_control(flow, 0.574).to(device))
    assert (rollout["next", "time"][:, -1] == flow.horizon).all()
    value = PhysicistValue.from_env(env)
    out = TD0Estimator(gamma=value.gamma, value_network=value)(rollout.clone())
    assert (out["next", "state_value"][:, -1] == 0).all()
    torch.testing.assert_close(out["advantage"][:, -1], rollout["next", "reward"][:, -1] - out["state_value"][:, -1])
    rollout["next", "time"][1, 5] = 10.5
    with pytest.raises(ValueError, match=r"'time' must be in \[0, T\].*10\.5"):
        TD0Estimator(gamma=value.gamma, value_network=value)(rollout)


def _observation_norm_in_place():
    return TransformedEnv(SwimmerEnv("bk", num_envs=3), ObservationNorm(loc=0.0, scale=2.0, in_keys=["observation"]))


def _value_of(td: TensorDict, **kwargs) -> None:
    PhysicistValue(0.7, **{**KWARGS, **kwargs})(td)


BAD_INPUTS = {
    # id: (the call, the message it must give: the key and what is wrong)
    "time without its trailing dimension": (
        lambda: _value_of(TensorDict(observation=torch.ones(5, 2), time=torch.zeros(5), batch_size=[5])),
        r"'time' must have shape \[5, 1\].*got \[5\]",
    ),
    "time of another batch shape": (
        lambda: _value_of(TensorDict(observation=torch.ones(5, 2), time=torch.zeros(1, 1))),
        r"'time' must have shape \[5, 1\].*got \[1, 1\]",
    ),
    "negative time": (
        lambda: _value_of(_batch((4,)).set("time", torch.full((4, 1), -0.05, dtype=torch.float64))),
        r"'time' must be in \[0, T\].*-0\.05.*4 of 4 entries before 0",
    ),
    "time past the horizon": (
        lambda: _value_of(_batch((4,)).set("time", torch.full((4, 1), 10.05, dtype=torch.float64))),
        r"'time' must be in \[0, T\] with T = 10.*10\.05.*past T",
    ),
    "NaN time": (
        lambda: _value_of(_batch((4,)).set("time", torch.full((4, 1), math.nan, dtype=torch.float64))),
        r"'time' must be finite, got 4 non-finite",
    ),
    "infinite time": (
        lambda: _value_of(_batch((4,)).set("time", torch.full((4, 1), -math.inf, dtype=torch.float64))),
        r"'time' must be finite, got 4 non-finite",
    ),
    "NaN observation": (
        lambda: _value_of(_batch((4,)).set("observation", torch.full((4, 2), math.nan, dtype=torch.float64))),
        r"'observation' must be finite, got 8 non-finite of 8 entries \(first: nan\)",
    ),
    "NaN in the observation beyond the separation": (
        lambda: PhysicistValue.from_config(flow_config("abc", observe=WITH_VELOCITY), phi=1.1)(
            TensorDict(observation=torch.ones(2, 6).index_fill(1, torch.tensor([4]), math.inf), time=torch.zeros(2, 1))
        ),
        r"'observation' must be finite, got 2 non-finite of 12 entries \(first: inf\)",
    ),
    "observation wider than the separation": (
        lambda: _value_of(_batch((4,), extra=2)),
        r"'observation' must have shape \[\.\.\., 2\].*got \[4, 4\]",
    ),
    "observation narrower than the separation": (
        lambda: PhysicistValue.from_config("abc", phi=1.1)(_batch((2,), d=2).float()),
        r"'observation' must have shape \[\.\.\., 3\].*got \[2, 2\]",
    ),
    "observation of the wrong layout width": (
        lambda: PhysicistValue.from_config(flow_config("bk", observe=["separation", "relative_velocity"]))(
            _batch((3,))
        ),
        r"'observation' must have shape \[\.\.\., 4\].*got \[3, 2\]",
    ),
    "a renamed time key": (
        lambda: _value_of(TensorDict(obs=torch.ones(3, 2), clock=torch.zeros(3)), in_keys=["obs", "clock"]),
        r"'clock' must have shape \[3, 1\] \(the batch shape of 'obs', then 1\), got \[3\]",
    ),
    "per-element gains that would broadcast one state to three values": (
        lambda: PhysicistValue.from_config(BK, [0.7, 0.8, 0.9])(
            TensorDict(observation=torch.ones(2), time=torch.zeros(1))
        ),
        r"phi of shape \[3\] \(one gain per batch element\) must broadcast with the batch shape \[\]",
    ),
    "from_config of a number": (lambda: PhysicistValue.from_config(3), r"\bflow must be a flow name.*got 3"),
    "from_config of a dict": (lambda: PhysicistValue.from_config({"name": "bk"}), r"\bflow must be a flow name"),
    "from_config of an unknown name": (lambda: PhysicistValue.from_config("abcd"), r"\bflow\.name must be one of"),
    "from_env of an in-place ObservationNorm": (
        lambda: PhysicistValue.from_env(_observation_norm_in_place()),
        r"ObservationNorm rewrites 'observation' in place.*raw separation: give the transform distinct out_keys",
    ),
    "from_env of a non-env": (lambda: PhysicistValue.from_env(BK), r"env must be a SwimmerEnv.*got BKConfig"),
}


@pytest.mark.parametrize("call, message", BAD_INPUTS.values(), ids=BAD_INPUTS.keys())
def test_bad_input_raises_naming_the_key(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_nothing_is_written_on_a_bad_input():
    td = _batch((4,)).set("time", torch.full((4, 1), 11.0, dtype=torch.float64))
    with pytest.raises(ValueError):
        PhysicistValue(0.7, **KWARGS)(td)
    assert td.get("state_value", None) is None


def test_from_env_reads_the_raw_separation_past_transforms_with_distinct_out_keys():
    norm = ObservationNorm(loc=1.0, scale=3.0, in_keys=["observation"], out_keys=["observation_norm"])
    env = TransformedEnv(SwimmerEnv("bk", num_envs=5, seed=0, dtype="float64"), Compose(norm, StepCounter()))
    value = PhysicistValue.from_env(env)
    assert value.module.phi.dtype == torch.float64  # the env's dtype
    td = env.reset()
    expected = PhysicistValue.from_config("bk", dtype=torch.float64)(td.exclude("observation_norm"))["state_value"]
    torch.testing.assert_close(value(td)["state_value"], expected, rtol=0, atol=0)
    cast = TransformedEnv(SwimmerEnv("bk", num_envs=5, seed=0, dtype="float64"), DoubleToFloat(in_keys=["observation"]))
    assert PhysicistValue.from_env(cast, phi=0.7).phi == pytest.approx(0.7)  # a dtype cast only rounds


def test_from_config_takes_a_flow_name_as_swimmer_env_does():
    by_name = PhysicistValue.from_config("abc", phi=1.1)
    by_config = PhysicistValue.from_config(flow_config("abc"), phi=1.1)
    assert by_name.state_dict().keys() == by_config.state_dict().keys()
    for key, buffer in by_name.state_dict().items():
        assert torch.equal(buffer, by_config.state_dict()[key]), key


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
        ({"phi": -1.0}, "phi"),
        ({"phi": float("nan")}, "phi"),
        ({"phi": [0.7, -0.1]}, r"phi\[1\] must be in \[0, inf\)"),
        ({"phi": 0.0, "nu": 0.0, "horizon": 1000.0, "delta": 0.05}, "phi: V_phi overflows"),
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
    with pytest.raises(ValueError, match=rf"\b{name}"):
        PhysicistValue(kwargs.pop("phi"), **kwargs)


def test_a_gain_below_the_stationary_bound_is_the_finite_horizon_closed_form():
    """2φ ≤ D̃ (the best constant gain of white BK's discounted objective, 0.135, lies
    there): V_φ is still the closed form, finite over the horizon."""
    value = PhysicistValue.from_config(flow_config("abc"), phi=0.4, dtype=torch.float64)
    td = TensorDict({"observation": torch.full((3, 3), 0.2, dtype=torch.float64), "time": torch.zeros(3, 1)}, [3])
    expected = theory.value(10.0, 0.12, 0.4, 0.1, 0.001, 0.99, 1.0, 3)
    torch.testing.assert_close(value(td)["state_value"], expected.expand(3, 1), rtol=1e-12, atol=0)


def test_the_gain_is_set_in_place_for_the_estimator_that_holds_the_module():
    """What ``baseline.track`` does after each update: the GAE built over the physicist
    values with the new gain; a bad gain is refused and leaves the old one."""
    value = PhysicistValue([[0.3], [0.6]], **KWARGS)  # one gain per env of a [env, time] batch
    gae = GAE(gamma=value.gamma, lmbda=1.0, value_network=value)
    batch = TensorDict(
        {
            "observation": torch.full((2, 4, 2), 0.3),
            "time": torch.arange(4.0).mul(0.05).expand(2, 4).unsqueeze(-1),
            "next": {
                "observation": torch.full((2, 4, 2), 0.3),
                "time": torch.arange(1.0, 5.0).mul(0.05).expand(2, 4).unsqueeze(-1),
                "reward": torch.zeros(2, 4, 1),
                "done": torch.zeros(2, 4, 1, dtype=torch.bool),
                "terminated": torch.zeros(2, 4, 1, dtype=torch.bool),
            },
        },
        [2, 4],
    )
    value.phi = torch.tensor([[1.5], [0.1]])
    fresh = PhysicistValue([[1.5], [0.1]], **KWARGS)
    torch.testing.assert_close(gae(batch.clone())["state_value"], fresh(batch.clone())["state_value"])
    for bad, match in (([[1.0], [-1.0]], r"phi\[1, 0\]"), ([1.0, 2.0], "shape"), (1.0, "shape")):
        with pytest.raises(ValueError, match=match):
            value.phi = bad
    torch.testing.assert_close(value.phi, torch.tensor([[1.5], [0.1]]))


def _closed_form(value: PhysicistValue, td: TensorDict) -> torch.Tensor:
    """V_φ of ``theory.value`` at the module's buffers (as the module holds them), in float64."""
    m = value.module
    tau = m.horizon.double() - td["time"].double()
    s2 = td["observation"].double().square().sum(-1, keepdim=True)
    phi, dtilde = m.phi.double(), m.dtilde.double()
    B = theory.value_coefficients_unchecked(tau, phi, m.beta.double(), m.kappa.double(), m.nu.double(), dtilde, m.d)
    return -(B[0] * s2 + B[1])


def _counting_closed_form(monkeypatch) -> list:
    """Count the module's closed-form evaluations (its table's builds and off-grid calls)."""
    calls = []
    original = type(PhysicistValue(0.5, **KWARGS).module).coefficients

    def counted(self, tau, phi, dtilde, kappa):
        calls.append(tuple(tau.shape))
        return original(self, tau, phi, dtilde, kappa)

    monkeypatch.setattr(type(PhysicistValue(0.5, **KWARGS).module), "coefficients", counted)
    return calls


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("phi", [0.7, [[0.3], [0.6], [0.3]]], ids=["one gain", "a gain per env"])
def test_grid_times_read_the_table_equal_to_the_closed_form(monkeypatch, dtype, phi):
    """Every time k Δ of the env's grid (k = 0…T/Δ, computed as the env computes it, in its
    dtype): the tabled value equals the closed form at that time to float64 rounding,
    then dtype's; the closed form runs once, for the table (one row per distinct gain),
    not per call."""
    calls = _counting_closed_form(monkeypatch)
    value = PhysicistValue(phi, dtype=dtype, **KWARGS)
    steps = torch.arange(201).expand(3, 201).unsqueeze(-1)
    g = torch.Generator().manual_seed(3)
    td = TensorDict({"observation": torch.randn(3, 201, 2, generator=g), "time": steps.to(dtype) * 0.05}, [3, 201])
    td = td.to(dtype)
    calls.clear()  # the constructor's check of the horizon values
    for _ in range(2):
        out = value(td.clone())["state_value"]
    assert calls == [(201,)]  # the table, built once
    expected = _closed_form(value, td)
    eps = torch.finfo(dtype).eps
    torch.testing.assert_close(out.double(), expected.to(dtype).double(), rtol=2 * eps, atol=0)
    assert (out[:, -1] == 0).all()  # t = T


def test_off_grid_times_get_the_closed_form(monkeypatch):
    """Times between grid points (and one differing from k Δ by one float64 ulp) take the
    closed form, each element its own way in a batch that mixes both."""
    value = PhysicistValue([[0.3], [0.9]], dtype=torch.float64, **KWARGS)
    grid = torch.arange(10, dtype=torch.float64).expand(2, 10).unsqueeze(-1) * 0.05
    off = grid + 0.025
    off[0, 3] = torch.nextafter(grid[0, 3], torch.tensor(1.0, dtype=torch.float64))
    obs = torch.full((2, 10, 2), 0.4, dtype=torch.float64)
    calls = _counting_closed_form(monkeypatch)
    for times in (off, torch.where(torch.arange(10).unsqueeze(-1) % 2 == 0, grid, off)):
        td = TensorDict({"observation": obs, "time": times}, [2, 10])
        torch.testing.assert_close(value(td)["state_value"], _closed_form(value, td), rtol=1e-14, atol=0)
    assert [shape for shape in calls if shape != (201,)] == [(2, 10, 1)] * 2


def test_a_new_gain_rebuilds_the_table(monkeypatch):
    """``value.phi = new`` (tracking, once per update) and ``load_state_dict`` change the
    tabled values to those of the new gains."""
    value = PhysicistValue([[0.3], [0.6]], dtype=torch.float64, **KWARGS)
    times = torch.arange(0, 200, 20, dtype=torch.float64).expand(2, 10).unsqueeze(-1) * 0.05
    td = TensorDict({"observation": torch.full((2, 10, 2), 0.4, dtype=torch.float64), "time": times}, [2, 10])
    before = value(td.clone())["state_value"]
    value.phi = torch.tensor([[1.5], [0.6]], dtype=torch.float64)
    after = value(td.clone())["state_value"]
    torch.testing.assert_close(after, _closed_form(value, td), rtol=1e-14, atol=0)
    assert (after[0] != before[0]).all()
    torch.testing.assert_close(after[1], before[1], rtol=1e-14, atol=0)  # its gain kept
    other = PhysicistValue([[0.2], [2.0]], dtype=torch.float64, **KWARGS)
    value.load_state_dict(other.state_dict())
    torch.testing.assert_close(value(td.clone())["state_value"], other(td.clone())["state_value"], rtol=1e-14, atol=0)


def test_new_dtilde_and_kappa_per_element_rebuild_the_table_and_are_checked():
    """The calibrated physicist's setters: D̃ and κ set per element in place give the values
    of a physicist built with them (the table keyed on each element's (φ, D̃, κ)); a bad
    value, a wrong shape or a D̃ whose V overflows is named and changes nothing."""
    kwargs = {k: v for k, v in KWARGS.items() if k not in ("dtilde", "kappa")}
    value = PhysicistValue(
        [[0.3], [0.6]], dtilde=[[0.4], [0.4]], kappa=[[0.001], [0.001]], dtype=torch.float64, **kwargs
    )
    times = torch.arange(0, 200, 20, dtype=torch.float64).expand(2, 10).unsqueeze(-1) * 0.05
    td = TensorDict({"observation": torch.full((2, 10, 2), 0.4, dtype=torch.float64), "time": times}, [2, 10])
    value(td.clone())
    value.dtilde = [[0.7], [0.4]]
    value.kappa = [[0.001], [0.05]]
    fresh = PhysicistValue(
        [[0.3], [0.6]], dtilde=[[0.7], [0.4]], kappa=[[0.001], [0.05]], dtype=torch.float64, **kwargs
    )
    torch.testing.assert_close(value(td.clone())["state_value"], fresh(td.clone())["state_value"], rtol=1e-14, atol=0)
    torch.testing.assert_close(value(td.clone())["state_value"], _closed_form(value, td), rtol=1e-14, atol=0)
    for name, bad, match in (
        ("dtilde", [[0.4], [-1.0]], r"dtilde\[1, 0\] must be in \[0, inf\)"),
        ("kappa", [[0.4], [math.nan]], r"kappa\[1, 0\] must be in \[0, inf\)"),
        ("dtilde", [0.4, 0.4, 0.4], "dtilde must have the shape"),
        ("dtilde", [[200.0], [0.4]], r"dtilde: V_phi overflows"),
    ):
        with pytest.raises(ValueError, match=match):
            setattr(value, name, bad)
    torch.testing.assert_close(value.dtilde, torch.tensor([[0.7], [0.4]], dtype=torch.float64))
    torch.testing.assert_close(value.kappa, torch.tensor([[0.001], [0.05]], dtype=torch.float64))


# ---------------------------------------------------------------- Monte Carlo
STEPS = [10, 50, 90, 130, 170]  # time slices k: each path gives one state per slice
BINS_PER_STEP = 5  # |s| quantile bins per slice
PATHS = 4096
Z = 4.0


def _rollout(flow: str, phi: float, paths: int, seed: int):
    """Roll out prescribed control; per path and slice k: the discounted return-to-go
    G, the physicist value V and |s| (float64, [paths, len(STEPS)])."""
    cfg = flow_config(flow)
    env = SwimmerEnv(cfg, num_envs=paths, seed=seed)
    with torch.no_grad():
        td = env.rollout(cfg.n_steps, prescribed_control(cfg, phi))
    assert td.shape == (paths, cfg.n_steps) and not td["next", "cut"].any()
    G = reward2go(td["next", "reward"].double(), td["next", "done"], cfg.gamma, time_dim=-2)[:, STEPS, 0]
    states = td[:, STEPS].select("observation", "time").double()
    V = PhysicistValue.from_config(cfg, phi=phi, dtype=torch.float64)(states)["state_value"][..., 0]
    return G, V, states["observation"][..., : cfg.dim].norm(dim=-1)


def _bins(s: torch.Tensor) -> torch.Tensor:
    """The |s| quantile bin (0 … BINS_PER_STEP − 1) of each state, per slice."""
    edges = torch.quantile(s, torch.linspace(0, 1, BINS_PER_STEP + 1, dtype=s.dtype), dim=0)[1:-1]
    return (s.unsqueeze(-1) > edges.T).sum(-1)


def _return_to_go_bins(flow: str, phi: float, seed: int = 0):
    """Per (t_k, |s|) bin: the mean discounted return-to-go G, the mean physicist value V
    and the standard error of the mean of G − V (paths are independent, one state per
    path and slice)."""
    G, V, s = _rollout(flow, phi, PATHS, seed)
    which = _bins(s)
    rows = []
    for i, k in enumerate(STEPS):
        for b in range(BINS_PER_STEP):
            mask = which[:, i] == b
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


def _mean_relative_discrepancy(G: torch.Tensor, V: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """The statistic of docs/physics-checks.md: the mean over the (t_k, |s|) bins of (Ḡ − V̄)/|V̄|, the bars
    bin means (bins from these paths' |s| quantiles)."""
    one_hot = torch.nn.functional.one_hot(_bins(s), BINS_PER_STEP).double()  # [paths, slices, bins]
    mean_G, mean_V = ((x.unsqueeze(-1) * one_hot).sum(0) / one_hot.sum(0) for x in (G, V))
    return ((mean_G - mean_V) / mean_V.abs()).mean()


@pytest.mark.parametrize("phi", [0.574, 0.135])
def test_monte_carlo_return_matches_the_physicist_on_white_bk(phi):
    """Fig. return_val (a, c, e): exact on white BK, so every bin agrees within 4 SE; at
    φ* and at the best constant gain of the discounted objective, 0.135 < D̃/2 (a
    separation that grows: the finite-horizon closed form)."""
    rows = _return_to_go_bins("bk", phi)
    assert len(rows) >= 20 and min(r["n"] for r in rows) >= PATHS // BINS_PER_STEP - 1
    for r in rows:
        z = (r["G"] - r["V"]) / r["se"]
        logger.info("bk k=%d |s|=%.4f G=%.6f V=%.6f SE=%.1e z=%+.2f", r["k"], r["s"], r["G"], r["V"], r["se"], z)
        assert abs(r["G"] - r["V"]) < Z * r["se"], r


#: docs/physics-checks.md's "How well V_φ predicts the Monte-Carlo return-to-go" table: the mean
#: over the bins of (G − V)/|V| from 8,192 paths (seed 0), printed to 3 decimals.
README_DISCREPANCY = {("bk_colored", 0.574): 0.102, ("abc", 1.1): -0.115}
README_PATHS, README_ROUNDING = 8192, 5e-4
DISCREPANCY_PATHS, JACKKNIFE_GROUPS = 2048, 16


@pytest.mark.parametrize("flow, phi", README_DISCREPANCY)
def test_monte_carlo_discrepancy_on_the_other_flows_is_the_readme_figure(flow, phi, record_property):
    """Fig. return_val (f): the physicist is an approximation here, off by docs/physics-checks.md's
    mean relative discrepancy. Other paths (seed 1) measure it again; its standard
    error is the jackknife's over independent groups of paths (the statistic is a mean
    of ratios of bin means, bins from the sample's quantiles), that figure's own
    is that scaled to its 8,192 paths, and the two must agree within 4 SE of their
    difference (plus its rounding)."""
    G, V, s = _rollout(flow, phi, DISCREPANCY_PATHS, seed=1)
    measured = _mean_relative_discrepancy(G, V, s).item()
    group = torch.arange(DISCREPANCY_PATHS) % JACKKNIFE_GROUPS
    leave_one_out = torch.stack(
        [_mean_relative_discrepancy(G[group != g], V[group != g], s[group != g]) for g in range(JACKKNIFE_GROUPS)]
    )
    se = math.sqrt((JACKKNIFE_GROUPS - 1) * leave_one_out.var(correction=0).item())
    se_readme = se * math.sqrt(DISCREPANCY_PATHS / README_PATHS)
    expected = README_DISCREPANCY[flow, phi]
    tolerance = Z * math.hypot(se, se_readme) + README_ROUNDING
    record_property(f"{flow}_mean_relative_discrepancy", (measured, se))
    logger.info("%s φ=%g: mean (G − V)/|V| %+.4f ± %.4f, README %+.3f", flow, phi, measured, se, expected)
    assert abs(measured - expected) < tolerance, (measured, se, expected)
