"""Evaluation: whole seeded episodes, FRF over the steps acted on, an honest standard error."""

import pytest
import torch
from tensordict import TensorDict

from trl_unlearn.agents.evaluation import episode_statistics, evaluate
from trl_unlearn.behaviours.language import Region


def test_statistics_of_hand_made_episodes():
    # Episode 0: 4 steps, 1 in the region; episode 1: 2 steps, both in it.
    obs = torch.tensor([[-1.0], [1.0], [-1.0], [-1.0], [1.0], [1.0]])
    steps = TensorDict(
        {
            "observation": obs,
            "episode": torch.tensor([0, 0, 0, 0, 1, 1]),
            "next": {"reward": torch.ones(6, 1)},
        },
        [6],
    )
    result = episode_statistics(steps, Region("x[0] > 0"), "sampled")
    assert result.frf == pytest.approx(3 / 6)
    assert result.return_mean == pytest.approx(3.0)
    assert result.return_std == pytest.approx(1.0)
    assert result.episodes == 2
    assert result.obs_mean == pytest.approx([0.0])
    assert result.episode_frf.tolist() == pytest.approx([0.25, 1.0])
    assert result.frf_se > 0


def test_evaluation_is_reproducible_for_a_seed_and_counts_whole_episodes(tiny_agent):
    region = Region("x[0] > 0")
    first = evaluate(tiny_agent.policy, "CartPole-v1", region, episodes=6, seed=3)
    again = evaluate(tiny_agent.policy, "CartPole-v1", region, episodes=6, seed=3)
    other = evaluate(tiny_agent.policy, "CartPole-v1", region, episodes=6, seed=4)
    assert first.to_dict() == again.to_dict()
    assert first.to_dict() != other.to_dict()
    assert first.episodes == 6
    # CartPole pays 1 per step, so return equals length: episodes were not cut.
    assert first.return_mean == pytest.approx(first.length_mean)


def test_more_parallel_envs_than_episodes_is_not_needed(tiny_agent):
    region = Region("x[0] > 0")
    result = evaluate(tiny_agent.policy, "CartPole-v1", region, episodes=7, seed=0, max_parallel=3)
    assert result.episodes == 7


def test_deterministic_mode_takes_the_most_likely_action(tiny_agent):
    region = Region("x[0] > 0")
    one = evaluate(tiny_agent.policy, "CartPole-v1", region, episodes=3, seed=1, deterministic=True)
    two = evaluate(tiny_agent.policy, "CartPole-v1", region, episodes=3, seed=1, deterministic=True)
    assert one.mode == "deterministic"
    assert one.to_dict() == two.to_dict()


def test_an_agent_is_evaluated_as_its_policy():
    from trl_unlearn import evaluate, load_shipped_agent

    agent = load_shipped_agent("CartPole-v1", seed=44)
    whole = evaluate(agent, "CartPole-v1", "x[0] > 0", episodes=4, seed=3)
    assert whole.frf == evaluate(agent.policy, "CartPole-v1", "x[0] > 0", episodes=4, seed=3).frf
