r"""The authors' actor (their ``PolicyNet``): an MLP of ReLU layers on the raw observation
whose two outputs, each squashed to :math:`b \tanh(\cdot/b)` (b = 5, the action bound),
are the mean μ and the log-std of an unsquashed Normal over the gain; the gain acted is
the sample clipped to [−b, b] (their env took any real gain; pirl's takes [−5, 5]).
``learners=L`` makes L independent ones in one module (a
:class:`~pirl.modules.actor.StackedMLP`), learner i acting on env i.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torch.distributions import Normal
from torchrl.modules import MLP, ProbabilisticActor

from pirl.modules.actor import StackedMLP
from pirl.physics.config import ACTION_BOUND, FlowConfig
from pirl.validation import check_int


def squash(x: Tensor) -> Tensor:
    """:math:`b \\tanh(x/b)`, b = 5: each of the net's outputs (their ``action_scale``)."""
    return ACTION_BOUND * torch.tanh(x / ACTION_BOUND)


_SCALAR = torch.Size()


class ClippedNormal(Normal):
    """Normal(loc, scale) whose samples are clipped to the action bound [−5, 5]; its
    deterministic sample is the (clipped) mean. Its ``log_prob`` is the Normal's: the
    authors' loss scores the unclipped sample, which :mod:`pirl.agents.ap_paper` keeps."""

    def sample(self, sample_shape=_SCALAR) -> Tensor:
        return super().sample(sample_shape).clamp(-ACTION_BOUND, ACTION_BOUND)

    def rsample(self, sample_shape=_SCALAR) -> Tensor:
        return super().rsample(sample_shape).clamp(-ACTION_BOUND, ACTION_BOUND)

    @property
    def deterministic_sample(self) -> Tensor:
        return self.loc.clamp(-ACTION_BOUND, ACTION_BOUND)


class PaperNet(nn.Module):
    """observation → MLP → (μ, σ) = (squash(o₀), exp(squash(o₁)))."""

    def __init__(self, mlp: nn.Module):
        super().__init__()
        self.mlp = mlp

    @staticmethod
    def heads(out: Tensor) -> tuple[Tensor, Tensor]:
        """The Normal's mean and log-std from the MLP's outputs [..., 2]."""
        squashed = squash(out)
        return squashed[..., :1], squashed[..., 1:]

    def forward(self, observation: Tensor) -> tuple[Tensor, Tensor]:
        mean, log_std = self.heads(self.mlp(observation))
        return mean, log_std.exp()


def paper_actor(
    config: FlowConfig,
    *,
    hidden: list[int] | tuple[int, ...] = (32, 32, 32, 32),
    learners: int | None = None,
    seeds: list[int] | None = None,
) -> ProbabilisticActor:
    """The authors' actor over the gain (see the module doc), PyTorch's default
    initialisation of every layer. With ``learners=L``, learner i's MLP is initialised
    under ``torch.manual_seed(seeds[i])`` (the global RNG left as it was), the layers
    created in their ``PolicyNet``'s order, so a seed gives their net's initial weights."""
    if config.action_mode != "gain":
        raise ValueError(
            f"the authors' actor acts with the gain: flow.action_mode must be 'gain', got {config.action_mode!r}"
        )
    count = 1 if learners is None else check_int("learners", learners, low=1)
    if seeds is not None and len(seeds) != count:
        raise ValueError(f"seeds must hold one seed per learner ({count}), got {len(seeds)}")
    inputs = config.dim * len(config.observe)

    def mlp() -> MLP:
        # in place: the ReLU overwrites its matmul's output (which no backward needs) instead of allocating
        return MLP(
            in_features=inputs,
            out_features=2,
            num_cells=list(hidden),
            activation_class=nn.ReLU,
            activation_kwargs={"inplace": True},
        )

    if seeds is None:
        mlps = [mlp() for _ in range(count)]
    else:
        mlps = []
        for seed in seeds:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                mlps.append(mlp())
    net = PaperNet(mlps[0] if learners is None else StackedMLP(mlps))
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=ClippedNormal,
        return_log_prob=False,
    )
