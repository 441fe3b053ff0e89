r"""The hybrid of the paper: follow the learned actor, but fall back to prescribed
control while the actor's recent physicist advantage is poor.

At each step the module forms the advantage of the step just taken,
:math:`A_{k-1} = r_{k-1} + γ V_φ(s_k) − V_φ(s_{k-1})` with the physicist
:math:`V_φ`, keeps the last ``window`` of them per environment, and acts with the
fixed gain φ while their mean is below ``threshold`` (once ``window`` steps of the
episode are known), with the actor otherwise. It needs ``previous_reward`` in the
observation: wrap the env with :class:`~pirl.envs.transforms.PreviousReward`. The
window and the threshold may differ per environment (a population of hybrids).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from pirl.modules.physicist import PhysicistValue
from pirl.validation import check_int, check_real


class HybridPolicy(TensorDictModuleBase):
    """Actor with a fixed-gain fallback driven by the physicist's advantage.

    Args:
        actor: the learned policy (writes ``action``).
        fallback: the prescribed control used while the advantage is poor.
        physicist: the value :math:`V_φ` in the advantage.
        window: the n of "the mean advantage over the last n steps"; a sequence gives one
            per environment (of the batch's last dimension).
        threshold: fall back while that mean is below it; one per environment likewise.

    Writes ``action``, ``fallback`` (bool, [..., 1]: which control acted) and
    ``advantage_mean`` (the window's mean, [..., 1]; NaN until ``window`` steps are known).
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        fallback: TensorDictModuleBase,
        physicist: PhysicistValue,
        *,
        window: int | Sequence[int] = 10,
        threshold: float | Sequence[float] = 0.0,
    ):
        super().__init__()
        self.actor, self.fallback, self.physicist = actor, fallback, physicist
        windows = [window] if isinstance(window, int) else list(window)
        thresholds = [threshold] if isinstance(threshold, (int, float)) else list(threshold)
        for i, w in enumerate(windows):
            check_int(f"agent.window[{i}]" if len(windows) > 1 else "agent.window", w, low=1)
        for i, t in enumerate(thresholds):
            check_real(f"agent.threshold[{i}]" if len(thresholds) > 1 else "agent.threshold", t)
        self.register_buffer("window", torch.tensor(windows if len(windows) > 1 else windows[0]))
        self.register_buffer("threshold", torch.tensor(thresholds if len(thresholds) > 1 else thresholds[0]))
        self.longest = max(windows)
        self.in_keys = sorted({*actor.in_keys, *fallback.in_keys, *physicist.in_keys, "previous_reward"})
        self.out_keys = ["action", "fallback", "advantage_mean"]
        self._history: torch.Tensor | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        value = self.physicist(tensordict.select(*self.physicist.in_keys).clone(False))["state_value"]
        value = value.squeeze(-1)
        first = tensordict["time"].squeeze(-1) == 0
        if self._history is None or self._history.shape[:-1] != value.shape:
            self._history = value.new_full((*value.shape, self.longest), float("nan"))
            # the step before the first call is unknown: its advantage too (NaN, not counted)
            self._last_value = torch.full_like(value, float("nan"))
        advantage = tensordict["previous_reward"].squeeze(-1).to(value.dtype) + self.physicist.gamma * value
        advantage = advantage - self._last_value
        history = torch.cat((self._history[..., 1:], advantage.unsqueeze(-1)), -1)
        self._history = torch.where(first.unsqueeze(-1), float("nan"), history)
        self._last_value = value
        # each env's window: the last `window` entries of the longest one's history
        window = self.window.to(value.device)
        recent = torch.arange(self.longest, device=value.device) >= self.longest - window.unsqueeze(-1)
        known = ~(self._history.isnan() & recent).any(-1)
        mean = (self._history.nan_to_num(0.0) * recent).sum(-1) / window
        use_fallback = (known & (mean < self.threshold.to(mean))).unsqueeze(-1)
        acted = self.actor(tensordict.clone(False))["action"]
        fixed = self.fallback(tensordict.clone(False))["action"]
        tensordict.set("action", torch.where(use_fallback, fixed, acted))
        tensordict.set("fallback", use_fallback)
        tensordict.set("advantage_mean", torch.where(known, mean, float("nan")).unsqueeze(-1))
        return tensordict
