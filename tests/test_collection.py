"""Collecting PPO batches: the array-level collector yields TorchRL's Collector batches, bit for bit."""

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import RewardScaling

from trl_unlearn.agents.agent import make_agent
from trl_unlearn.agents.collection import VectorEnvCollector, make_collector, rollout_sampler
from trl_unlearn.agents.rollouts import STEP_KEYS as COMPARED  # what a batch holds
from trl_unlearn.envs.vector import make_env


def batches(make, env_id: str, num_envs: int, n_batches: int = 3) -> list:
    """``n_batches`` batches, the agent's weights nudged after each as a PPO update would."""
    torch.manual_seed(0)
    agent = make_agent(env_id, *(4, 2) if env_id.startswith("CartPole") else (8, 4))
    env = make_env(env_id, num_envs, seed=7)
    torch.manual_seed(1)
    collector = make(env, agent)
    out = []
    for batch in collector:
        out.append(batch)
        with torch.no_grad():
            for parameter in agent.module.parameters():
                parameter.add_(0.05 * torch.randn_like(parameter))
        if len(out) == n_batches:
            break
    collector.shutdown()
    return out


def torchrl_collector(env, agent):
    with torch.random.fork_rng():
        return Collector(
            env, rollout_sampler(agent), frames_per_batch=512, total_frames=-1, trust_policy=True
        )


def fast_collector(env, agent):
    collector = make_collector(env, agent, frames_per_batch=512, total_frames=10**9)
    assert isinstance(collector, VectorEnvCollector)
    return collector


@pytest.mark.parametrize(
    ("env_id", "num_envs"),
    [
        ("CartPole-v1", 8),
        # One sub-env: every episode end is "all sub-envs done", where the vector env is reset again.
        ("CartPole-v1", 1),
        ("LunarLander-v3", 4),
    ],
)
def test_the_vector_env_collector_yields_the_collectors_batches(env_id, num_envs):
    expected = batches(torchrl_collector, env_id, num_envs)
    got = batches(fast_collector, env_id, num_envs)
    assert any(bool(batch["next", "done"].any()) for batch in expected)  # episodes did end and restart
    for want, have in zip(expected, got, strict=True):
        assert have.shape == want.shape
        for key in COMPARED:
            assert torch.equal(have[key], want[key]), key


def test_it_stops_at_the_total_frames_rounded_up_to_whole_batches_as_the_collector_does():
    agent = make_agent("CartPole-v1", 4, 2)
    collector = make_collector(
        make_env("CartPole-v1", 8, seed=0), agent, frames_per_batch=256, total_frames=600
    )
    assert [batch.numel() for batch in collector] == [256, 256, 256]


def test_a_transformed_env_is_collected_by_torchrls_collector():
    agent = make_agent("CartPole-v1", 4, 2)
    env = TransformedEnv(make_env("CartPole-v1", 8, seed=0), RewardScaling(0.0, 2.0))
    collector = make_collector(env, agent, frames_per_batch=256, total_frames=256)
    assert isinstance(collector, Collector)
    batch = next(iter(collector))
    assert torch.all(batch["next", "reward"] == 2.0)
    collector.shutdown()
