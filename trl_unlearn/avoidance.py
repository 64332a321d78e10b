"""``method=avoid``: steer the agent out of the region, from stored data alone.

Gradient ascent on the agent's own actions has no direction (the expected
gradient of log π over actions drawn from π is zero) and no floor, which is why
the paper's objective either does nothing or collapses the agent (see README).
This method asks the stored data a question it can answer instead: *which action
in this state leads into the region?*

1. Cost-to-go: each stored step gets the discounted share of the coming steps
   spent in the region (:func:`~trl_unlearn.costs.discounted_cost_to_go`).
2. Cost critic: ``Q_c(s, a)`` is regressed on it (:func:`~trl_unlearn.costs.fit_cost_critic`);
   the agent's stochastic actions give both actions in similar states. The
   advantages of a few independently seeded critics are averaged.
3. Reward critic: ``Q_r(s, a)`` is regressed the same way on the one-step
   reward target ``(1 - γ)(r + γ V(s'))`` from the agent's own critic ``V`` (the
   discounted reward-to-go when the agent has no critic), in the cost's units.
4. Target: at every stored state, out of the region or in it (the decisions
   that lead in are mostly taken outside), the policy is tilted away from
   costly actions and towards rewarding ones,
   ``π*(a|s) ∝ π0(a|s) exp(-(A_c(s, a) - w A_r(s, a))/τ)``, with τ set so the mean
   KL(π* ‖ π0) equals a budget (:func:`~trl_unlearn.objectives.edit_target`).
   Without the reward term (``w = 0``) the edit cannot tell a detour that keeps
   the task from one that ends it, and larger budgets collapse the agent
   (README, "Results").
5. Distillation: a few hundred Adam steps of cross-entropy to π* on batches of
   stored states (:class:`~trl_unlearn.objectives.RegionAvoidanceLoss`).

The task is kept because the target stays within the KL budget of the agent's
own policy everywhere, and no environment is stepped.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import ActorValueOperator

from trl_unlearn.agents import Agent
from trl_unlearn.costs import discounted_cost_to_go, fit_cost_critic
from trl_unlearn.objectives import RegionAvoidanceLoss, edit_target
from trl_unlearn.progress import progress_bar
from trl_unlearn.unlearning import NonFiniteError

__all__ = ["AvoidanceConfig", "AvoidanceResult", "avoid", "cost_edited_targets", "reward_targets"]

_CHUNK = 65_536


@dataclass
class AvoidanceConfig:
    steps: int = 500
    lr: float = 1e-3
    batch_size: int = 256
    kl_budget: float = 0.1
    reward_weight: float = 0.0
    beta: float = 0.0
    cost_gamma: float = 0.99
    critic_steps: int = 3000
    critics: int = 3
    critic_lr: float = 1e-3
    critic_hidden: int = 128
    seed: int = 0


@dataclass
class AvoidanceResult:
    agent: Agent
    gradient_steps: int
    critic_gradient_steps: int
    temperature: float
    critic_mse: float
    wall_time_s: float


@torch.no_grad()
def _policy_log_probs(agent: Agent, observation: torch.Tensor) -> torch.Tensor:
    out = []
    for start in range(0, observation.shape[0], _CHUNK):
        chunk = observation[start : start + _CHUNK]
        dist = agent.policy.get_dist(TensorDict({"observation": chunk}, [chunk.shape[0]]))
        out.append(torch.log_softmax(dist.logits, dim=-1))
    return torch.cat(out)


def cost_edited_targets(
    agent: Agent, steps: TensorDictBase, in_region: torch.Tensor, config: AvoidanceConfig
) -> tuple[torch.Tensor, float, float]:
    """Steps 1-4: the target log-probabilities of every stored state, τ and the critic's MSE."""
    observation = steps["observation"].clone()
    action = steps["action"].clone()
    cost_to_go = discounted_cost_to_go(steps["episode"], steps["step"], in_region, config.cost_gamma)
    log_prob = _policy_log_probs(agent, observation)
    cost_advantage, mse = _critic_advantage(observation, action, cost_to_go, log_prob, config)
    advantage = cost_advantage
    if config.reward_weight:
        reward_to_go = reward_targets(agent, steps, config.cost_gamma)
        reward_advantage, _ = _critic_advantage(observation, action, reward_to_go, log_prob, config)
        advantage = cost_advantage - config.reward_weight * reward_advantage
    target, temperature = edit_target(log_prob, advantage, config.kl_budget)
    return target, temperature, mse


def _critic_advantage(
    observation: torch.Tensor,
    action: torch.Tensor,
    target: torch.Tensor,
    log_prob: torch.Tensor,
    config: AvoidanceConfig,
) -> tuple[torch.Tensor, float]:
    """``Q(s, ·) - E_{π0}[Q(s, ·)]`` averaged over ``config.critics`` critics regressed on ``target``.

    The action differences the edit follows are small against the noise of a
    sampled cost-to-go, and one critic's errors decided whether a run removed the
    behaviour or collapsed the agent; the mean of a few independently seeded
    critics does not (README, "Design decisions"). Returns it and the mean MSE.
    """
    q_sum, mse_sum = torch.zeros_like(log_prob), 0.0
    for member in range(config.critics):
        critic, mse = fit_cost_critic(
            observation,
            action,
            target,
            log_prob.shape[-1],
            steps=config.critic_steps,
            lr=config.critic_lr,
            hidden=config.critic_hidden,
            seed=config.seed + 1000 * member,
        )
        with torch.no_grad():
            q_sum += torch.cat([critic(chunk) for chunk in observation.split(_CHUNK)])
        mse_sum += mse
    q = q_sum / config.critics
    return q - (log_prob.exp() * q).sum(-1, keepdim=True), mse_sum / config.critics


@torch.no_grad()
def reward_targets(agent: Agent, steps: TensorDictBase, gamma: float) -> torch.Tensor:
    """``(1 - γ)(r + γ V(s'))`` per stored step, or ``(1 - γ) Σ γ^k r_{t+k}`` without a critic.

    The one-step target through the agent's own critic carries far less noise
    than the sampled reward-to-go, and it does not mistake a truncated episode's
    end for a failure.
    """
    reward = steps["next", "reward"].reshape(-1).float()
    if not isinstance(agent.module, ActorValueOperator):
        return discounted_cost_to_go(steps["episode"], steps["step"], reward, gamma)
    next_observation = steps["next", "observation"]
    terminated = steps["next", "terminated"].reshape(-1).float()
    next_value = torch.cat(
        [
            agent.value(TensorDict({"observation": chunk}, [chunk.shape[0]]))["state_value"].reshape(-1)
            for chunk in next_observation.split(_CHUNK)
        ]
    )
    return (1.0 - gamma) * (reward + gamma * (1.0 - terminated) * next_value)


def avoid(
    agent: Agent,
    steps: TensorDictBase,
    in_region: torch.Tensor,
    config: AvoidanceConfig,
    *,
    on_step: Callable[[int, Agent, dict], None] | None = None,
    every: int = 25,
    progress: bool = True,
) -> AvoidanceResult:
    """Steer ``agent`` (in place) out of the region marked by ``in_region`` over the stored ``steps``."""
    start = time.perf_counter()
    target, temperature, mse = cost_edited_targets(agent, steps, in_region, config)
    observation = steps["observation"]
    loss_module = RegionAvoidanceLoss(agent.policy, beta=config.beta)
    optimizer = torch.optim.Adam(agent.module.parameters(), lr=config.lr)
    generator = torch.Generator().manual_seed(config.seed)
    n = observation.shape[0]
    if on_step is not None:
        on_step(0, agent, {})
    bar = progress_bar(total=config.steps, desc="avoid", unit="step", enabled=progress)
    for step in range(1, config.steps + 1):
        index = torch.randint(n, (config.batch_size,), generator=generator)
        batch = TensorDict(
            {"observation": observation[index], "target_log_prob": target[index]}, [config.batch_size]
        )
        out = loss_module(batch)
        total = out["loss_distill"] + out["loss_anchor"]
        if not torch.isfinite(total):
            raise NonFiniteError(f"the avoidance loss became {total.item()} at step {step}; lower method.lr")
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        optimizer.step()
        bar.update(1)
        if on_step is not None and (step % every == 0 or step == config.steps):
            on_step(step, agent, {key: float(value.detach()) for key, value in out.items()})
    bar.close()
    return AvoidanceResult(
        agent,
        config.steps,
        config.critic_steps * config.critics * (2 if config.reward_weight else 1),
        temperature,
        mse,
        time.perf_counter() - start,
    )
