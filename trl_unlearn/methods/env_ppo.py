"""The paper's env-budget baselines: ``finetune`` (PPO from the agent) and ``retrain`` (PPO from scratch).

Both train on the environment's reward shaped in the region
(:class:`~trl_unlearn.transforms.RegionRewardShaping`) at the pre-training
hyper-parameters (``agent.*``), for ``env_steps`` frames.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torchrl.envs import Compose, TransformedEnv

from trl_unlearn.agents import Agent, new_agent
from trl_unlearn.behaviours import BehaviourMonitor
from trl_unlearn.envs import env_spec, make_env
from trl_unlearn.methods.base import MethodContext, MethodOutcome
from trl_unlearn.training import train_ppo
from trl_unlearn.transforms import RegionRewardShaping
from trl_unlearn.validation import NUMBER, POSITIVE_INT, one_of, setting

__all__ = ["EnvPPOConfig", "run"]


@dataclass
class EnvPPOConfig:
    """Settings of the env-budget baselines; the schema of ``method=finetune`` and ``method=retrain``."""

    name: str = "finetune"
    """the registry entry that runs it: finetune (from the agent) or retrain (from a fresh agent)"""
    env_steps: int = setting(50_000, POSITIVE_INT)
    """environment frames of PPO"""
    shaping: str = setting("replace", one_of("replace", "add"))
    """replace: the reward is `penalty` in the region, as the authors' code does; add: `penalty` is added"""
    penalty: float = setting(-1.0, NUMBER)
    """the region's reward (replace) or its addition to the reward (add)"""
    eval_every_frames: int = setting(2000, POSITIVE_INT)
    """frames between curve points"""
    checkpoint_every: int = setting(50_000, POSITIVE_INT)
    """frames between resumable checkpoints in the run folder"""


def run(ctx: MethodContext) -> MethodOutcome:
    """The runner of ``finetune`` (from the agent) and ``retrain`` (from scratch): PPO on the region-shaped reward."""
    config: EnvPPOConfig = ctx.config
    env_id = ctx.run.env.id
    if config.name == "finetune":
        agent = ctx.agent.clone()
    else:
        spec = env_spec(env_id)
        torch.manual_seed(ctx.run.seed)
        agent = new_agent(spec)
    ppo = replace(ctx.run.ppo(), total_frames=config.env_steps)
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
        update_observation_scale=config.name != "finetune",
    )
    checkpoint.unlink(missing_ok=True)
    env.close()
    extra = {"shaping": {"mode": config.shaping, "penalty": config.penalty}}
    return MethodOutcome(agent, result.gradient_steps, result.env_steps, curve, extra)
