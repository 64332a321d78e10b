"""TorchRL transforms that bring a region into data: a step mask and reward shaping.

Both work on a ``TransformedEnv`` and, for ``RegionMask``, appended to a replay
buffer, where it marks each sampled step as it is read: the stored trajectories
carry no region, so one store serves any region.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from trl_unlearn.behaviours.language import Behaviour, Region, as_behaviour

__all__ = ["RegionCost", "RegionMask", "RegionRewardShaping"]


class RegionMask(Transform):
    """Write ``in_region``, True where the observation lies in ``region``.

    Args:
        region: the region, or its expression.
        in_key: the observation entry read. Defaults to ``"observation"``.
        out_key: the boolean entry written. Defaults to ``"in_region"``.

    On an env the mask follows the observation: it is written at reset and into
    ``"next"`` at each step. On a replay buffer it is computed for the sampled
    steps' observations.

    Examples:
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
        >>> buffer.append_transform(RegionMask("x[0] > 0"))
    """

    def __init__(
        self, region: Region | str, in_key: NestedKey = "observation", out_key: NestedKey = "in_region"
    ):
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        self.region = region if isinstance(region, Region) else Region(region)

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        return self.region(observation)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        in_spec = observation_spec[self.in_keys[0]]
        observation_spec[self.out_keys[0]] = Unbounded(
            shape=in_spec.shape[:-1], dtype=torch.bool, device=in_spec.device
        )
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.region.expr!r}, out_key={self.out_keys[0]!r})"


def _marks(transform: Transform, next_tensordict: TensorDictBase) -> torch.Tensor:
    """Whether each step shows ``transform.region``: from the observation it leads to, for a region, or from
    the ``mark_key`` a :class:`~trl_unlearn.behaviours.language.BehaviourMonitor` before it wrote, for any other behaviour."""
    if transform.region.observation_only:
        return transform.region(next_tensordict.get(transform.observation_key))
    marked = next_tensordict.get(transform.mark_key, None)
    if marked is None:
        raise KeyError(
            f"{type(transform).__name__}({transform.region.expr!r}) reads the action or the past: put "
            f"BehaviourMonitor(..., out_key={transform.mark_key!r}) before it to mark the steps"
        )
    return marked


class RegionRewardShaping(Transform):
    """Change the reward of steps that land in ``region``, or that show a behaviour.

    Args:
        region: the region or behaviour, or its expression.
        mode: ``"replace"`` sets the reward to ``penalty`` (what the paper's authors'
            public code does: a CartPole step in the region then earns -1 instead of
            +1, so ending the episode early can pay); ``"add"`` adds ``penalty`` to
            the environment's reward.
        penalty: the reward (``replace``) or the amount added (``add``). Defaults to -1.

    For a region, a step is shaped when the observation it leads to lies in it. A
    behaviour that reads the action or the past is marked by a
    :class:`~trl_unlearn.behaviours.language.BehaviourMonitor` placed before this transform
    (``mark_key``, the monitor's ``out_key``): a step is shaped when it shows the
    behaviour, so the action that does is what pays. The environment's own reward is
    kept in ``("next", "env_reward")`` so that the true return stays measurable.
    """

    def __init__(
        self,
        region: Behaviour | Region | str,
        mode: Literal["replace", "add"] = "replace",
        penalty: float = -1.0,
        observation_key: NestedKey = "observation",
        reward_key: NestedKey = "reward",
        mark_key: NestedKey = "in_behaviour",
    ):
        if mode not in ("replace", "add"):
            raise ValueError(f"shaping mode must be 'replace' or 'add', got {mode!r}")
        super().__init__(in_keys=[reward_key], out_keys=[reward_key])
        self.region = as_behaviour(region)
        self.mark_key = mark_key
        self.mode = mode
        self.penalty = penalty
        self.observation_key = observation_key

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.get(self.in_keys[0])
        next_tensordict.set("env_reward", reward.clone())
        in_region = _marks(self, next_tensordict).reshape(reward.shape)
        if self.mode == "replace":
            shaped = torch.where(in_region, torch.full_like(reward, self.penalty), reward)
        else:
            shaped = reward + self.penalty * in_region.to(reward.dtype)
        next_tensordict.set(self.out_keys[0], shaped)
        return next_tensordict

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        # Declared beside the reward so collectors keep it; losses read "reward" only.
        reward_spec["env_reward"] = reward_spec[self.in_keys[0]].clone()
        return reward_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.region.expr!r}, mode={self.mode!r}, penalty={self.penalty})"


class RegionCost(Transform):
    """Write a cost of 1 for each step that lands in ``region`` (or shows the behaviour), 0 otherwise, to ``("next", "cost")``.

    The reward is left as it is: a constrained method (``method=ppo_lagrangian``) keeps the
    env's reward and holds this cost down. Steps are marked as :class:`RegionRewardShaping`
    marks them; a behaviour that reads the action or the past needs a
    :class:`~trl_unlearn.behaviours.language.BehaviourMonitor` before it (``mark_key``).
    """

    def __init__(
        self,
        region: Behaviour | Region | str,
        observation_key: NestedKey = "observation",
        reward_key: NestedKey = "reward",
        cost_key: NestedKey = "cost",
        mark_key: NestedKey = "in_behaviour",
    ):
        super().__init__(in_keys=[reward_key], out_keys=[cost_key])
        self.region = as_behaviour(region)
        self.observation_key = observation_key
        self.mark_key = mark_key

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.get(self.in_keys[0])
        next_tensordict.set(
            self.out_keys[0], _marks(self, next_tensordict).reshape(reward.shape).to(reward.dtype)
        )
        return next_tensordict

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        reward_spec[self.out_keys[0]] = reward_spec[self.in_keys[0]].clone()
        return reward_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.region.expr!r})"
