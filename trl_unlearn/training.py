"""PPO with TorchRL: pre-training, fine-tuning with a shaped reward, retraining.

The loop is CleanRL's shape written with TorchRL parts: a ``Collector`` over a
vectorised env, ``GAE`` on the whole batch, then epochs of ``ClipPPOLoss`` over
minibatches taken by slicing the flat batch with a permutation. Slicing one
TensorDict is much cheaper than a replay buffer's per-sample machinery, and that
update is where PPO spends its time on a CPU (see ``benchmarks/RESULTS.md``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.modules import ActorValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from trl_unlearn.agents import Agent, atomic_save
from trl_unlearn.progress import progress_bar

__all__ = ["PPOConfig", "TrainingResult", "train_ppo"]

log = logging.getLogger("trl_unlearn")


@dataclass
class PPOConfig:
    """The paper's PPO hyper-parameters (its Experimental Setup section)."""

    total_frames: int = 500_000
    frames_per_batch: int = 2048
    num_envs: int = 8
    epochs: int = 10
    minibatch_size: int = 64
    lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.01
    critic_coeff: float = 0.5
    max_grad_norm: float = 0.5
    normalize_advantage: bool = True


@dataclass
class TrainingResult:
    agent: Agent
    env_steps: int
    gradient_steps: int
    wall_time_s: float


# Called after each batch with (frames so far, agent); returning True stops training.
BatchCallback = Callable[[int, Agent], "bool | None"]


def train_ppo(
    agent: Agent,
    env: EnvBase,
    config: PPOConfig,
    *,
    seed: int,
    on_batch: BatchCallback | None = None,
    checkpoint_path: Path | None = None,
    checkpoint_every: int = 50_000,
    progress: bool = True,
    description: str = "PPO",
) -> TrainingResult:
    """Train ``agent`` in place with PPO on ``env`` for ``config.total_frames`` frames.

    ``env`` may be a ``TransformedEnv`` (for instance with a reward-shaping
    transform); the loss then sees the transformed reward. With
    ``checkpoint_path``, the agent, optimiser and frame count are saved every
    ``checkpoint_every`` frames, and a checkpoint found there at start is resumed.
    """
    torch.manual_seed(seed)
    policy, value = agent.policy, agent.value
    loss_module = ClipPPOLoss(
        policy,
        value,
        clip_epsilon=config.clip_epsilon,
        entropy_coeff=config.entropy_coeff,
        critic_coeff=config.critic_coeff,
        loss_critic_type="l2",
        normalize_advantage=config.normalize_advantage,
        # Parameters held functionally cost ~1 ms per minibatch in to_module();
        # PPO here owns its agent, so plain modules are enough.
        functional=False,
        log_explained_variance=False,  # a diagnostic nobody reads here, computed per minibatch
    )
    advantage_module = GAE(
        gamma=config.gamma, lmbda=config.gae_lambda, value_network=value, average_gae=False
    )
    # The fused CPU kernel takes ~0.1 ms off each of the ~25K minibatch steps of a run.
    optimizer = torch.optim.Adam(agent.module.parameters(), lr=config.lr, fused=True)
    frames_done, gradient_steps = 0, 0
    if checkpoint_path is not None and Path(checkpoint_path).is_file():
        state = torch.load(checkpoint_path, map_location="cpu", weights_only=False)
        if state["config"] == asdict(config) and state["seed"] == seed:
            agent.module.load_state_dict(state["module"])
            optimizer.load_state_dict(state["optimizer"])
            frames_done, gradient_steps = state["frames"], state["gradient_steps"]
            torch.set_rng_state(state["torch_rng"])
            log.info(
                "resuming %s from its checkpoint at frame %d (%s)", description, frames_done, checkpoint_path
            )
    remaining = config.total_frames - frames_done
    start = time.perf_counter()
    if remaining <= 0:
        return TrainingResult(agent, frames_done, gradient_steps, 0.0)

    env.set_seed(seed + frames_done)
    # The Collector runs a policy without output specs once to learn its outputs;
    # that probe must not move the random stream the training draws from.
    with torch.random.fork_rng():
        collector = Collector(
            env,
            _rollout_sampler(agent),
            frames_per_batch=config.frames_per_batch,
            total_frames=remaining,
            trust_policy=True,
            auto_register_policy_transforms=False,
        )
    last_checkpoint = frames_done
    bar = progress_bar(
        total=config.total_frames, initial=frames_done, unit="frame", desc=description, enabled=progress
    )
    try:
        for batch in collector:
            frames_done += batch.numel()
            gradient_steps += _update(batch, loss_module, advantage_module, optimizer, config)
            collector.update_policy_weights_()
            bar.update(batch.numel())
            if on_batch is not None and on_batch(frames_done, agent):
                break
            if checkpoint_path is not None and frames_done - last_checkpoint >= checkpoint_every:
                _save_checkpoint(checkpoint_path, agent, optimizer, config, seed, frames_done, gradient_steps)
                last_checkpoint = frames_done
    finally:
        collector.shutdown()
        bar.close()
    return TrainingResult(agent, frames_done, gradient_steps, time.perf_counter() - start)


class _CategoricalSampler(nn.Module):
    def __init__(self, trunk: nn.Module, policy_head: nn.Module):
        super().__init__()
        self.trunk, self.policy_head = trunk, policy_head

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        distribution = Categorical(logits=self.policy_head(self.trunk(observation)))
        action = distribution.sample()
        return action, distribution.log_prob(action)


def _rollout_sampler(agent: Agent) -> TensorDictModule:
    """The agent's stochastic policy as one TensorDict module, over the agent's own parameters.

    ``agent.policy`` runs each of the 2,048 steps of a batch through four nested
    TensorDict modules; this computes the same sample and log-probability from
    the same random stream (training is bit for bit what it was with
    ``agent.policy``, ``tests/test_training.py``) and takes a 2,048-frame batch
    from 0.196 to 0.174 s (``benchmarks/bench_pretrain_parts.py``). Any other actor collects through its own policy.
    """
    module = agent.module
    if not isinstance(module, ActorValueOperator):
        return agent.policy
    *_, head, sampling = module.get_policy_head().module  # ProbabilisticActor: (logits, sampling)
    if getattr(sampling, "distribution_class", None) is not Categorical or sampling.distribution_kwargs:
        return agent.policy
    trunk = module.module[0].module  # ActorValueOperator: (common, policy head, value head)
    policy_head = head.module
    return TensorDictModule(
        _CategoricalSampler(trunk, policy_head),
        in_keys=["observation"],
        out_keys=["action", "action_log_prob"],
    )


_PPO_KEYS = ("observation", "action", "action_log_prob", "advantage", "value_target")


def _update(
    batch: TensorDictBase,
    loss_module: ClipPPOLoss,
    advantage_module: GAE,
    optimizer: torch.optim.Optimizer,
    config: PPOConfig,
) -> int:
    with torch.no_grad():
        advantage_module(batch)
    # Only the entries ClipPPOLoss reads: indexing fewer tensors per minibatch.
    flat = batch.reshape(-1).select(*_PPO_KEYS)
    n = flat.shape[0]
    parameters = list(loss_module.parameters())
    steps = 0
    for _ in range(config.epochs):
        # One gather per epoch; each minibatch is then a slice (a view), not a gather.
        shuffled = flat[torch.randperm(n)]
        for start in range(0, n, config.minibatch_size):
            minibatch = shuffled[start : start + config.minibatch_size]
            losses = loss_module(minibatch)
            loss = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(parameters, config.max_grad_norm, foreach=True)
            optimizer.step()
            steps += 1
    return steps


def _save_checkpoint(
    path: Path,
    agent: Agent,
    optimizer: torch.optim.Optimizer,
    config: PPOConfig,
    seed: int,
    frames: int,
    gradient_steps: int,
) -> None:
    atomic_save(
        {
            "config": asdict(config),
            "seed": seed,
            "frames": frames,
            "gradient_steps": gradient_steps,
            "module": agent.module.state_dict(),
            "optimizer": optimizer.state_dict(),
            "torch_rng": torch.get_rng_state(),
        },
        Path(path),
    )
