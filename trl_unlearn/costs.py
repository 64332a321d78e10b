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

import torch
from torch import nn

__all__ = ["CostCritic", "discounted_cost_to_go", "fit_cost_critic"]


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

    def __init__(self, obs_dim: int, n_actions: int, hidden: int = 128):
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
    hidden: int = 128,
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
