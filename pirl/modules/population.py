r"""TorchRL modules of a population: P members' actors and critics evaluated at once.

A population's batch is member-major: its first batch dimension holds P equal blocks of
consecutive rows, block i member i's (its envs, or its frames of a collected batch).
Member i's modules act on its block as its own run's would:

- :class:`MemberStack` evaluates a :class:`~pirl.modules.actor.StackedMLP` of P MLPs on
  the blocks, MLP i on block i (one batched matmul per layer);
- :class:`MemberGenerators` holds one ``torch.Generator`` per member, standing for the
  global RNG of the member's own run (seeded and advanced as that run's would be);
- :class:`MemberTanhNormal` is TorchRL's ``TanhNormal`` whose base normals are drawn
  block by block, block i's from member i's generator, the draw of the member's run;
- :func:`member_actor` / :func:`member_critic` stack single actors (critics) into one
  module, :func:`load_member_actor` takes member i's back out.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torch.distributions import Independent, Normal
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator

from pirl.modules.actor import StackedMLP
from pirl.physics.config import ACTION_BOUND


class MemberGenerators:
    """One ``torch.Generator`` per member: what the member's own run draws from torch's
    global RNG (action samples, minibatch permutations) it draws from its generator here."""

    def __init__(self, states: Sequence[Tensor]):
        self.generators = [torch.Generator().set_state(state) for state in states]

    def __len__(self) -> int:
        return len(self.generators)

    def states(self) -> list[Tensor]:
        """The generators' states (for a checkpoint)."""
        return [g.get_state() for g in self.generators]

    def load(self, states: Sequence[Tensor]) -> None:
        """Restore :meth:`states`."""
        for g, state in zip(self.generators, states, strict=True):
            g.set_state(state)

    def normal(self, shape: torch.Size, dtype: torch.dtype, device: torch.device, dim: int) -> Tensor:
        """Standard normals of ``shape`` on ``device``: the P blocks along ``dim``, block i
        drawn (as one ``normal_`` of the block's shape, what ``Normal.rsample`` of a run
        does) from generator i. The generators are the CPU's (they stand for the runs'
        global CPU RNG), so off the CPU the normals are drawn there and copied without
        waiting for the device (a copy from pageable memory: the source is read before
        the call returns)."""
        dim = dim % len(shape)
        block = (*shape[:dim], shape[dim] // len(self), *shape[dim + 1 :])
        normals = torch.cat([torch.empty(block, dtype=dtype).normal_(generator=g) for g in self.generators], dim)
        return normals.to(device, non_blocking=True)

    def randperm(self, n: int, member: int) -> Tensor:
        """``torch.randperm(n)`` as member ``member``'s run draws it."""
        return torch.randperm(n, generator=self.generators[member])


class MemberNormal(Normal):
    """A normal distribution over a member-major batch whose samples draw block i's
    normals from member i's generator (``dim``: the member-major dimension, counted from
    the end; −2 is the batch dimension before the event's, −3 a swarm's, before its agents')."""

    def __init__(self, loc: Tensor, scale: Tensor, members: MemberGenerators, dim: int = -2):
        super().__init__(loc, scale)
        self.members, self.dim = members, dim

    def rsample(self, sample_shape: torch.Size = torch.Size()) -> Tensor:  # noqa: B008  (torch's own default)
        shape = self._extended_shape(sample_shape)
        eps = self.members.normal(shape, self.loc.dtype, self.loc.device, dim=self.dim)
        return self.loc + eps * self.scale


class MemberTanhNormal(TanhNormal):
    """TorchRL's ``TanhNormal`` over a member-major batch: the same distribution, whose
    samples (``rsample``, ``rsample_and_log_prob``, the losses' Monte-Carlo entropy) draw
    each member's block (along ``member_dim``, counted from the end) from its generator."""

    def __init__(self, loc: Tensor, scale: Tensor, members: MemberGenerators, member_dim: int = -2, **kwargs):
        super().__init__(loc, scale, **kwargs)
        base = self.base_dist
        normal = base.base_dist
        member_normal = MemberNormal(normal.loc, normal.scale, members, member_dim)
        self.base_dist = Independent(member_normal, base.reinterpreted_batch_ndims)


class MemberStack(nn.Module):
    """A :class:`StackedMLP` of P MLPs on a member-major input [P·k, ..., in]: MLP i on rows
    i·k … (i + 1)·k − 1."""

    def __init__(self, stacked: StackedMLP):
        super().__init__()
        self.stacked = stacked

    def forward(self, x: Tensor) -> Tensor:
        lead, rest = x.shape[0], x.shape[1:-1]
        h = x.reshape(self.stacked.learners, -1, x.shape[-1])
        for layer in self.stacked:  # each Linear a batched matmul over the P
            h = layer(h)
        return h.reshape(lead, *rest, h.shape[-1])


def _member_rows(values: Tensor, like: Tensor) -> Tensor:
    """Per-member values [P] broadcast to the rows of a member-major ``like`` [P·k, ..., c]."""
    members = values.shape[0]
    shape = (members, like.shape[0] // members, *like.shape[1:])
    return values.to(like.dtype).view(members, *(1,) * (len(shape) - 1)).expand(shape).reshape(like.shape)


class _MemberActorNet(nn.Module):
    """features → member MLPs → (loc, scale), the scale each member's own buffer (or the
    shared learned extractor)."""

    def __init__(self, features: nn.Module, mlp: MemberStack, extractor: nn.Module | None, scales: Tensor):
        super().__init__()
        self.features, self.mlp, self.extractor = features, mlp, extractor
        self.register_buffer("scales", scales)

    def forward(self, observation: Tensor, time: Tensor) -> tuple[Tensor, Tensor]:
        out = self.mlp(self.features(observation, time))
        if self.extractor is not None:
            return self.extractor(out)
        return out, _member_rows(self.scales, out)


def _net(actor: ProbabilisticActor) -> nn.Module:
    return actor.module[0].module


def member_actor(
    actors: Sequence[ProbabilisticActor], members: MemberGenerators, return_log_prob: bool
) -> ProbabilisticActor:
    """The P single gain actors ``actors`` (of one architecture, ``gain_actor``'s) as one
    actor over a member-major batch, sampling from ``members``' generators."""
    nets = [_net(actor) for actor in actors]
    first = nets[0]
    net = _MemberActorNet(
        first.features,
        MemberStack(StackedMLP([n.mlp for n in nets])),
        first.extractor,
        torch.stack([n.scale for n in nets]),
    )
    module = TensorDictModule(net, in_keys=["observation", "time"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        distribution_class=MemberTanhNormal,
        distribution_kwargs={"low": -ACTION_BOUND, "high": ACTION_BOUND, "members": members},
        return_log_prob=return_log_prob,
    )


def load_member_actor(population: ProbabilisticActor, member: int, into: ProbabilisticActor) -> ProbabilisticActor:
    """Copy member ``member`` of a :func:`member_actor` into the single actor ``into``; return it."""
    net, single = _net(population), _net(into)
    single.mlp.load_state_dict(net.mlp.stacked.learner_state_dict(member))
    single.scale.copy_(net.scales[member])
    if single.extractor is not None:
        single.extractor.load_state_dict(net.extractor.state_dict())
    return into


class _MemberCriticNet(nn.Module):
    def __init__(self, features: nn.Module, mlp: MemberStack):
        super().__init__()
        self.features, self.mlp = features, mlp

    def forward(self, observation: Tensor, time: Tensor) -> Tensor:
        return self.mlp(self.features(observation, time))


def member_critic(critics: Sequence[ValueOperator]) -> ValueOperator:
    """The P single MLP critics (``mlp_critic``'s) as one critic over a member-major batch."""
    nets = [critic.module for critic in critics]
    stacked = MemberStack(StackedMLP([n.mlp for n in nets]))
    return ValueOperator(_MemberCriticNet(nets[0].features, stacked), in_keys=list(critics[0].in_keys))


def load_member_critic(population: ValueOperator, member: int, into: ValueOperator) -> ValueOperator:
    """Copy member ``member`` of a :func:`member_critic` into the single critic ``into``; return it."""
    into.module.mlp.load_state_dict(population.module.mlp.stacked.learner_state_dict(member))
    return into
