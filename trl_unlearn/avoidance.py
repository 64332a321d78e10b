"""``method=avoid``: steer the agent out of the region, from stored data alone.

Gradient ascent on the agent's own actions has no direction (the expected
gradient of log π over actions drawn from π is zero) and no floor, which is why
the paper's objective either does nothing or collapses the agent (see README).
This method asks the stored data a question it can answer instead: *which action
in this state leads into the region?*

1. Cost-to-go: each stored step gets the discounted share of the coming steps
   spent in the region (:func:`~trl_unlearn.costs.discounted_cost_to_go`).
   Optionally, leaving the stored data's central box (per observation
   dimension, quantiles ``q`` and ``1 - q``) costs as much as the region: the
   data cannot say whether the task survives out there, so the edited policy
   must not go there (a pessimism term, as in offline RL).
2. Cost critics: ``Q_c(s, a)`` is regressed on it (:func:`~trl_unlearn.costs.fit_cost_critic`);
   the agent's stochastic actions give both actions in similar states. The
   advantages of a few independently seeded critics are averaged.
3. Target: at every stored state, out of the region or in it (the decisions
   that lead in are mostly taken outside), the policy is tilted away from
   costly actions, ``π*(a|s) ∝ π(a|s) exp(-A_c(s, a)/τ)``, with τ set so the mean
   KL(π* ‖ π) equals a budget (:func:`~trl_unlearn.objectives.edit_target`).
   With ``editable``, only the marked states are tilted (the region's
   neighbourhood, ``region.neighbourhood``), the budget being their mean KL;
   elsewhere the target is the policy.
4. Distillation: Adam steps of cross-entropy to π* on batches of stored states
   (:class:`~trl_unlearn.objectives.RegionAvoidanceLoss`).
5. With ``rounds > 1``, policy iteration: the critics are re-fitted to the new
   policy's cost by fitted Q evaluation on the stored transitions
   (:func:`~trl_unlearn.costs.evaluate_policy_cost`), and steps 3-4 repeat from
   the new policy. A single edit only improves on the original policy's future;
   each round corrects the critic for the policy that now acts.

The task is kept because each target stays within the KL budget of the policy
it edits, and no environment is stepped.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase

from trl_unlearn.agents import Agent
from trl_unlearn.costs import CostCritic, discounted_cost_to_go, evaluate_policy_cost, fit_cost_critic
from trl_unlearn.objectives import RegionAvoidanceLoss, edit_target
from trl_unlearn.progress import progress_bar
from trl_unlearn.unlearning import NonFiniteError

__all__ = ["AvoidanceConfig", "AvoidanceResult", "avoid", "costly_steps"]

_CHUNK = 65_536


@dataclass
class AvoidanceConfig:
    steps: int = 500  # policy steps in all, split evenly over the rounds
    lr: float = 1e-3
    batch_size: int = 256
    kl_budget: float = 0.1  # per round
    rounds: int = 2
    support_quantile: float = 0.01
    beta: float = 0.0
    cost_gamma: float = 0.99
    critic_steps: int = 3000
    critics: int = 3
    critic_lr: float = 1e-3
    critic_hidden: int = 64
    evaluation_steps: int = 2000  # fitted-Q-evaluation steps per critic in each later round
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
    return torch.cat(
        [
            torch.log_softmax(
                agent.policy.get_dist(TensorDict({"observation": chunk}, [chunk.shape[0]])).logits, dim=-1
            )
            for chunk in observation.split(_CHUNK)
        ]
    )


def costly_steps(observation: torch.Tensor, in_region: torch.Tensor, support_quantile: float) -> torch.Tensor:
    """The steps that cost: in the region, or (with ``support_quantile``) outside the data's central box."""
    if not support_quantile:
        return in_region
    sample = observation[:: max(1, observation.shape[0] // 100_000)]  # torch.quantile caps its input size
    low = torch.quantile(sample, support_quantile, dim=0)
    high = torch.quantile(sample, 1.0 - support_quantile, dim=0)
    return in_region | ((observation < low) | (observation > high)).any(-1)


@torch.no_grad()
def _advantage(critics: list[CostCritic], observation: torch.Tensor, log_prob: torch.Tensor) -> torch.Tensor:
    """``Q(s, ·) - E_π[Q(s, ·)]`` of the critics' mean Q."""
    q = torch.stack([torch.cat([critic(chunk) for chunk in observation.split(_CHUNK)]) for critic in critics])
    q = q.mean(0)
    return q - (log_prob.exp() * q).sum(-1, keepdim=True)


def avoid(
    agent: Agent,
    steps: TensorDictBase,
    in_region: torch.Tensor,
    config: AvoidanceConfig,
    *,
    on_step: Callable[[int, Agent, dict], None] | None = None,
    every: int = 25,
    progress: bool = True,
    editable: torch.Tensor | None = None,
) -> AvoidanceResult:
    """Steer ``agent`` (in place) out of the region marked by ``in_region`` over the stored ``steps``.

    ``editable`` (a step mask, by default every step) says at which stored states
    the policy may change; the KL budget is their mean KL.
    """
    start = time.perf_counter()
    observation = steps["observation"].clone()
    action = steps["action"].clone()
    cost = costly_steps(observation, in_region, config.support_quantile)
    cost_to_go = discounted_cost_to_go(steps["episode"], steps["step"], cost, config.cost_gamma)
    fitted = [
        fit_cost_critic(
            observation,
            action,
            cost_to_go,
            int(agent.metadata["n_actions"]),
            steps=config.critic_steps,
            lr=config.critic_lr,
            hidden=config.critic_hidden,
            seed=config.seed + 1000 * member,
        )
        for member in range(config.critics)
    ]
    critics = [critic for critic, _ in fitted]
    mse = sum(error for _, error in fitted) / config.critics
    critic_steps = config.critic_steps * config.critics
    if config.rounds > 1:
        next_observation = steps["next", "observation"].clone()
        terminated = steps["next", "terminated"].reshape(-1).clone()

    generator = torch.Generator().manual_seed(config.seed)
    n = observation.shape[0]
    per_round = [
        config.steps // config.rounds + (r < config.steps % config.rounds) for r in range(config.rounds)
    ]
    if on_step is not None:
        on_step(0, agent, {})
    bar = progress_bar(total=config.steps, desc="avoid", unit="step", enabled=progress)
    step = 0
    for round_index, round_steps in enumerate(per_round):
        log_prob = _policy_log_probs(agent, observation)
        if round_index > 0:
            next_policy = _policy_log_probs(agent, next_observation).exp()
            critics = [
                evaluate_policy_cost(
                    critic,
                    observation,
                    action,
                    next_observation,
                    cost.float(),
                    terminated,
                    next_policy,
                    gamma=config.cost_gamma,
                    steps=config.evaluation_steps,
                    seed=config.seed + 1000 * member + round_index,
                )
                for member, critic in enumerate(critics)
            ]
            critic_steps += config.evaluation_steps * config.critics
        advantage = _advantage(critics, observation, log_prob)
        if editable is None:
            target, temperature = edit_target(log_prob, advantage, config.kl_budget)
        else:
            # The budget is the mean KL over the states the edit may touch.
            target = log_prob.clone()
            target[editable], temperature = edit_target(
                log_prob[editable], advantage[editable], config.kl_budget
            )
        loss_module = RegionAvoidanceLoss(agent.policy, beta=config.beta)
        optimizer = torch.optim.Adam(agent.module.parameters(), lr=config.lr)
        for _ in range(round_steps):
            step += 1
            index = torch.randint(n, (config.batch_size,), generator=generator)
            batch = TensorDict(
                {"observation": observation[index], "target_log_prob": target[index]}, [config.batch_size]
            )
            out = loss_module(batch)
            total = out["loss_distill"] + out["loss_anchor"]
            if not torch.isfinite(total):
                raise NonFiniteError(
                    f"the avoidance loss became {total.item()} at step {step}; lower method.lr"
                )
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()
            bar.update(1)
            if on_step is not None and (step % every == 0 or step == config.steps):
                on_step(step, agent, {key: float(value.detach()) for key, value in out.items()})
    bar.close()
    return AvoidanceResult(agent, step, critic_steps, temperature, mse, time.perf_counter() - start)
