r"""A literal port of the authors' actor-physicist training loop, for comparison with
``agent=ap_paper``.

The loop, the policy and the physicist are written here from a reading of the
authors' published code (github.com/Cfckoh/RL_swimmers, ``RL_implementation/``:
``actor_physicist_agent.py`` — ``PolicyNet``, ``RL_phi_agent`` —, ``train_batchelor_AP.py``,
``batchelor_env.py``, ``batchelor_numerics.jl``, ``config_files/default_config_synth.yaml``);
nothing of pirl is used but the flow of :class:`pirl.SwimmerEnv` (its ``flow`` stepper and
its seeded generator ``rng``), for the dynamics and the noise. Each learner is trained
alone, in a plain Python loop, with its own env, network and Adam::

    python docs/ap_paper_port.py --phis 0.3 0.574 0.9 1.2 --learners 20 --out /tmp/port/port.npz
    python docs/ap_paper_port.py --phis 0.574 --td-gamma --out ...   # r + γV(s') − V(s)
    python docs/ap_paper_port.py --self-check   # the stacked update is their update

and, to find which departure of ``agent=ap_paper`` from their loop changes its outcome,
the same loop with one of ours in place of theirs: ``--actor ours`` (our TanhNormal
actor's heads, with ``--num-layers 2`` our depth), ``--terminate`` (our restart at
max_separation), ``--diagonal`` (the paper's loss), ``--stationary-sigma`` (our σ).

What their code does, point by point (their file in brackets):

- Policy [``PolicyNet``, ``RL_phi_agent(state_size=2)``]: ``Linear(2, 32)``, ReLU, then
  ``num_layers = 3`` more ``Linear(32, 32)`` + ReLU, then ``Linear(32, 2)``; both outputs
  pass through ``5·tanh(·/5)``. PyTorch's default initialisation everywhere. Input: the
  2-D separation as float32, nothing else (no time).
- Action [``sample_action``]: φ ~ Normal(mean, exp(log-std)), no bound and no clipping
  (only the mean and the log-std are bounded by ±5). The float32 sample enters the
  Julia env as given (``f"...{phi}..."``).
- Physicist [``BatchelorFlows.eval_step``]: V = −(a|s|² + b) with
  ``d_tilde = 4·D`` (= D(d+2)(d−1) = 0.4 for d = 2, D = 0.1), the discount ν = ``NU`` =
  0.99 (the cost's ν), τ = T − kΔ, and
  b = dκ(β+φ²)/(ν(2φ−D̃))·[1 − e^{−ντ} − ν(1 − e^{−(ν+2φ−D̃)τ})/(ν+2φ−D̃)] — the C(t)
  of DESIGN.md, rewritten. Evaluated at the *fixed* ``PHI`` of the config, before and
  after each step, in float64, then cast to float32.
- Advantage [``RL_phi_agent.train``]: ``reward + V(s') − V(s)``, no γ (their comment:
  "may need to discount the reward list (I don't think you do actually)"); no done
  flag (their episodes never terminate early).
- Update [``train_batchelor_AP.py``, ``RL_phi_agent.train``]: after every env step, one
  Adam step (lr 1e-5, default betas) on ``mean(−log π · A)`` over the episode so far.
- Env [``batchelor_env.py``, ``batchelor_numerics.jl``]: colored BK, Euler–Maruyama at
  dt = 0.005 over Δ = 0.05, T = 10 (200 steps), β = 0.1, κ = 0.001, D = 0.1, ν = 0.99;
  the separation starts at length 2π/10; **no termination** (only the clock ends an
  episode); the gradient σ starts at **zero** when the env is built and is **never reset**
  (``reset`` renews the separation and the clock only).
- Logged [``train_batchelor_AP.py``]: per episode the sum of the rewards and the final
  distance (printed); the loss per step; the policy is saved at the end. No gain is
  logged and no evaluation is run. 250 episodes (``num_eps``).

Where their code differs from the paper (its Algorithm) or from DESIGN.md:

1. Cross-term loss [``RL_phi_agent.train``]: ``actions_t`` has shape [k, 1] and the
   Normal's batch shape is [k], so ``log_prob(actions_t)`` broadcasts to [k, k]: entry
   (i, j) is log N(a_i; μ(s_j), σ(s_j)), each step's action scored under *every* state's
   distribution, and the loss is the mean over the k² entries of −log_prob[i, j]·A_i —
   not the paper's (1/k) Σ_i −log π(a_i|s_i) A_i. The two agree only for a policy that
   does not depend on s. Ported as it is; ``--diagonal`` gives the paper's form.
2. Four hidden ReLU layers of 32, not three: ``num_layers = 3`` counts the 32→32 layers
   after the input layer (DESIGN.md and the paper say 3 hidden layers of 32).
3. The action is an unbounded Normal: neither the paper's tanh-bounded action nor
   DESIGN.md's φ ∈ [−5, 5]; negative gains (the active particle swimming away) are
   possible at every step, and a wide log-std (up to e⁵ ≈ 148) gives gains far out.
4. No γ in the TD error, where the paper's Algorithm writes r + γV(s') − V(s)
   (``--td-gamma`` puts γ = e^{−νΔ} in).
5. The paper's update averages the score over i ≤ t with the step's own advantage A_t
   written inside the sum; the code weights each step by its own A_i (the usual form).
6. No early termination at a large separation (pirl's env ends an episode at
   ``max_separation`` = 100); a learner whose gain turns negative keeps integrating an
   exponentially growing separation for the rest of the episode. In float32 (the
   tensors of ``train``) the rewards then overflow to −inf, the loss to NaN, and the
   next ``torch.normal`` raises: their script would stop there. Here such a learner is
   recorded as crashed at that step (gains NaN from there on).
7. σ starts at zero, not from its stationary law, and is carried from episode to
   episode (DESIGN.md: "the authors never reset σ"). Only the first episode differs in
   law: σ relaxes in τ = 1 and an episode lasts 10 τ, so each later episode starts from
   a σ distributed by the stationary law and, at e^{−10} correlation, independent of the
   previous start. Ported as it is (``--stationary-sigma`` starts every episode from
   pirl's stationary draw instead).
8. The initial direction of the separation is ``rng.random(2) − 0.5`` normalised: not
   uniform on the circle (the diagonals are more likely), and the policy reads the raw
   2-D separation, so this changes its inputs. Ported as it is.
9. The step cost: their right-endpoint sum weighs substep j by dt·e^{−ν(j−1)dt}
   (j = 1..10), pirl's flow by dt·e^{−ν j dt}: pirl's rewards are theirs times
   e^{−ν dt} = 0.99506. The port multiplies the flow's cost back by e^{ν dt} in training.
   Not ported: the state passes to Julia through ``np.array2string`` (8 digits), a
   rounding of ≤ 5e−9 relative, far below the thermal noise √(κ dt) = 2e−3 per substep;
   their Julia solver (``LambaEM`` at fixed dt, i.e. Euler–Maruyama) and pirl's flow
   are the same scheme with different random numbers.
10. Their env's numpy seed is fixed (1) and the Julia noise unseeded; here learner j
    of a gain's group has its network seeded with ``seed + j`` (the same starts in every
    row), and the actions' samples and the envs' noise of all learners are drawn at once
    from generators seeded with ``seed``.

The evaluation here is pirl's protocol, not theirs (they run none in this loop): the
deterministic policy (the mean, ``sample_deterministic_action``) over ``--eval-episodes``
episodes of a ``SwimmerEnv`` (float32, pirl's cost, termination at max_separation),
reporting the undiscounted return (the paper's metric) and the share of episodes
terminated — what ``agent=ap_paper`` writes in each learner's ``eval.json``.

Output (``--out``, a .npz): per learner and episode the mean sampled gain ``gain``, the
mean policy mean ``mu``, the mean exploration std ``std``, the share of sampled
|φ| > 5 ``over5``, the episode's return ``ret`` (sum of rewards) and its final |s|
``end_dist``; per learner the episode it crashed at (−1: none), the evaluation's
mean return ``eval_return``, median, share terminated and mean deterministic gain,
and its count of episodes ended at max_separation in training (``--terminate``);
and the run's arguments and wall time (a .json beside it).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pirl import SwimmerEnv

log = logging.getLogger("ap_paper_port")

BOUND = 5.0  # their action_scale


class PolicyNet(nn.Module):
    """Their policy: input layer and ``num_layers`` hidden 32→32 layers, each with ReLU,
    then a linear map to (mean, log-std), each squashed to ``bound·tanh(·/bound)``."""

    def __init__(self, inputs: int = 2, outputs: int = 2, num_layers: int = 3, hidden: int = 32, squash: bool = True):
        super().__init__()
        self.squash = squash  # False: the raw outputs (--actor ours)
        self.first = nn.Linear(inputs, hidden)
        self.hidden = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(num_layers))
        self.last = nn.Linear(hidden, outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.relu(self.first(x))
        for layer in self.hidden:
            x = torch.relu(layer(x))
        x = self.last(x)
        return torch.tanh(x / BOUND) * BOUND if self.squash else x


def physicist_value(phi, s2, tau: float, *, beta: float, kappa: float, nu: float, dtilde: float, d: int):
    r""":math:`V_φ = −(B|s|² + C)` at time to go τ (DESIGN.md's closed form, their
    ``eval_step``), elementwise over the gains ``phi`` and the squared separations ``s2``."""
    phi = np.asarray(phi, dtype=np.float64)
    rate = nu + 2 * phi - dtilde
    B = (beta + phi**2) * (1 - np.exp(-rate * tau)) / rate
    C = d * kappa * (beta + phi**2) * (1 - np.exp(-nu * tau)) / (nu * (2 * phi - dtilde)) - d * kappa * B / (
        2 * phi - dtilde
    )
    return -(B * s2 + C)


class TheirBatchelorEnv:
    """Their ``BatchelorFlows`` API over the flow of a ``SwimmerEnv`` of ``n`` envs (float64,
    as their Julia), env i for learner i: the gradient starts at zero and survives
    ``reset``, the separation starts in the direction of ``U[−½, ½]²``, no termination,
    their step cost. All of its episodes run in step (they all last T)."""

    def __init__(self, n: int, seed: int, stationary_sigma: bool = False):
        self.env = SwimmerEnv("bk_colored", num_envs=n, dtype=torch.float64, seed=seed)
        cfg = self.config = self.env.config
        self.n, self.flow, self.rng = n, self.env.flow, self.env.rng
        self.stationary_sigma = stationary_sigma
        self.cost_scale = math.exp(cfg.nu * cfg.dt)  # their first substep is undiscounted
        self.state = self.flow.initial_state(n, self.rng, dtype=torch.float64)
        if not stationary_sigma:
            self.state["gradient"] = torch.zeros_like(self.state["gradient"])
        self.state["separation"] = self._start()
        self.time_step = 0

    def _start(self) -> torch.Tensor:
        u = torch.rand(self.config.dim, self.n, generator=self.rng, dtype=torch.float64) - 0.5
        return u * (self.config.s0 / u.norm(dim=0))

    def reset(self) -> None:
        if self.stationary_sigma:
            self.state = self.flow.initial_state(self.n, self.rng, dtype=torch.float64)
        self.state["separation"] = self._start()
        self.time_step = 0

    def restart(self, which: np.ndarray) -> None:
        """Start the separation of the envs ``which`` afresh (``--terminate``)."""
        if which.any():
            fresh = self._start()
            self.state["separation"] = torch.where(torch.from_numpy(which), fresh, self.state["separation"])

    def step(self, phi: np.ndarray) -> np.ndarray:
        """Advance every env by Δ under its gain ``phi`` [n] (any real); their rewards [n]."""
        action = torch.as_tensor(phi, dtype=torch.float64).reshape(self.n, 1)
        self.state, cost = self.flow.step(self.state, action, self.rng)
        self.time_step += 1
        return -cost.numpy() * self.cost_scale

    def eval_step(self, phi: np.ndarray, dtilde: float) -> np.ndarray:
        """The physicist's value at the gains ``phi`` [n] of each env's state now [n]."""
        cfg = self.config
        tau = cfg.horizon - self.time_step * cfg.delta
        return physicist_value(
            phi, self.dist() ** 2, tau, beta=cfg.beta, kappa=cfg.kappa, nu=cfg.nu, dtilde=dtilde, d=cfg.dim
        )

    def get_state(self) -> np.ndarray:
        """The separations [n, 2]."""
        return self.state["separation"].T.numpy().copy()

    def is_over(self) -> bool:
        return self.time_step * self.config.delta >= self.config.horizon

    def dist(self) -> np.ndarray:
        return self.state["separation"].norm(dim=0).numpy()


def update(net, optim, states, actions, rewards, values, next_values, *, td_gamma: float, diagonal: bool) -> float:
    """Their ``RL_phi_agent.train``, for one learner: one Adam step on the episode so far
    (``states`` [k, 2], the others [k, 1], numpy; float32 tensors as theirs)."""
    state_t = torch.tensor(states, dtype=torch.float32)
    actions_t = torch.tensor(actions, dtype=torch.float32)  # [k, 1]
    advantage_t = torch.tensor(rewards + td_gamma * next_values - values, dtype=torch.float32)  # [k, 1]
    outputs = net(state_t)
    dist = torch.distributions.Normal(outputs[:, 0], torch.exp(outputs[:, 1]))
    if diagonal:  # the paper's (1/k) Σ_i −log π(a_i|s_i) A_i
        log_probs, advantage_t = dist.log_prob(actions_t[:, 0]), advantage_t[:, 0]
    else:  # theirs: [k, 1] against a batch of [k] broadcasts to [k, k]
        log_probs = dist.log_prob(actions_t)
    loss = torch.mean(-log_probs * advantage_t)
    optim.zero_grad()
    loss.backward()
    optim.step()
    return loss.item()


class StackedPolicy(nn.Module):
    """L :class:`PolicyNet` at once (each layer's weights stacked on a leading axis L):
    ``[L, k, 2]`` → ``[L, k, 2]``, learner i's net on slice i. One Adam over it is L
    Adams (Adam is elementwise), so its learners train independently."""

    def __init__(self, nets: list[PolicyNet]):
        super().__init__()
        self.squash = nets[0].squash
        layers = [[net.first, *net.hidden, net.last] for net in nets]
        self.weights = nn.ParameterList(
            nn.Parameter(torch.stack([ls[j].weight.detach() for ls in layers])) for j in range(len(layers[0]))
        )
        self.biases = nn.ParameterList(
            nn.Parameter(torch.stack([ls[j].bias.detach() for ls in layers])) for j in range(len(layers[0]))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.weights) - 1
        for j, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
            if j < last:
                x = torch.relu(x)
        return torch.tanh(x / BOUND) * BOUND if self.squash else x

    def net(self, i: int) -> PolicyNet:
        """Learner i as a :class:`PolicyNet`."""
        net = PolicyNet(num_layers=len(self.weights) - 2, squash=self.squash)
        for layer, w, b in zip([net.first, *net.hidden, net.last], self.weights, self.biases, strict=True):
            layer.weight.data.copy_(w[i])
            layer.bias.data.copy_(b[i])
        return net


def stacked_loss(mu, log_std, x, advantage, own, diagonal: bool) -> torch.Tensor:
    r"""Each learner's loss of :func:`update`, shape [L], from the Normal's ``mu``,
    ``log_std``, the samples ``x`` and the ``advantage``, all [L, k], over the steps
    ``own`` [L, k] of each learner (all k in their loop; the mean is over those). Theirs,
    the mean over i, j of −log N(x_i; μ_j, σ_j) A_i, is computed in O(k) from
    Σ_i A_i (x_i − μ_j)² = S₂ − 2μ_j S₁ + μ_j² S₀ (S_n = Σ_i A_i x_iⁿ, in float64): the
    same number to rounding (``--self-check``), without the [L, k, k] tensor."""
    half_log_2pi = 0.5 * math.log(2 * math.pi)
    count = own.sum(-1).clamp_min(1)
    if diagonal:
        log_prob = -((x - mu) ** 2) / (2 * torch.exp(2 * log_std)) - log_std - half_log_2pi
        return -torch.where(own, log_prob * advantage, 0.0).sum(-1) / count
    A = torch.where(own, advantage, 0.0).double()
    a = torch.where(own, x, 0.0).double()
    S0, S1, S2 = A.sum(-1, keepdim=True), (A * a).sum(-1, keepdim=True), (A * a * a).sum(-1, keepdim=True)
    mu64, log_std64 = mu.double(), log_std.double()
    quad = (S2 - 2 * mu64 * S1 + mu64**2 * S0) / (2 * torch.exp(2 * log_std64))
    per_state = torch.where(own, quad + (log_std64 + half_log_2pi) * S0, 0.0)
    return (per_state.sum(-1) / count.double() ** 2).to(mu.dtype)


#: pirl's ``agent=ap_paper`` actor, for ``--actor ours``: a TanhNormal over [−5, 5] (the gain
#: 5·tanh(x), x ~ N(loc, scale)), scale = softplus(raw + b) + 1e−4 with b giving 0.1 at
#: raw = 0 (a gain std of 0.5 at loc = 0), the last layer zero-initialised.
OURS_SCALE, OURS_MIN_SCALE, SAFE_EPS = 0.1, 1e-4, float(torch.finfo(torch.float32).resolution)


def _inv_softplus(y: float) -> float:
    return math.log(math.expm1(y))


def heads(out: torch.Tensor, actor: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The Normal's (mean, log-std) of the net's outputs [..., 2]: theirs, or ours (the
    pre-tanh loc and the log of the softplus scale)."""
    if actor == "theirs":
        return out[..., 0], out[..., 1]
    scale = nn.functional.softplus(out[..., 1] + _inv_softplus(OURS_SCALE - OURS_MIN_SCALE)) + OURS_MIN_SCALE
    return out[..., 0], torch.log(scale)


def train_learners(seeds: list[int], phis: np.ndarray, args) -> dict:
    """``len(seeds)`` learners, learner i its own net (``PolicyNet`` under
    ``torch.manual_seed(seeds[i])``), Adam, env and physicist at the gain ``phis[i]``, all
    in step: their loop for ``args.episodes`` episodes; the per-learner, per-episode
    records. ``args.actor == "ours"`` and ``args.terminate`` are the diagnostic
    departures towards ``agent=ap_paper`` (see ``--help``)."""
    L = len(seeds)
    nets = []
    for seed in seeds:
        torch.manual_seed(seed)
        nets.append(PolicyNet(num_layers=args.num_layers, squash=args.actor == "theirs"))
        if args.actor == "ours":
            nn.init.zeros_(nets[-1].last.weight)
            nn.init.zeros_(nets[-1].last.bias)
    torch.manual_seed(args.seed)  # the actions' samples
    policy = StackedPolicy(nets)
    optim = torch.optim.Adam(policy.parameters(), lr=args.lr)
    env = TheirBatchelorEnv(L, args.seed, stationary_sigma=args.stationary_sigma)
    cfg = env.config
    n = cfg.n_steps
    td_gamma = math.exp(-cfg.nu * cfg.delta) if args.td_gamma else 1.0
    rec = {key: np.full((L, args.episodes), np.nan) for key in ("gain", "mu", "std", "over5", "ret", "end_dist")}
    crashed = np.full(L, -1)
    terminations = np.zeros(L, dtype=np.int64)
    states = np.zeros((L, n, 2))
    actions, samples, rewards, values, next_values, mus, stds = (np.zeros((L, n)) for _ in range(7))
    for ep in range(args.episodes):
        state = env.get_state()
        k = 0
        steps = np.zeros(L, dtype=np.int64)  # each learner's steps in this episode
        in_episode = np.ones(L, dtype=bool)  # not terminated (--terminate)
        while not env.is_over():
            alive = (crashed < 0) & in_episode
            with torch.no_grad():
                mean, log_std = heads(policy(torch.tensor(state, dtype=torch.float32).unsqueeze(1))[:, 0], args.actor)
            std = torch.exp(log_std)
            # their torch.normal raises on a NaN std: a learner stops where its net is NaN
            bad = alive & ~torch.isfinite(std).numpy()
            crashed[bad] = ep
            alive &= ~bad
            live = torch.from_numpy(alive)
            x = torch.normal(mean=torch.where(live, mean, 0.0), std=torch.where(live, std, 1.0))  # float32
            if args.actor == "theirs":
                phi, sample = x, x
            else:  # TorchRL's TanhNormal: a clamped tanh, and the loss's x recovered from the action
                phi = BOUND * torch.tanh(x).clamp(-1 + SAFE_EPS, 1 - SAFE_EPS)
                sample = (phi / BOUND).clamp(-1 + SAFE_EPS, 1 - SAFE_EPS).atanh()
            phi = phi.numpy().astype(np.float64)
            phi[~alive] = 0.0
            if args.actor == "theirs":
                mus[:, k], stds[:, k] = mean.numpy(), std.numpy()
            else:  # the gain's mode and (to first order) its std
                squashed = np.tanh(mean.numpy())
                mus[:, k], stds[:, k] = BOUND * squashed, BOUND * (1 - squashed**2) * std.numpy()
            values[:, k] = env.eval_step(phis, args.dtilde)
            rewards[:, k] = env.step(phi)
            next_values[:, k] = env.eval_step(phis, args.dtilde)
            states[:, k], actions[:, k], samples[:, k] = state, phi, sample.numpy()
            k += 1
            steps += alive
            ended = np.zeros(L, dtype=bool)
            if args.terminate:  # ours: a learner's episode ends at |s| > max_separation, V(s') = 0
                ended = alive & (env.dist() > cfg.max_separation)
                next_values[ended, k - 1] = 0.0
                terminations += ended
            advantage = torch.tensor(
                rewards[:, :k] + td_gamma * next_values[:, :k] - values[:, :k], dtype=torch.float32
            )  # float32, as theirs: a huge reward overflows to inf here
            # a learner's own steps only (--terminate: those before its termination)
            own = torch.from_numpy(np.arange(k)[None, :] < steps[:, None])
            bad = alive & ~torch.where(own, advantage, 0.0).isfinite().all(-1).numpy()
            crashed[bad] = ep
            alive &= ~bad
            mask = torch.from_numpy(alive)
            advantage = torch.where(own & mask.unsqueeze(-1), advantage, 0.0)
            outputs = policy(torch.tensor(states[:, :k], dtype=torch.float32))
            mu_k, log_std_k = heads(outputs, args.actor)
            x_k = torch.tensor(samples[:, :k], dtype=torch.float32)
            per_learner = stacked_loss(mu_k, log_std_k, x_k, advantage, own, args.diagonal)
            loss = torch.where(mask, per_learner, 0.0).sum()
            optim.zero_grad()
            loss.backward()
            optim.step()
            if args.terminate:
                in_episode &= ~ended
                env.restart(ended)  # ours: the env restarts, its later steps count nowhere
            state = env.get_state()
        done = crashed < 0
        own = np.arange(k)[None, :] < steps[:, None]
        count = np.maximum(steps, 1)
        rec["gain"][done, ep] = (np.where(own, actions[:, :k], 0).sum(-1) / count)[done]
        rec["mu"][done, ep] = (np.where(own, mus[:, :k], 0).sum(-1) / count)[done]
        rec["std"][done, ep] = (np.where(own, stds[:, :k], 0).sum(-1) / count)[done]
        rec["over5"][done, ep] = (np.where(own, np.abs(actions[:, :k]) > BOUND, 0).sum(-1) / count)[done]
        rec["ret"][done, ep] = np.where(own, rewards[:, :k], 0).sum(-1)[done]
        rec["end_dist"][done, ep] = env.dist()[done]
        if (ep + 1) % 10 == 0:
            for phi_b in np.unique(phis):
                g, mine = rec["gain"][:, ep], phis == phi_b
                log.info(
                    "episode %d, physicist at %g: gains median %.3f [%.3f, %.3f], %d crashed, mean std %.3f, "
                    "%d terminations so far",
                    ep + 1,
                    phi_b,
                    np.nanmedian(g[mine]),
                    np.nanmin(g[mine]),
                    np.nanmax(g[mine]),
                    int((crashed[mine] >= 0).sum()),
                    np.nanmean(rec["std"][mine, ep]),
                    int(terminations[mine].sum()),
                )
        env.reset()
    return {**rec, "crashed": crashed, "terminations": terminations, "policy": policy}


def self_check(learners: int = 3, steps: int = 30) -> None:
    """The stacked update (:class:`StackedPolicy`, :func:`stacked_loss`) against their
    single-learner :func:`update` on the same growing episode, both losses: the
    parameters after ``steps`` updates agree to float32 rounding."""
    rng = np.random.default_rng(0)
    states = rng.normal(size=(learners, steps, 2))
    actions = rng.normal(size=(learners, steps, 1)) + 0.5
    rewards, values, next_values = (rng.normal(size=(learners, steps, 1)) for _ in range(3))
    for diagonal in (False, True):
        nets = []
        for i in range(learners):
            torch.manual_seed(i)
            nets.append(PolicyNet())
        policy = StackedPolicy(nets)
        optims = [torch.optim.Adam(net.parameters(), lr=1e-3) for net in nets]
        optim = torch.optim.Adam(policy.parameters(), lr=1e-3)
        for k in range(1, steps + 1):
            for i, net in enumerate(nets):
                update(
                    net,
                    optims[i],
                    states[i, :k],
                    actions[i, :k],
                    rewards[i, :k],
                    values[i, :k],
                    next_values[i, :k],
                    td_gamma=1.0,
                    diagonal=diagonal,
                )
            advantage = torch.tensor((rewards + next_values - values)[:, :k, 0], dtype=torch.float32)
            outputs = policy(torch.tensor(states[:, :k], dtype=torch.float32))
            x = torch.tensor(actions[:, :k, 0], dtype=torch.float32)
            own = torch.ones_like(x, dtype=torch.bool)
            loss = stacked_loss(outputs[..., 0], outputs[..., 1], x, advantage, own, diagonal)
            optim.zero_grad()
            loss.sum().backward()
            optim.step()
        for i, net in enumerate(nets):
            for p, q in zip(net.parameters(), policy.net(i).parameters(), strict=True):
                torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)
        torch.manual_seed(0)
        moved = max(
            (p - q).abs().max().item() for p, q in zip(nets[0].parameters(), PolicyNet().parameters(), strict=True)
        )
        log.info(
            "self-check (diagonal=%s): the stacked update is their update (parameters moved by up to %.2g)",
            diagonal,
            moved,
        )


@torch.no_grad()
def evaluate(net: PolicyNet, seed: int, episodes: int) -> dict:
    """pirl's protocol: the deterministic policy (the mean) over ``episodes`` episodes of a
    float32 ``SwimmerEnv`` (its cost, terminated at max_separation); the undiscounted
    return's mean and median, the share of episodes terminated, the mean gain taken."""
    env = SwimmerEnv("bk_colored", num_envs=episodes, seed=seed)
    td = env.reset()
    alive = torch.ones(episodes, dtype=torch.bool)
    total = torch.zeros(episodes, dtype=torch.float64)
    terminated = torch.zeros(episodes, dtype=torch.bool)
    gain_sum, taken = 0.0, 0
    for _ in range(env.config.n_steps):
        out = net(td["observation"])[:, :1]
        phi = out if net.squash else BOUND * torch.tanh(out)  # ours: the TanhNormal's 5·tanh(loc)
        td["action"] = phi
        td = env.step(td)
        after = td["next"]
        total += torch.where(alive, after["reward"][:, 0].double(), 0.0)
        gain_sum += float(phi[alive].sum())
        taken += int(alive.sum())
        terminated |= alive & after["terminated"][:, 0]
        alive &= ~after["done"][:, 0]
        if not alive.any():
            break
        td = after
    return {
        "eval_return": float(total.mean()),
        "eval_median": float(total.median()),
        "eval_terminated": float(terminated.double().mean()),
        "eval_gain": gain_sum / taken,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--phis", type=float, nargs="+", help="the physicist's fixed gains (their PHI), one group each")
    parser.add_argument("--learners", type=int, default=20, help="learners per gain")
    parser.add_argument("--seed", type=int, default=0, help="learner j of a group: its net seeded with seed + j")
    parser.add_argument("--episodes", type=int, default=250)
    parser.add_argument("--lr", type=float, default=1e-5)
    parser.add_argument("--dtilde", type=float, default=0.4, help="their d_tilde = 4 D")
    parser.add_argument("--num-layers", type=int, default=3, help="their num_layers (32→32 layers after the first)")
    parser.add_argument("--td-gamma", action="store_true", help="r + γV(s') − V(s), γ = e^{−νΔ}")
    parser.add_argument("--diagonal", action="store_true", help="the paper's loss, not their [k, k] broadcast")
    parser.add_argument("--stationary-sigma", action="store_true", help="σ from its stationary law each episode")
    parser.add_argument(
        "--actor",
        choices=("theirs", "ours"),
        default="theirs",
        help="ours: agent=ap_paper's TanhNormal (gain 5·tanh(x)), softplus scale, zero last layer, gain std 0.5",
    )
    parser.add_argument(
        "--terminate", action="store_true", help="as ours: a learner's episode ends at |s| > max_separation"
    )
    parser.add_argument("--eval-episodes", type=int, default=1000)
    parser.add_argument("--eval-seed-offset", type=int, default=1_000_003)
    parser.add_argument("--self-check", action="store_true", help="check the stacked update against theirs, exit")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    torch.set_num_threads(1)
    if args.self_check:
        self_check()
        return
    if args.phis is None or args.out is None:
        parser.error("--phis and --out are required")
    started = time.perf_counter()
    seeds = [args.seed + j for _ in args.phis for j in range(args.learners)]
    phis = np.repeat(np.array(args.phis, dtype=np.float64), args.learners)
    result = train_learners(seeds, phis, args)
    train_seconds = time.perf_counter() - started
    policy, crashed = result.pop("policy"), result.pop("crashed")
    evals = []
    for i, seed in enumerate(seeds):
        net = policy.net(i)
        if crashed[i] >= 0 or not all(torch.isfinite(p).all() for p in net.parameters()):
            evals.append(dict.fromkeys(("eval_return", "eval_median", "eval_terminated", "eval_gain"), math.nan))
        else:
            evals.append(evaluate(net, args.seed + i + args.eval_seed_offset, args.eval_episodes))
        log.info("learner %d (seed %d): final gain %.3f, %s", i, seed, result["gain"][i, -1], evals[-1])
    arrays = result | {key: np.array([e[key] for e in evals]) for key in evals[0]}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(args.out, crashed=crashed, seeds=np.array(seeds), phi=phis, **arrays)
    meta = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    meta |= {"train_seconds": train_seconds, "seconds": time.perf_counter() - started}
    args.out.with_suffix(".json").write_text(json.dumps(meta, indent=1))
    log.info("done: training %.0f s, in all %.0f s", train_seconds, meta["seconds"])


if __name__ == "__main__":
    main()
