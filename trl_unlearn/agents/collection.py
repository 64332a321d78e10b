"""Collecting PPO's batches: TorchRL's ``Collector``, or its batches written straight from arrays.

``make_collector`` hands pre-training an iterable of ``[num_envs, steps]`` batches.
For the common case, a plain ``GymVectorEnv`` and an agent whose policy is the
library's categorical actor-critic, it returns a ``VectorEnvCollector``. That
collector steps the vector env with arrays, writes each step into preallocated
tensors, and builds one TensorDict per batch instead of several per step. It
yields the ``Collector``'s batches bit for bit, from the same random stream
(``tests/test_collection.py``). A 2,048-frame CartPole batch then takes 0.084 s
against the ``Collector``'s 0.156 s (``benchmarks/bench_pretrain_parts.py``).
For anything else (a ``TransformedEnv`` that shapes the reward, a user's own
actor) it returns TorchRL's ``Collector`` over the same sampler.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule, TensorDictModuleBase
from torch import nn
from torch.distributions import Categorical
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from trl_unlearn.agents.agent import Agent
from trl_unlearn.envs.vector import GymVectorEnv

__all__ = ["CategoricalSampler", "VectorEnvCollector", "make_collector", "policy_sampler", "rollout_sampler"]


class CategoricalSampler(nn.Module):
    """``observation -> (action, log-probability)`` of a categorical policy over ``trunk`` and ``policy_head``.

    The action is drawn, or with ``deterministic`` the most likely one (the
    distribution's mode, as TorchRL's ``DETERMINISTIC`` exploration takes it).
    """

    def __init__(self, trunk: nn.Module, policy_head: nn.Module, *, deterministic: bool = False):
        super().__init__()
        self.trunk, self.policy_head = trunk, policy_head
        self.deterministic = deterministic

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        distribution = Categorical(logits=self.policy_head(self.trunk(observation)))
        action = distribution.mode if self.deterministic else distribution.sample()
        return action, distribution.log_prob(action)


def policy_sampler(policy: TensorDictModuleBase, *, deterministic: bool = False) -> CategoricalSampler | None:
    """A ``CategoricalSampler`` over the parameters of an ``Agent.policy``, or None for any other policy.

    ``Agent.policy`` is ``observation -> hidden -> logits -> (action, action_log_prob)``
    through a plain categorical; a policy of another shape has no such sampler.
    """
    if not isinstance(policy, ProbabilisticTensorDictSequential) or len(policy.module) != 3:
        return None
    trunk, head, sampling = policy.module
    if not (isinstance(trunk, TensorDictModule) and isinstance(head, TensorDictModule)):
        return None
    chained = (
        trunk.in_keys == ["observation"]
        and head.in_keys == trunk.out_keys
        and sampling.in_keys == head.out_keys == ["logits"]
        and sampling.out_keys == ["action", "action_log_prob"]
    )
    plain = getattr(sampling, "distribution_class", None) is Categorical and not sampling.distribution_kwargs
    if not (chained and plain):
        return None
    return CategoricalSampler(trunk.module, head.module, deterministic=deterministic)


def rollout_sampler(agent: Agent) -> TensorDictModuleBase:
    """The agent's stochastic policy as one TensorDict module, over the agent's own parameters.

    ``agent.policy`` runs each step through three TensorDict modules; this
    computes the same sample and log-probability from the same random stream
    (training is bit for bit what it was with ``agent.policy``,
    ``tests/test_training.py``) and takes a 2,048-frame ``Collector`` batch from
    0.196 to 0.174 s. Any other actor collects through its own policy.
    """
    sampler = policy_sampler(agent.policy)
    if sampler is None:
        return agent.policy
    return TensorDictModule(sampler, in_keys=["observation"], out_keys=["action", "action_log_prob"])


class VectorEnvCollector:
    """The ``Collector``'s batches for a ``GymVectorEnv`` and a ``CategoricalSampler``, from arrays.

    Each batch is a ``[num_envs, frames_per_batch // num_envs]`` TensorDict with
    ``observation``, ``action``, ``action_log_prob`` and ``("next", ...)``
    ``observation``, ``reward``, ``done``, ``terminated``, ``truncated``: what GAE
    and ``ClipPPOLoss`` read. Episodes end and restart exactly as
    ``EnvBase.step_and_maybe_reset`` makes them, including the second reset of the
    vector env when every sub-env ends on the same step (``GymVectorEnv``). The
    sampler is called with the agent's current parameters at every step, so no
    weight update is needed between batches. While it runs, the env is stepped
    through it only.
    """

    def __init__(
        self, env: GymVectorEnv, sampler: CategoricalSampler, frames_per_batch: int, total_frames: int
    ):
        num_envs = env.batch_size[0]
        if frames_per_batch % num_envs:
            raise ValueError(f"frames_per_batch={frames_per_batch} is not a multiple of num_envs={num_envs}")
        self.env, self.sampler = env, sampler
        self.steps = frames_per_batch // num_envs
        self.total_frames = total_frames
        self._observation = env.reset()["observation"]  # as the Collector resets at construction

    def __iter__(self) -> Iterator[TensorDictBase]:
        frames = 0
        while frames < self.total_frames:
            batch = self.rollout()
            frames += batch.numel()
            yield batch

    @torch.no_grad()
    def rollout(self) -> TensorDictBase:
        """The next batch: ``frames_per_batch // num_envs`` steps of every sub-env."""
        vector_env, steps, n = self.env.vector_env, self.steps, self.env.batch_size[0]
        observation = self._observation
        observations = torch.empty(n, steps, *observation.shape[1:], dtype=observation.dtype)
        next_observations = torch.empty_like(observations)
        actions = torch.empty(n, steps, dtype=torch.long)
        log_probs = torch.empty(n, steps)
        rewards = torch.empty(n, steps, 1)
        flags = {
            key: torch.empty(n, steps, 1, dtype=torch.bool) for key in ("done", "terminated", "truncated")
        }
        for t in range(steps):
            action, log_prob = self.sampler(observation)
            array, reward, terminated, truncated, info = vector_env.step(action.numpy())
            following = self.env.as_observation(array)
            done = terminated | truncated
            if done.any():
                array = array.copy()
                array[done] = np.stack(info["final_obs"][done])
                if done.all():  # GymVectorEnv's maybe_reset resets the vector env again here
                    following = self.env.as_observation(vector_env.reset()[0])
            observations[:, t] = observation
            actions[:, t] = action
            log_probs[:, t] = log_prob
            next_observations[:, t] = self.env.as_observation(array)
            rewards[:, t, 0] = torch.from_numpy(np.asarray(reward, dtype=np.float32))
            for key, value in (("done", done), ("terminated", terminated), ("truncated", truncated)):
                flags[key][:, t, 0] = torch.from_numpy(value)
            observation = following
        self._observation = observation
        return TensorDict(
            {
                "observation": observations,
                "action": actions,
                "action_log_prob": log_probs,
                "next": {"observation": next_observations, "reward": rewards, **flags},
            },
            batch_size=[n, steps],
        )

    def update_policy_weights_(self) -> None:
        """Nothing to do: the sampler runs on the agent's parameters themselves."""

    def shutdown(self) -> None:
        """Nothing to release; the env belongs to the caller."""


def make_collector(
    env: EnvBase, agent: Agent, *, frames_per_batch: int, total_frames: int
) -> VectorEnvCollector | Collector:
    """Batches of ``frames_per_batch`` frames of ``agent`` in ``env`` until ``total_frames``.

    A ``VectorEnvCollector`` where it applies (same batches, faster), else TorchRL's ``Collector``.
    """
    sampler = policy_sampler(agent.policy)
    if type(env) is GymVectorEnv and sampler is not None:
        return VectorEnvCollector(env, sampler, frames_per_batch, total_frames)
    # The Collector runs a policy without output specs once to learn its outputs;
    # that probe must not move the random stream the training draws from.
    with torch.random.fork_rng():
        return Collector(
            env,
            rollout_sampler(agent),
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            trust_policy=True,
            auto_register_policy_transforms=False,
        )
