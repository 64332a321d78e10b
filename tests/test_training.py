"""PPO pre-training: the fast collection path changes nothing but the speed."""

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from trl_unlearn import training
from trl_unlearn.agents import make_agent
from trl_unlearn.envs import make_env
from trl_unlearn.training import PPOConfig, train_ppo


def trained_weights() -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    config = PPOConfig(total_frames=4096, epochs=2)
    train_ppo(agent, make_env("CartPole-v1", 8), config, seed=3, progress=False)
    return agent.module.state_dict()


def test_collecting_with_the_sampler_trains_exactly_as_the_agents_policy_does(monkeypatch):
    fast = trained_weights()
    monkeypatch.setattr(training, "_rollout_sampler", lambda agent: agent.policy)
    reference = trained_weights()
    assert all(torch.equal(fast[name], reference[name]) for name in reference)


def test_the_sampler_draws_what_the_policy_draws():
    torch.manual_seed(0)
    agent = make_agent("LunarLander-v3", 8, 4)
    observation = TensorDict({"observation": torch.randn(32, 8)}, [32])
    with set_exploration_type(ExplorationType.RANDOM):
        torch.manual_seed(1)
        expected = agent.policy(observation.clone())
        torch.manual_seed(1)
        drawn = training._rollout_sampler(agent)(observation.clone())
    assert torch.equal(drawn["action"], expected["action"])
    assert torch.equal(drawn["action_log_prob"], expected["action_log_prob"])
