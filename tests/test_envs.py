"""GymVectorEnv is a drop-in for TorchRL's GymWrapper over the same vector env, only faster."""

import gymnasium as gym
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from torchrl.collectors import Collector
from torchrl.envs import GymWrapper
from torchrl.envs.utils import check_env_specs

from trl_unlearn.agents.agent import make_agent
from trl_unlearn.envs.vector import GymVectorEnv, make_env


def gym_wrapper(env_id: str, num_envs: int) -> GymWrapper:
    vector_env = SyncVectorEnv([lambda: gym.make(env_id)] * num_envs, autoreset_mode=AutoresetMode.SAME_STEP)
    return GymWrapper(vector_env, categorical_action_encoding=True)


def step_through(env, policy, steps: int, seed: int):
    env.set_seed(seed)
    td = env.reset()
    torch.manual_seed(0)
    out = []
    for _ in range(steps):
        td, td_next = env.step_and_maybe_reset(policy(td))
        out.append(td.clone())
        td = td_next
    return torch.stack(out, 1)


def test_specs_are_consistent_with_what_the_env_returns():
    check_env_specs(make_env("CartPole-v1", 3, seed=0))


@pytest.mark.parametrize(
    ("env_id", "obs_dim", "n_actions"), [("CartPole-v1", 4, 2), ("LunarLander-v3", 8, 4)]
)
def test_steps_match_gym_wrapper_exactly(env_id, obs_dim, n_actions):
    # Two CartPole envs end their episodes at the same step now and then: the
    # case where GymWrapper resets the vector env a second time.
    torch.manual_seed(5)
    agent = make_agent(env_id, obs_dim, n_actions)
    ours = step_through(make_env(env_id, 2), agent.policy, 400, seed=7)
    reference = step_through(gym_wrapper(env_id, 2), agent.policy, 400, seed=7)
    assert set(ours.keys(True, True)) == set(reference.keys(True, True))
    for key in reference.keys(True, True):
        assert torch.equal(ours[key], reference[key]), key
    assert ours["next", "done"].any()


def test_a_collector_batch_matches_gym_wrapper_exactly():
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    batches = []
    for env in (make_env("CartPole-v1", 8), gym_wrapper("CartPole-v1", 8)):
        env.set_seed(3)
        torch.manual_seed(1)
        collector = Collector(env, agent.policy, frames_per_batch=512, total_frames=512, trust_policy=True)
        batches.append(next(iter(collector)))
        collector.shutdown()
    ours, reference = batches
    for key in reference.keys(True, True):
        assert torch.equal(ours[key], reference[key]), key


def test_the_final_observation_of_an_episode_is_kept_and_the_next_episode_starts_fresh():
    env = make_env("CartPole-v1", 1, seed=0)
    td = env.reset()
    while True:
        td["action"] = torch.zeros(1, dtype=torch.long)  # always push left: the pole falls
        td, td_next = env.step_and_maybe_reset(td)
        if td["next", "done"].item():
            break
        td = td_next
    assert td["next", "terminated"].item()
    final = td["next", "observation"][0]
    assert abs(final[2].item()) > 0.2 or abs(final[0].item()) > 2.4  # past the failure threshold
    assert torch.all(td_next["observation"].abs() <= 0.05)  # a fresh start: every entry in ±0.05
    assert not td_next["done"].any()


def test_only_same_step_autoreset_is_accepted():
    vector_env = SyncVectorEnv([lambda: gym.make("CartPole-v1")], autoreset_mode=AutoresetMode.NEXT_STEP)
    with pytest.raises(ValueError, match="SAME_STEP"):
        GymVectorEnv(vector_env)
