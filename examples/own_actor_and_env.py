"""Your own actor network and Gymnasium env, a region built in Python, no Hydra.

    python examples/own_actor_and_env.py

A toy corridor: the agent walks left or right on [-1, 1] and is paid each step it
spends near either wall; the wall it prefers lies in the region x > 0.5. The
stored trajectories go into a TorchRL replay buffer whose RegionMask transform
marks the forget steps, and RegionAvoidanceLoss (via trl_unlearn.avoid) steers the
policy out of the region. The actor is a plain ProbabilisticActor of the user's.

The stored episodes almost never reach the left wall, so the data cannot show that
the task survives there: by default avoid() estimates a large loss of return and
declines, leaving the actor as it was. A user who knows better (here: the left wall
pays as well) says so with return_tolerance, and the edit goes through.
"""

import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import GymWrapper
from torchrl.modules import ProbabilisticActor

from trl_unlearn import (
    AvoidanceConfig,
    AvoidanceWarning,
    Region,
    RegionMask,
    avoid,
    collect_episodes,
    episode_statistics,
)


class Corridor(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = 0.0, 0
        return self._obs(), {}

    def step(self, action):
        self.x = float(np.clip(self.x + (0.1 if action == 1 else -0.1), -1, 1))
        self.t += 1
        return self._obs(), float(abs(self.x) > 0.6), False, self.t >= 50, {}

    def _obs(self):
        return np.array([self.x, self.t / 50], dtype=np.float32)


def make_actor() -> ProbabilisticActor:
    # "Trained" by hand to walk right most of the time: a user's own network.
    net = nn.Sequential(nn.Linear(2, 16), nn.Tanh(), nn.Linear(16, 2))
    with torch.no_grad():
        net[2].bias.copy_(torch.tensor([-0.6, 0.6]))
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["logits"])
    return ProbabilisticActor(
        module, in_keys=["logits"], distribution_class=Categorical, return_log_prob=True
    )


def main() -> None:
    torch.manual_seed(0)
    region = Region("x[0] > 0.5")
    actor = make_actor()
    env = GymWrapper(
        gym.vector.SyncVectorEnv([Corridor] * 8, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP),
        categorical_action_encoding=True,
    )
    env.set_seed(0)
    steps = collect_episodes(env, actor, 200, seed=0)

    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(steps.shape[0]), batch_size=256)
    buffer.extend(steps)
    buffer.append_transform(RegionMask(region))
    print(f"a sampled batch: {buffer.sample()['in_region'].float().mean():.2f} of its steps in the region")

    before = episode_statistics(steps, region, "sampled")
    in_region = region(steps["observation"])
    # avoid() edits the actor in place; Agent.from_actor(actor) is the agent it wraps it in.
    config = AvoidanceConfig(steps=300, kl_budget=0.3, critic_steps=600, evaluation_steps=300)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AvoidanceWarning)
        result = avoid(actor, steps, in_region, config, progress=False)
    print(f"by default: {result.declined or 'edited'}")
    result = avoid(actor, steps, in_region, replace(config, return_tolerance=1.0), progress=False)
    print(f"with return_tolerance=1.0: {result.rounds_kept} rounds kept")
    env.set_seed(1)
    after = episode_statistics(collect_episodes(env, actor, 200, seed=1), region, "sampled")
    print(
        f"FRF {before.frf:.3f} -> {after.frf:.3f}, return {before.return_mean:.2f} -> {after.return_mean:.2f}"
    )


if __name__ == "__main__":
    main()
