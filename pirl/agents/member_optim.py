r"""The optimiser side of a population (:mod:`pirl.agents.population`,
:mod:`pirl.agents.swarm_population`): one Adam per member over stacked parameters, each
member's gradient clip, loss and advantage standardisation on its own block."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torch import Tensor


class MemberAdam:
    r"""Adam over stacked parameters (member first, [P, ...]): one Adam per member, member i
    at the learning rate ``lrs[i]``. The update of ``torch.optim.Adam`` (β = (0.9, 0.999),
    ε = 1e-8), each member's slice on its own:
    :math:`m ← β_1 m + (1 − β_1) g`, :math:`v ← β_2 v + (1 − β_2) g^2`,
    :math:`p ← p − \frac{lr}{1 − β_1^t}\, m / (\sqrt{v/(1 − β_2^t)} + ε)`."""

    betas = (0.9, 0.999)
    eps = 1e-8

    def __init__(self, params: Sequence[Tensor], lrs: Sequence[float]):
        self.params = list(params)
        self.lrs = torch.tensor(list(lrs), dtype=torch.float64)
        self.steps = 0
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]

    def to(self, device: torch.device) -> MemberAdam:
        """Move the moments and the learning rates to ``device``, where the parameters went
        (a CPU tensor in each step would be a host-to-device copy, a sync, per step)."""
        self.lrs = self.lrs.to(device)
        self.exp_avg, self.exp_avg_sq = ([m.to(device) for m in moments] for moments in (self.exp_avg, self.exp_avg_sq))
        return self

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, scale: float = 1.0) -> None:
        """One Adam step of every parameter with a gradient, at ``scale`` times each member's
        learning rate, each line of the update one ``torch._foreach`` op over all of them
        (the same ops, in the same order, as one parameter at a time)."""
        self.steps += 1
        beta1, beta2 = self.betas
        correction1, correction2_sqrt = 1 - beta1**self.steps, math.sqrt(1 - beta2**self.steps)
        live = [i for i, p in enumerate(self.params) if p.grad is not None]
        if not live:
            return
        params = [self.params[i] for i in live]
        grads = [p.grad for p in params]
        exp_avgs, exp_avg_sqs = [self.exp_avg[i] for i in live], [self.exp_avg_sq[i] for i in live]
        torch._foreach_lerp_(exp_avgs, grads, 1 - beta1)
        torch._foreach_mul_(exp_avg_sqs, beta2)
        torch._foreach_addcmul_(exp_avg_sqs, grads, grads, value=1 - beta2)
        denoms = torch._foreach_sqrt(exp_avg_sqs)
        torch._foreach_div_(denoms, correction2_sqrt)
        torch._foreach_add_(denoms, self.eps)
        step_size = self.lrs * scale / correction1
        sizes = [step_size.to(p.dtype).view(-1, *(1,) * (p.ndim - 1)).expand_as(p) for p in params]
        updates = torch._foreach_mul(sizes, exp_avgs)
        torch._foreach_div_(updates, denoms)
        torch._foreach_sub_(params, updates)

    def state_dict(self) -> dict:
        return {"steps": self.steps, "exp_avg": self.exp_avg, "exp_avg_sq": self.exp_avg_sq, "lrs": self.lrs}

    def load_state_dict(self, state: dict) -> None:
        self.steps = state["steps"]
        for own, saved in zip(self.exp_avg + self.exp_avg_sq, state["exp_avg"] + state["exp_avg_sq"], strict=True):
            own.copy_(saved)


def clip_member_gradients(params: Sequence[Tensor], max_norm: float, members: int, iteration: int) -> None:
    """``torch.nn.utils.clip_grad_norm_`` of each member's gradients on its own: member i's
    slices scaled by min(1, max_norm/(‖g_i‖ + 1e-6)), ‖g_i‖ over all its parameters. A
    non-finite norm raises, naming the member."""
    grads = [p.grad for p in params if p.grad is not None]
    norms = torch.stack([g.reshape(members, -1).norm(dim=1) for g in grads]).norm(dim=0)
    if not torch.isfinite(norms).all():
        bad = (~torch.isfinite(norms)).nonzero().flatten().tolist()
        raise FloatingPointError(f"iteration {iteration}: the gradients of members {bad} are not finite")
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(scale.to(g.dtype).view(-1, *(1,) * (g.ndim - 1)))


def member_losses(losses: TensorDictBase, members: int, entropy: Tensor, iteration: int) -> Tensor:
    """Each member's loss, [P]: the mean over its frames of every ``loss_*`` entry (of
    shape [frames], member-major), the entropy term at each member's weight ``entropy``.
    A non-finite one raises, naming the members (the entries checked in one host read)."""
    terms = {}
    for key, value in losses.items():
        if key.startswith("loss_"):
            per_member = value.reshape(members, -1).mean(1)
            terms[key] = per_member * entropy.to(per_member.dtype) if key == "loss_entropy" else per_member
    finite = torch.stack([*terms.values()]).isfinite().all(1).tolist()
    for (key, per_member), ok in zip(terms.items(), finite, strict=True):
        if not ok:
            bad = (~torch.isfinite(per_member)).nonzero().flatten().tolist()
            raise FloatingPointError(f"iteration {iteration}: {key} of members {bad} is not finite")
    return sum(terms.values())


def standardize_members(advantage: Tensor, members: int) -> Tensor:
    """ClipPPOLoss's ``normalize_advantage`` of each member's frames on its own: (A − mean)
    / max(std, ε) over the member's block, ε the float32 resolution (as TorchRL's)."""
    blocks = advantage.reshape(members, -1)
    mean, std = blocks.mean(1, keepdim=True), blocks.std(1, keepdim=True)
    return ((blocks - mean) / std.clamp_min(torch.finfo(torch.float).resolution)).reshape(advantage.shape)
