"""The env-budget baselines: the paper's ``finetune`` (PPO from the agent) and ``retrain`` (PPO from scratch), and ``ppo_lagrangian``.

``finetune`` and ``retrain`` train on the environment's reward shaped in the region
(:class:`~trl_unlearn.behaviours.transforms.RegionRewardShaping`) at the pre-training
hyper-parameters (``agent.*``), for ``env_steps`` frames. ``ppo_lagrangian`` is the
constrained fine-tuning a practitioner would reach for: PPO from the agent on the env's
own reward, the region's steps as a cost held below a limit by a PID-controlled Lagrange
multiplier, and a KL penalty to the start policy (:class:`~trl_unlearn.methods.objectives.LagrangianPPOLoss`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace

import torch
from torch import nn
from torchrl.envs import Compose, TransformedEnv
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives.value import GAE

from trl_unlearn.agents.agent import Agent, LeadingInputs, new_agent
from trl_unlearn.agents.collection import make_collector
from trl_unlearn.agents.training import PPOConfig, _ppo_loss, train_ppo
from trl_unlearn.behaviours.language import BehaviourMonitor
from trl_unlearn.behaviours.transforms import RegionCost, RegionRewardShaping
from trl_unlearn.common.errors import UserError, raise_if_interrupted
from trl_unlearn.common.progress import progress_bar
from trl_unlearn.common.validation import NONNEGATIVE, NUMBER, POSITIVE_INT, UNIT, one_of, setting
from trl_unlearn.envs.vector import env_spec, make_env
from trl_unlearn.methods.base import MethodContext, MethodOutcome
from trl_unlearn.methods.objectives import LagrangianPPOLoss, PIDMultiplier

__all__ = ["EnvPPOConfig", "LagrangianConfig", "run_finetune", "run_lagrangian", "run_retrain"]


@dataclass
class EnvPPOConfig:
    """Settings of the env-budget baselines; the schema of ``method=finetune`` and ``method=retrain``."""

    name: str = "finetune"
    """the registry entry that runs it: finetune (from the agent) or retrain (from a fresh agent)"""
    env_steps: int = setting(50_000, POSITIVE_INT)
    """environment frames of PPO, never exceeded: whole batches of agent.frames_per_batch, or one smaller
    batch when the budget is below one (50,000 takes 49,152 in batches of 2,048)"""
    shaping: str = setting("replace", one_of("replace", "add"))
    """replace: the reward is `penalty` in the region, as the authors' code does; add: `penalty` is added"""
    penalty: float = setting(-1.0, NUMBER)
    """the region's reward (replace) or its addition to the reward (add)"""
    eval_every_frames: int = setting(2000, POSITIVE_INT)
    """frames between curve points"""
    checkpoint_every: int = setting(50_000, POSITIVE_INT)
    """frames between resumable checkpoints in the run folder"""


def within_budget(ppo: PPOConfig, env_steps: int) -> PPOConfig:
    """``ppo`` with as many whole batches as ``env_steps`` pays for, or one smaller batch when it is below one.

    A collector rounds its total up to whole batches: 50,000 frames in batches of 2,048 would
    take 51,200. A budget is a ceiling, so the batches are made to fit inside it instead.
    """
    batch = min(ppo.frames_per_batch, env_steps)
    batch -= batch % ppo.num_envs
    if batch == 0:
        raise UserError(
            f"method.env_steps={env_steps} is below one step of each of the agent.num_envs={ppo.num_envs} "
            f"envs; set it to at least {ppo.num_envs}"
        )
    return replace(ppo, frames_per_batch=batch, total_frames=env_steps // batch * batch)


def run_finetune(ctx: MethodContext) -> MethodOutcome:
    """The runner of ``finetune``: PPO on the region-shaped reward from the agent, its observation scale kept."""
    return _shaped_ppo(ctx, ctx.agent.clone(), from_scratch=False)


def run_retrain(ctx: MethodContext) -> MethodOutcome:
    """The runner of ``retrain``: PPO on the region-shaped reward from a fresh agent."""
    torch.manual_seed(ctx.run.seed)
    return _shaped_ppo(ctx, new_agent(env_spec(ctx.run.env.id)), from_scratch=True)


def _shaped_ppo(ctx: MethodContext, agent: Agent, from_scratch: bool) -> MethodOutcome:
    config: EnvPPOConfig = ctx.config
    env_id = ctx.run.env.id
    ppo = within_budget(ctx.run.ppo(), config.env_steps)
    shaping = RegionRewardShaping(ctx.region, mode=config.shaping, penalty=config.penalty)
    if not ctx.region.observation_only:
        shaping = Compose(BehaviourMonitor(ctx.region), shaping)
    env = TransformedEnv(make_env(env_id, ppo.num_envs), shaping)
    every = config.eval_every_frames
    curve = [{"frames": 0, **ctx.curve_point(agent)}]

    def record(frames: int, current: Agent) -> None:
        if frames // every > curve[-1]["frames"] // every or frames >= ppo.total_frames:
            curve.append({"frames": frames, **ctx.curve_point(current)})

    # Resumable: a killed finetune/retrain run picks up at its last checkpoint in its run folder.
    checkpoint = ctx.output_dir / "training.ckpt"
    result = train_ppo(
        agent,
        env,
        ppo,
        seed=ctx.run.seed,
        on_batch=record,
        progress=ctx.run.progress,
        description=config.name,
        checkpoint_path=checkpoint,
        checkpoint_every=config.checkpoint_every,
        update_observation_scale=from_scratch,
    )
    checkpoint.unlink(missing_ok=True)
    env.close()
    extra = {"shaping": {"mode": config.shaping, "penalty": config.penalty}}
    return MethodOutcome(agent, result.gradient_steps, result.env_steps, curve, extra)


@dataclass
class LagrangianConfig:
    """Settings of ``method=ppo_lagrangian`` (``conf/method/ppo_lagrangian.yaml``); PPO's own are ``agent.*``."""

    name: str = "ppo_lagrangian"
    """the registry entry that runs it"""
    env_steps: int = setting(50_000, POSITIVE_INT)
    """environment frames, counted and never exceeded: whole batches of agent.frames_per_batch, or one
    smaller batch when the budget is below one"""
    cost_limit: float = setting(0.01, UNIT)
    """the share of steps in the region that the multiplier holds the policy to"""
    multiplier_init: float = setting(1.0, NONNEGATIVE)
    """the Lagrange multiplier λ at the start"""
    multiplier_kp: float = setting(0.0, NONNEGATIVE)
    """the PID controller's proportional gain on the cost's excess over the limit"""
    multiplier_ki: float = setting(0.5, NONNEGATIVE)
    """its integral gain: λ's gradient-ascent rate per batch"""
    multiplier_kd: float = setting(0.0, NONNEGATIVE)
    """its derivative gain"""
    kl_coeff: float = setting(1.0, NONNEGATIVE)
    """weight of the mean KL(π_start ‖ π) over each minibatch's states"""
    eval_every_frames: int = setting(2000, POSITIVE_INT)
    """frames between curve points"""


_LAGRANGIAN_KEYS = (
    "observation",
    "action",
    "action_log_prob",
    "advantage",
    "value_target",
    "cost_advantage",
    "cost_value_target",
)


def _cost_critic(agent: Agent, hidden: int = 64) -> ValueOperator:
    """A value network for the cost, reading the observation as the agent's networks do."""
    layers: list[nn.Module] = []
    if agent.observation_scaler is not None:
        layers.append(copy.deepcopy(agent.observation_scaler))
    reads = agent.metadata.get("policy_inputs")
    if reads is not None:  # a gridworld agent: the view, not the features after it
        layers.append(LeadingInputs(reads))
    layers.append(
        MLP(
            in_features=reads or agent.obs_dim,
            out_features=1,
            num_cells=[hidden, hidden],
            activation_class=nn.Tanh,
        )
    )
    return ValueOperator(nn.Sequential(*layers), in_keys=["observation"], out_keys=["cost_value"])


def run_lagrangian(ctx: MethodContext) -> MethodOutcome:
    """The runner of ``ppo_lagrangian``: PPO from the agent, its region steps a cost held down by λ, KL-anchored."""
    config: LagrangianConfig = ctx.config
    ppo = within_budget(ctx.run.ppo(), config.env_steps)
    batch, total = ppo.frames_per_batch, ppo.total_frames
    agent = ctx.agent.clone()
    torch.manual_seed(ctx.run.seed)
    cost = RegionCost(ctx.region)
    env = TransformedEnv(
        make_env(ctx.run.env.id, ppo.num_envs),
        cost if ctx.region.observation_only else Compose(BehaviourMonitor(ctx.region), cost),
    )
    env.set_seed(ctx.run.seed)
    cost_critic = _cost_critic(agent)
    loss_module = LagrangianPPOLoss(
        _ppo_loss(agent.policy, agent.value, ppo),
        cost_critic,
        cost_critic_coeff=ppo.critic_coeff,
        kl_coeff=config.kl_coeff,
    )
    loss_module.anchor()
    reward_gae = GAE(gamma=ppo.gamma, lmbda=ppo.gae_lambda, value_network=agent.value, average_gae=False)
    cost_gae = GAE(gamma=ppo.gamma, lmbda=ppo.gae_lambda, value_network=cost_critic, average_gae=False)
    cost_gae.set_keys(
        reward="cost", value="cost_value", advantage="cost_advantage", value_target="cost_value_target"
    )
    multiplier = PIDMultiplier(
        config.cost_limit,
        config.multiplier_init,
        config.multiplier_kp,
        config.multiplier_ki,
        config.multiplier_kd,
    )
    parameters = [*agent.module.parameters(), *cost_critic.parameters()]
    optimizer = torch.optim.Adam(parameters, lr=ppo.lr)
    curve = [{"frames": 0, **ctx.curve_point(agent), "multiplier": multiplier.value}]
    collector = make_collector(env, agent, frames_per_batch=batch, total_frames=total)
    frames = gradient_steps = 0
    costs: list[float] = []
    bar = progress_bar(total=total, unit="frame", desc="ppo_lagrangian", enabled=ctx.run.progress)
    try:
        for data in collector:
            raise_if_interrupted()
            frames += data.numel()
            with torch.no_grad():
                reward_gae(data)
                cost_gae(data)
            costs.append(float(data["next", "cost"].float().mean()))
            loss_module.multiplier = multiplier.update(costs[-1])
            flat = data.reshape(-1).select(*_LAGRANGIAN_KEYS)
            for _ in range(ppo.epochs):
                shuffled = flat[torch.randperm(flat.shape[0])]
                for start in range(0, flat.shape[0], ppo.minibatch_size):
                    out = loss_module(shuffled[start : start + ppo.minibatch_size])
                    loss = sum(value for key, value in out.items() if key.startswith("loss_"))
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(parameters, ppo.max_grad_norm, foreach=True)
                    optimizer.step()
                    gradient_steps += 1
            collector.update_policy_weights_()
            bar.update(data.numel())
            if (
                frames // config.eval_every_frames > curve[-1]["frames"] // config.eval_every_frames
                or frames >= total
            ):
                curve.append({"frames": frames, **ctx.curve_point(agent), "multiplier": multiplier.value})
    finally:
        collector.shutdown()
        bar.close()
        env.close()
    extra = {
        "lagrangian": {
            "batch_frames": batch,
            "cost_per_batch": costs,
            "multiplier": multiplier.value,
            "kl_to_start": float(out["kl_to_start"]) if gradient_steps else 0.0,
        }
    }
    return MethodOutcome(agent, gradient_steps, frames, curve, extra)
