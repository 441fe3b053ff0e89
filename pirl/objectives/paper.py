r"""The score-function loss of the authors' actor-physicist update (``agent=ap_paper``),
per learner, over the episode so far.

Their ``RL_phi_agent.train`` scores the actions ``a`` of shape [k, 1] under the Normal
of the k states (batch [k]): ``log_prob`` broadcasts to [k, k], entry (i, j) being
:math:`\log N(a_i; μ_j, σ_j)`, and the loss is the mean over the k² entries of
:math:`−\log N(a_i; μ_j, σ_j)\, A_i`. With :math:`S_n = \sum_i A_i a_i^n` (n = 0, 1, 2),

.. math::  \sum_i A_i (a_i − μ_j)^2 = S_2 − 2 μ_j S_1 + μ_j^2 S_0,

so that loss is :math:`\frac{1}{k^2} \sum_j \bigl[\frac{S_2 − 2μ_jS_1 + μ_j^2 S_0}{2σ_j^2}
+ (\log σ_j + \tfrac12 \log 2π) S_0\bigr]`: three running sums over the episode, no
[k, k] tensor. The paper's Algorithm scores each action under its own state's
distribution only, :math:`\frac1k \sum_i −\log N(a_i; μ_i, σ_i) A_i` (the diagonal).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def score_sums(advantage: Tensor, sample: Tensor) -> Tensor:
    """One step's terms of the running sums :math:`(A, A a, A a^2)`, [..., 3] in float64."""
    a, x = advantage.double(), sample.double()
    ax = a * x
    return torch.stack([a, ax, ax * x], -1)


def cross_score_loss(mean: Tensor, log_std: Tensor, sums: Tensor) -> Tensor:
    r"""Each learner's loss of the authors' code (the module doc), [L]: ``mean`` and
    ``log_std`` [L, k] at the episode's k states so far, ``sums`` [L, 3] the running
    :math:`(S_0, S_1, S_2)` over its k steps (:func:`score_sums`)."""
    s0, s1, s2 = (x.to(mean.dtype).unsqueeze(-1) for x in sums.unbind(-1))
    quad = (s2 - 2 * mean * s1 + mean.square() * s0) * torch.exp(-2 * log_std) / 2
    return (quad + (log_std + _HALF_LOG_2PI) * s0).sum(-1) / mean.shape[-1] ** 2


def diagonal_score_loss(mean: Tensor, log_std: Tensor, sample: Tensor, advantage: Tensor) -> Tensor:
    r"""Each learner's loss of the paper's Algorithm, [L]:
    :math:`\frac1k \sum_i −\log N(a_i; μ_i, σ_i) A_i` over the episode's k steps so far
    (``sample`` and ``advantage`` [L, k], the others as :func:`cross_score_loss`'s)."""
    neg_log_prob = (sample - mean).square() * torch.exp(-2 * log_std) / 2 + log_std + _HALF_LOG_2PI
    return (neg_log_prob * advantage).mean(-1)
