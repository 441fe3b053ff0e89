"""What every flow's parameters share: :class:`FlowConfig`, and the bounds of the control problem.

Each flow's own dataclass (a subclass, beside its stepper in
:mod:`pirl.physics.flows`) is at once the Python API (``SwimmerEnv("abc", kappa=0.0)``),
the gymnasium constructor kwargs and the schema of the Hydra ``flow`` group, so each
default lives in exactly one place.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from pirl.validation import check_choice, check_option, check_real

OBSERVABLES = ("separation", "relative_velocity")
ACTION_MODES = ("gain", "vector")
#: Bound of the gain φ and of each component of the vector force.
ACTION_BOUND = 5.0


def check_action_gain(name: str, value) -> float:
    """Return the gain ``value``, or raise unless it is a real in [−ACTION_BOUND, ACTION_BOUND]."""
    return check_real(name, value, low=-ACTION_BOUND, high=ACTION_BOUND)


#: Largest substep dt: 1 − φ dt ≥ 3/4 for every gain, D̃ dt ≤ 1/2 for every D.
MAX_DT = 0.05
#: Longest horizon T.
MAX_HORIZON = 1e4
#: Smallest initial separation s0 (s0² stays a normal float32).
MIN_SEPARATION = 1e-6
#: The largest max_separation allowed.
MAX_SEPARATION = 1e6


@dataclass
class FlowConfig:
    """What every flow shares: the control problem and its discretisation.

    Attributes:
        name: flow identifier (the subclass's default: ``bk``, ``bk_colored``, ``abc``,
            ``taylor_green``, …).
        dim: space dimension d.
        delta: environment step Δ.
        dt: Euler–Maruyama substep; Δ must be a multiple of it.
        horizon: episode length T.
        beta: weight β of |s|² in the cost.
        kappa: diffusivity κ of the separation noise.
        D: strength of the Batchelor–Kraichnan gradient (for ABC: the D the
            physicist uses, D̃ = D (d+2)(d−1)).
        nu: discount rate ν; the per-step discount is γ = e^{−νΔ}.
        s0: length of the initial separation (random direction).
        max_separation: an episode is cut (truncated) when |s| exceeds it.
        action_mode: ``gain`` (scalar φ, force φ s) or ``vector`` (force in R^d).
        observe: observation parts, from ``separation`` and ``relative_velocity``, in
            that order (the physicist and the policies read s from the first d components).
    """

    name: str = ""
    dim: int = 2
    delta: float = 0.05
    dt: float = 0.005
    horizon: float = 10.0
    beta: float = 0.1
    kappa: float = 0.001
    D: float = 0.1
    nu: float = 0.99
    s0: float = 2 * math.pi / 10
    max_separation: float = 100.0
    action_mode: str = "gain"
    observe: list[str] = field(default_factory=lambda: ["separation"])

    #: Fixed ranges of the real parameters (``check_real`` keywords), read by
    #: :meth:`validate`; dt, horizon and max_separation are also bounded by delta and
    #: s0. The upper bounds keep a float32 episode finite: over one step Δ ≤ 1, |s|²
    #: grows on average by e^{(2·5 + D̃)Δ} ≤ e^{20} under any gain, from at most
    #: MAX_SEPARATION².
    RANGES: ClassVar[dict[str, dict[str, Any]]] = {
        "delta": {"low": 0.0, "high": 1.0, "low_open": True},
        "beta": {"low": 0.0, "high": 100.0},
        "kappa": {"low": 0.0, "high": 100.0},
        "D": {"low": 0.0, "high": 1.0},
        "nu": {"low": 0.0, "high": 100.0},
        "s0": {"low": MIN_SEPARATION, "high": MAX_SEPARATION, "high_open": True},
    }

    @property
    def n_substeps(self) -> int:
        """Euler–Maruyama substeps per environment step, Δ/dt."""
        return round(self.delta / self.dt)

    @property
    def n_steps(self) -> int:
        """Environment steps per episode, T/Δ."""
        return round(self.horizon / self.delta)

    @property
    def separation_slice(self) -> slice:
        """The observation's components that hold the separation."""
        if "separation" not in self.observe:
            raise ValueError(f"flow.observe must include 'separation' to read it, got {list(self.observe)}")
        start = list(self.observe).index("separation") * self.dim
        return slice(start, start + self.dim)

    @property
    def gamma(self) -> float:
        """Per-step discount factor γ = e^{−νΔ}."""
        return math.exp(-self.nu * self.delta)

    def validate(self, prefix: str = "flow") -> FlowConfig:
        """Check every field; raise ``ValueError`` naming ``prefix.field``."""
        p = f"{prefix}."
        check_option(prefix, self)
        for key, bounds in self.RANGES.items():
            check_real(p + key, getattr(self, key), **bounds)
        check_real(p + "dt", self.dt, low=0.0, high=min(self.delta, MAX_DT), low_open=True)
        ratio = self.delta / self.dt
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ValueError(f"{p}delta must be an integer multiple of {p}dt, got delta={self.delta!r}, dt={self.dt!r}")
        check_real(p + "horizon", self.horizon, low=self.delta, high=MAX_HORIZON)
        steps = self.horizon / self.delta
        if abs(steps - round(steps)) > 1e-9 * steps:
            raise ValueError(
                f"{p}horizon must be an integer multiple of {p}delta, "
                f"got horizon={self.horizon!r}, delta={self.delta!r}"
            )
        check_real(p + "max_separation", self.max_separation, low=self.s0, low_open=True, high=MAX_SEPARATION)
        check_choice(p + "action_mode", self.action_mode, ACTION_MODES)
        observe = list(self.observe)
        if not observe or len(set(observe)) != len(observe):
            raise ValueError(
                f"{p}observe must be a non-empty list of distinct items of {list(OBSERVABLES)}, got {observe!r}"
            )
        for item in observe:
            check_choice(p + "observe[]", item, OBSERVABLES)
        if observe != sorted(observe, key=OBSERVABLES.index):
            raise ValueError(
                f"{p}observe must list its items in the order of {list(OBSERVABLES)} "
                f"(the separation first when observed), got {observe!r}"
            )
        return self

    def replace(self, **changes) -> FlowConfig:
        """A validated copy with ``changes`` applied (unknown names are an error)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            allowed = sorted(f.name for f in dataclasses.fields(self))
            raise ValueError(f"unknown parameter(s) {sorted(unknown)} for flow {self.name!r}; allowed: {allowed}")
        return dataclasses.replace(self, **changes).validate()
