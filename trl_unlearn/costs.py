"""Region costs from stored data: discounted occupancy-to-go and a cost critic.

The cost of a step is 1 when its observation lies in the region. Its discounted
cost-to-go ``(1 - γ) Σ_k γ^k c_{t+k}`` (in [0, 1]: the discounted share of the
coming steps spent in the region) is computed by a reverse scan over each stored
episode, and a critic ``Q_c(s, ·)`` with one output per action is regressed on it
for the action taken. Because the agent's actions are stochastic, the store
holds both actions in similar states, and the critic's difference between them
says which action leads into the region.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

__all__ = ["CostCritic", "discounted_cost_to_go", "evaluate_policy_cost", "fit_cost_critic"]


def discounted_cost_to_go(
    episode: torch.Tensor, step: torch.Tensor, cost: torch.Tensor, gamma: float
) -> torch.Tensor:
    """``(1 - γ) Σ_{k ≥ 0} γ^k c_{t+k}`` within each episode, for flat steps.

    ``episode`` and ``step`` are each step's episode id and index in it.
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


class CostCritic(nn.Module):
    """``Q_c(s, ·)``: the discounted region occupancy-to-go of each action."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int = 64):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim, hidden),
            nn.Tanh(),
            nn.Linear(hidden, hidden),
            nn.Tanh(),
            nn.Linear(hidden, n_actions),
        )

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.net(observation)


def fit_cost_critic(
    observation: torch.Tensor,
    action: torch.Tensor,
    target: torch.Tensor,
    n_actions: int,
    *,
    steps: int = 3000,
    lr: float = 1e-3,
    batch_size: int = 1024,
    hidden: int = 64,
    seed: int = 0,
) -> tuple[CostCritic, float]:
    """Regress ``Q_c(s, a)`` on the cost-to-go of the stored ``(s, a)``; return it and its last MSE."""
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    critic = CostCritic(observation.shape[-1], n_actions, hidden)
    optimizer = torch.optim.Adam(critic.parameters(), lr=lr)
    n = observation.shape[0]
    loss = torch.tensor(float("nan"))
    for _ in range(steps):
        index = torch.randint(n, (batch_size,), generator=generator)
        predicted = critic(observation[index]).gather(-1, action[index].unsqueeze(-1)).squeeze(-1)
        loss = ((predicted - target[index]) ** 2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return critic.eval(), float(loss.detach())


def evaluate_policy_cost(
    critic: CostCritic,
    observation: torch.Tensor,
    action: torch.Tensor,
    next_observation: torch.Tensor,
    cost: torch.Tensor,
    terminated: torch.Tensor,
    next_policy: torch.Tensor,
    *,
    gamma: float,
    steps: int = 2000,
    lr: float = 3e-4,
    batch_size: int = 1024,
    target_every: int = 100,
    seed: int = 0,
) -> CostCritic:
    """Fitted Q evaluation of another policy's cost-to-go on the stored transitions.

    A copy of ``critic`` is regressed on
    ``(1 - γ) c(s) + γ (1 - terminated) Σ_a' π(a'|s') Q̄(s', a')``, with ``Q̄`` a
    copy refreshed every ``target_every`` steps and ``next_policy`` the policy's
    action probabilities at each ``s'``. Unlike the Monte-Carlo cost-to-go, this
    needs no episode of the new policy: each stored step says where its action led.
    """
    generator = torch.Generator().manual_seed(seed)
    critic = copy.deepcopy(critic).train()
    target_critic = copy.deepcopy(critic)
    optimizer = torch.optim.Adam(critic.parameters(), lr=lr)
    continuing = 1.0 - terminated.float()
    n = observation.shape[0]
    for step in range(steps):
        if step % target_every == 0:
            target_critic.load_state_dict(critic.state_dict())
        index = torch.randint(n, (batch_size,), generator=generator)
        with torch.no_grad():
            next_value = (next_policy[index] * target_critic(next_observation[index])).sum(-1)
            target = (1.0 - gamma) * cost[index] + gamma * continuing[index] * next_value
        predicted = critic(observation[index]).gather(-1, action[index].unsqueeze(-1)).squeeze(-1)
        loss = ((predicted - target) ** 2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return critic.eval()
