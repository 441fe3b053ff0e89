r"""The hybrid of the paper: follow the learned actor, but fall back to prescribed
control while the actor's recent physicist advantage is poor.

At each step the module forms the advantage of the step just taken,
:math:`A_{k-1} = r_{k-1} + γ V_φ(s_k) − V_φ(s_{k-1})` with the physicist
:math:`V_φ`, keeps the last ``window`` of them per environment, and acts with the
fixed gain φ while their mean is below ``threshold`` (once ``window`` steps of the
episode are known), with the actor otherwise. It needs ``previous_reward`` in the
observation: wrap the env with :class:`~pirl.envs.transforms.PreviousReward`.
"""

from __future__ import annotations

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
        window: the n of "the mean advantage over the last n steps".
        threshold: fall back while that mean is below it.

    Writes ``action`` and ``fallback`` (bool, [..., 1]: which control acted).
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        fallback: TensorDictModuleBase,
        physicist: PhysicistValue,
        *,
        window: int = 10,
        threshold: float = 0.0,
    ):
        super().__init__()
        self.actor, self.fallback, self.physicist = actor, fallback, physicist
        self.window = check_int("agent.window", window, low=1)
        self.threshold = check_real("agent.threshold", threshold)
        self.in_keys = sorted({*actor.in_keys, *fallback.in_keys, *physicist.in_keys, "previous_reward"})
        self.out_keys = ["action", "fallback"]
        self._history: torch.Tensor | None = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        value = self.physicist(tensordict.select(*self.physicist.in_keys).clone(False))["state_value"]
        value = value.squeeze(-1)
        first = tensordict["time"].squeeze(-1) == 0
        if self._history is None or self._history.shape[:-1] != value.shape:
            self._history = value.new_full((*value.shape, self.window), float("nan"))
            # the step before the first call is unknown: its advantage too (NaN, not counted)
            self._last_value = torch.full_like(value, float("nan"))
        advantage = tensordict["previous_reward"].squeeze(-1).to(value.dtype) + self.physicist.gamma * value
        advantage = advantage - self._last_value
        history = torch.cat((self._history[..., 1:], advantage.unsqueeze(-1)), -1)
        self._history = torch.where(first.unsqueeze(-1), float("nan"), history)
        self._last_value = value
        known = ~self._history.isnan().any(-1)
        mean = self._history.nan_to_num(0.0).mean(-1)
        use_fallback = (known & (mean < self.threshold)).unsqueeze(-1)
        acted = self.actor(tensordict.clone(False))["action"]
        fixed = self.fallback(tensordict.clone(False))["action"]
        tensordict.set("action", torch.where(use_fallback, fixed, acted))
        tensordict.set("fallback", use_fallback)
        return tensordict
