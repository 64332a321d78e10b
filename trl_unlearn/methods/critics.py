"""Values from stored data: discounted signal-to-go, a bootstrapped critic ensemble, fitted Q evaluation.

The cost of a step is 1 when its observation lies in the region. Its discounted
cost-to-go ``(1 - γ) Σ_k γ^k c_{t+k}`` (in [0, 1]: the discounted share of the
coming steps spent in the region) is computed by a reverse scan over each stored
episode, and critics ``Q(s, ·)`` with one output per action are regressed on it
for the action taken. Because the agent's actions are stochastic, the store
holds both actions in similar states, and the critics' difference between them
says which action leads into the region. The same machinery values the env's
reward, so an edited policy's return can be estimated without stepping the env.

The critics form an ensemble trained in one batched call, each member on its own
bootstrap resample of the stored *episodes* (steps within an episode are not
independent). Their spread is therefore the sampling noise of the estimate, which
is what :mod:`trl_unlearn.methods.avoid` needs to move only as far as the evidence goes.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn

__all__ = [
    "CriticEnsemble",
    "action_skill",
    "bootstrap_pools",
    "discounted_cost_to_go",
    "evaluate_policy",
    "fit_critics",
    "policy_value",
]

_CHUNK = 65_536


def discounted_cost_to_go(
    episode: torch.Tensor, step: torch.Tensor, cost: torch.Tensor, gamma: float
) -> torch.Tensor:
    """``(1 - γ) Σ_{k ≥ 0} γ^k c_{t+k}`` within each episode, for flat steps.

    ``episode`` and ``step`` are each step's episode id and index in it; ``cost``
    may be any per-step signal (the region indicator, the env's reward).
    """
    n_episodes = int(episode.max()) + 1
    horizon = int(step.max()) + 1
    padded = torch.zeros(n_episodes, horizon, dtype=torch.float64)
    padded[episode, step] = cost.double()
    to_go = torch.zeros_like(padded)
    running = torch.zeros(n_episodes, dtype=torch.float64)
    for t in reversed(range(horizon)):  # padding past an episode's end holds zeros
        running = padded[:, t] + gamma * running
        to_go[:, t] = running
    return ((1.0 - gamma) * to_go[episode, step]).float()


class CriticEnsemble(nn.Module):
    """``members`` independent two-layer tanh MLPs ``Q(s, ·)``, evaluated as one batched matmul.

    Each member values ``signals`` per-step signals (the region cost, the reward)
    for each of ``n_actions`` actions. ``forward`` maps observations
    ``[N, obs_dim]`` (shared by all members) or ``[members, N, obs_dim]`` (one batch
    each) to ``[members, N, signals, n_actions]``. Parameters are initialised as
    ``nn.Linear`` initialises its own, member by member.

    With ``candidates=True`` (a ``Box`` action, which cannot be enumerated) each input is a
    state and an action side by side, ``obs_dim`` wide, given as ``[N, K, obs_dim]`` (or
    ``[members, N, K, obs_dim]``): ``K`` candidate actions per state. Each member values
    each candidate, ``[members, N, signals, K]``, ``n_actions`` being 1.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        *,
        signals: int = 1,
        hidden: int = 64,
        members: int = 5,
        seed: int = 0,
        candidates: bool = False,
    ):
        super().__init__()
        if candidates and n_actions != 1:
            raise ValueError("a critic of candidate actions values one input at a time: n_actions must be 1")
        generator = torch.Generator().manual_seed(seed)
        self.members, self.signals, self.n_actions = members, signals, n_actions
        self.candidates = candidates
        sizes = [(obs_dim, hidden), (hidden, hidden), (hidden, signals * n_actions)]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in sizes:
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(nn.Parameter(_uniform((members, fan_in, fan_out), bound, generator)))
            self.biases.append(nn.Parameter(_uniform((members, 1, fan_out), bound, generator)))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        if self.candidates:
            n_candidates = observation.shape[-2]
            flat = observation.flatten(-3, -2) if observation.dim() == 4 else observation.flatten(0, 1)
            return self._values(flat).unflatten(1, (-1, n_candidates)).transpose(-1, -2)
        return self._values(observation).unflatten(-1, (self.signals, self.n_actions))

    def _values(self, observation: torch.Tensor) -> torch.Tensor:
        x = observation if observation.dim() == 3 else observation.expand(self.members, *observation.shape)
        last = len(self.weights) - 1
        for layer, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(bias, x, weight)
            if layer < last:
                x = torch.tanh(x)
        return x

    @torch.no_grad()
    def predict(self, observation: torch.Tensor) -> torch.Tensor:
        """``forward`` in chunks, without gradients: ``[members, N, signals, n_actions]`` (or ``K``)."""
        rows = max(1, _CHUNK // observation.shape[1]) if self.candidates else _CHUNK
        return torch.cat([self(chunk) for chunk in observation.split(rows)], dim=1)


def _uniform(shape: tuple[int, ...], bound: float, generator: torch.Generator) -> torch.Tensor:
    return (torch.rand(shape, generator=generator) * 2.0 - 1.0) * bound


def bootstrap_pools(episode: torch.Tensor, members: int, seed: int = 0) -> list[torch.Tensor]:
    """For each member, the step indices of a bootstrap resample of the episodes (with repeats).

    With one member the pool is every step once: a single critic sees all the data.
    """
    n_steps = episode.shape[0]
    if members == 1:
        return [torch.arange(n_steps)]
    generator = torch.Generator().manual_seed(seed)
    n_episodes = int(episode.max()) + 1
    pools = []
    for _ in range(members):
        drawn = torch.randint(n_episodes, (n_episodes,), generator=generator)
        repeats = torch.bincount(drawn, minlength=n_episodes)[episode]
        pools.append(torch.repeat_interleave(torch.arange(n_steps), repeats))
    return pools


def action_skill(
    q: torch.Tensor,
    action: torch.Tensor,
    target: torch.Tensor,
    policy: torch.Tensor,
    episode: torch.Tensor,
    pools: list[torch.Tensor],
    scored: torch.Tensor | None = None,
    taken: torch.Tensor | None = None,
) -> tuple[float, float]:
    """How much better ``Q_m(s, a)`` predicts ``target`` than ``V_m(s) = Σ_a π(a|s) Q_m(s, a)``
    on the episodes member ``m`` never saw: the mean and standard error, over those
    episodes, of the per-step reduction of the squared error.

    A critic whose action dependence is noise does no better out of bag than its
    own state value, so the mean is then at or below zero. ``q`` is each member's
    prediction ``[members, N, n_actions]``, ``target`` and ``episode`` are ``[N]``;
    ``scored`` (a step mask, by default every step) limits the score to the steps
    where the answer is to be used. ``taken`` (``[members, N]``) is each member's
    ``Q_m(s, a)`` of the taken action where it is not one of ``q``'s columns (a ``Box``
    action, ``q`` then valuing candidates drawn from the policy, ``policy`` their weights).
    """
    n_episodes = int(episode.max()) + 1
    gains = []
    for member, pool in enumerate(pools):
        counted = ~torch.isin(episode, episode[pool].unique())
        if scored is not None:
            counted &= scored
        taken_value = (
            q[member].gather(-1, action.unsqueeze(-1)).squeeze(-1) if taken is None else taken[member]
        )
        value = (q[member] * policy).sum(-1)
        gain = ((value - target) ** 2 - (taken_value - target) ** 2)[counted]
        per_episode = torch.bincount(episode[counted], weights=gain.double(), minlength=n_episodes)
        steps = torch.bincount(episode[counted], minlength=n_episodes)
        gains.append(per_episode[steps > 0] / steps[steps > 0])
    pooled = torch.cat(gains)
    if pooled.numel() < 2:
        return float(pooled.sum()), float("inf")
    return float(pooled.mean()), float(pooled.std() / math.sqrt(pooled.numel()))


def _draw(pools: list[torch.Tensor], batch_size: int, generator: torch.Generator) -> torch.Tensor:
    """One minibatch of step indices per member, each from its own pool: ``[members, batch_size]``."""
    return torch.stack(
        [pool[torch.randint(pool.numel(), (batch_size,), generator=generator)] for pool in pools]
    )


def _taken(q: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``Q(s, a)`` of the taken actions: ``[members, B, signals, n_actions]`` -> ``[members, B, signals]``."""
    index = action.unsqueeze(-1).unsqueeze(-1).expand(*q.shape[:-1], 1)
    return q.gather(-1, index).squeeze(-1)


def fit_critics(
    observation: torch.Tensor,
    action: torch.Tensor,
    target: torch.Tensor,
    n_actions: int,
    pools: list[torch.Tensor],
    *,
    steps: int = 3000,
    lr: float = 1e-3,
    batch_size: int = 1024,
    hidden: int = 64,
    seed: int = 0,
    candidates: bool = False,
) -> tuple[CriticEnsemble, torch.Tensor]:
    """Regress ``Q_m(s, a)`` on ``target`` (``[N, signals]``) at the stored ``(s, a)`` of member ``m``'s pool.

    With ``candidates`` (a ``Box`` action), ``observation`` is ``[N, 1, obs_dim + action_dim]``,
    each stored state beside its action, ``action`` all zeros and ``n_actions`` 1: a critic
    that values any state and action (:class:`CriticEnsemble`).

    One Adam over the stacked parameters is the members' own Adams side by side
    (Adam is elementwise and the members' losses are summed). Returns the
    ensemble and each member's last minibatch MSE.
    """
    generator = torch.Generator().manual_seed(seed)
    critics = CriticEnsemble(
        observation.shape[-1],
        n_actions,
        signals=target.shape[-1],
        hidden=hidden,
        members=len(pools),
        seed=seed,
        candidates=candidates,
    )
    optimizer = torch.optim.Adam(critics.parameters(), lr=lr)
    mse = torch.full((len(pools),), float("nan"))
    for _ in range(steps):
        index = _draw(pools, batch_size, generator)
        error = (_taken(critics(observation[index]), action[index]) - target[index]) ** 2
        mse = error.detach().mean((1, 2))
        optimizer.zero_grad(set_to_none=True)
        error.mean((1, 2)).sum().backward()
        optimizer.step()
    return critics.eval(), mse


def evaluate_policy(
    critics: CriticEnsemble,
    observation: torch.Tensor,
    action: torch.Tensor,
    next_observation: torch.Tensor,
    signal: torch.Tensor,
    terminated: torch.Tensor,
    next_policy: torch.Tensor,
    pools: list[torch.Tensor],
    *,
    gamma: float,
    steps: int = 1000,
    lr: float = 6e-4,
    batch_size: int = 1024,
    target_every: int = 50,
    seed: int = 0,
    next_known: torch.Tensor | None = None,
) -> CriticEnsemble:
    """Fitted Q evaluation of another policy's discounted ``signal``-to-go (``[N, signals]``) on stored transitions.

    A copy of ``critics`` is regressed on
    ``(1 - γ) c(s) + γ (1 - terminated) Σ_a' π(a'|s') Q̄(s', a')``, with ``Q̄`` a
    copy refreshed every ``target_every`` steps and ``next_policy`` the policy's
    action probabilities at each ``s'``; each member on its own pool. Unlike the
    Monte-Carlo signal-to-go, this needs no episode of the new policy: each stored
    step says where its action led. ``next_known`` (``[N, signals, n_actions]``) is a
    part of ``Q(s', ·)`` known without learning, added to ``Q̄`` in the target: the
    critics then learn the rest. For critics of candidate actions (a ``Box`` action),
    ``next_observation`` holds ``K`` candidates at each ``s'``, ``[N, K, obs_dim + action_dim]``,
    and ``next_policy`` the evaluated policy's weights on them, ``[N, K]``.
    """
    generator = torch.Generator().manual_seed(seed)
    critics = copy.deepcopy(critics).train()
    frozen = copy.deepcopy(critics)
    optimizer = torch.optim.Adam(critics.parameters(), lr=lr)
    continuing = (1.0 - terminated.float()).unsqueeze(-1)
    for step in range(steps):
        if step % target_every == 0:
            frozen.load_state_dict(critics.state_dict())
        index = _draw(pools, batch_size, generator)
        with torch.no_grad():
            next_q = frozen(next_observation[index])
            if next_known is not None:
                next_q = next_q + next_known[index]
            next_value = (next_policy[index].unsqueeze(-2) * next_q).sum(-1)
            target = (1.0 - gamma) * signal[index] + gamma * continuing[index] * next_value
        loss = ((_taken(critics(observation[index]), action[index]) - target) ** 2).mean((1, 2)).sum()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return critics.eval()


def policy_value(
    critics: CriticEnsemble,
    observation: torch.Tensor,
    policy: torch.Tensor,
    known: torch.Tensor | None = None,
) -> torch.Tensor:
    """Each member's mean ``Σ_a π(a|s) Q_m(s, a)`` over the given states: ``[members, signals]``.

    ``known`` (``[N, signals, n_actions]``) is a part of ``Q`` the critics do not learn, added to theirs.
    """
    q = critics.predict(observation)
    if known is not None:
        q = q + known
    return (q * policy.unsqueeze(-2)).sum(-1).mean(1)
