"""RegionMask marks steps on an env and on a replay buffer; shaping changes rewards in the region only."""

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import TransformedEnv

from trl_unlearn.behaviours.language import Region
from trl_unlearn.behaviours.transforms import RegionMask, RegionRewardShaping
from trl_unlearn.envs.vector import make_env


def test_region_mask_on_an_env_follows_the_observation():
    env = TransformedEnv(make_env("CartPole-v1", 3, seed=0), RegionMask("x[0] > 0"))
    rollout = env.rollout(60, break_when_any_done=False)
    assert torch.equal(rollout["in_region"], rollout["observation"][..., 0] > 0)
    assert torch.equal(rollout["next", "in_region"], rollout["next", "observation"][..., 0] > 0)
    assert "in_region" in env.observation_spec.keys()


def test_region_mask_appended_to_a_buffer_marks_sampled_steps():
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=50)
    buffer.append_transform(RegionMask(Region("|x[1]| > 0.5")))
    obs = torch.randn(100, 2)
    buffer.extend(TensorDict({"observation": obs}, [100]))
    sample = buffer.sample()
    assert torch.equal(sample["in_region"], sample["observation"][:, 1].abs() > 0.5)
    assert "in_region" not in buffer.storage[:10].keys()  # the store itself holds no region


def test_replace_shaping_sets_the_reward_in_the_region_and_only_there():
    env = TransformedEnv(make_env("CartPole-v1", 4, seed=1), RegionRewardShaping("x[0] > 0", mode="replace"))
    rollout = env.rollout(100, break_when_any_done=False)
    in_region = rollout["next", "observation"][..., 0] > 0
    reward = rollout["next", "reward"].squeeze(-1)
    env_reward = rollout["next", "env_reward"].squeeze(-1)
    assert in_region.any() and (~in_region).any()
    assert torch.all(reward[in_region] == -1.0)
    assert torch.equal(reward[~in_region], env_reward[~in_region])
    assert torch.all(env_reward == 1.0)


def test_add_shaping_adds_the_penalty_in_the_region_and_only_there():
    env = TransformedEnv(
        make_env("CartPole-v1", 4, seed=1), RegionRewardShaping("x[0] > 0", mode="add", penalty=-0.25)
    )
    rollout = env.rollout(100, break_when_any_done=False)
    in_region = rollout["next", "observation"][..., 0] > 0
    delta = (rollout["next", "reward"] - rollout["next", "env_reward"]).squeeze(-1)
    assert torch.all(delta[in_region] == -0.25)
    assert torch.all(delta[~in_region] == 0.0)
