"""Whole episodes from a vectorised env: the array-level path yields what the TorchRL step loop yields."""

import pytest
import torch

from trl_unlearn.agents import rollouts
from trl_unlearn.agents.agent import make_agent
from trl_unlearn.agents.rollouts import STEP_KEYS, collect_episodes
from trl_unlearn.envs.vector import make_env


def episodes(env_id: str, shape: tuple[int, int], deterministic: bool, keys=STEP_KEYS):
    torch.manual_seed(0)
    agent = make_agent(env_id, *shape)
    env = make_env(env_id, 5, seed=11)
    return collect_episodes(
        env, agent.policy, 12, deterministic=deterministic, seed=3, keys=keys, chunk_steps=64
    )


@pytest.mark.parametrize("deterministic", [False, True])
@pytest.mark.parametrize(("env_id", "shape"), [("CartPole-v1", (4, 2)), ("LunarLander-v3", (8, 4))])
def test_an_agents_policy_gives_the_same_episodes_through_either_path(
    monkeypatch, env_id, shape, deterministic
):
    fast = episodes(env_id, shape, deterministic)
    monkeypatch.setattr(rollouts, "policy_sampler", lambda policy, deterministic: None)
    generic = episodes(env_id, shape, deterministic)
    assert fast.shape == generic.shape and int(fast["episode"].max()) == 11
    for key in (*STEP_KEYS, "episode", "step"):
        assert torch.equal(fast[key], generic[key]), key


def test_a_policy_of_another_shape_takes_the_torchrl_step_loop(monkeypatch):
    from tensordict.nn import TensorDictModule

    calls = []
    monkeypatch.setattr(rollouts, "VectorEnvCollector", lambda *a, **k: calls.append(a))
    constant = TensorDictModule(
        lambda obs: torch.zeros(obs.shape[:-1], dtype=torch.long), ["observation"], ["action"]
    )
    steps = collect_episodes(make_env("CartPole-v1", 2, seed=0), constant, 2, keys=("observation", "action"))
    assert not calls and bool((steps["action"] == 0).all())
