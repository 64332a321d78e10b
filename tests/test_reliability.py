"""Deterministic reruns, numerical guards, and the starting agent left untouched."""

import json

import pytest
import torch

from tests.conftest import TINY, run_cli
from trl_unlearn.agents.training import PPOConfig, train_ppo
from trl_unlearn.common.errors import NonFiniteError
from trl_unlearn.envs.vector import make_env
from trl_unlearn.methods.paper import UnlearningConfig, unlearn
from trl_unlearn.store.trajectories import split_forget_retain


def comparable(metrics):
    return {k: v for k, v in metrics.items() if k not in ("wall_time_s", "record_hash")}


@pytest.mark.slow
def test_same_config_and_seed_give_identical_metrics(cache_dir, tmp_path):
    methods = ("paper_tuned", "no_filter", "random")
    # One sweep over the methods, twice: each job of the second is the first's again (two processes, not six).
    for name in ("a", "b"):
        run_cli(
            "-m",
            # ++: the keys of one method set on all the sweep's (the unknown-key check allows them).
            *[f"++{o}" if o.startswith("method.") else o for o in TINY],
            f"method={','.join(methods)}",
            "++method.lr=1e-3",
            f"hydra.sweep.dir={name}",
            cache=cache_dir,
            cwd=tmp_path,
        )
    runs = {
        name: {
            json.loads(p.read_text())["method_config"]["preset"]: json.loads(p.read_text())
            for p in (tmp_path / name).rglob("metrics.json")
        }
        for name in ("a", "b")
    }
    assert sorted(runs["a"]) == sorted(runs["b"]) == sorted(methods)
    for method in methods:
        assert comparable(runs["a"][method]) == comparable(runs["b"][method]), method


def test_short_pretraining_is_deterministic():
    from trl_unlearn.agents.agent import make_agent

    weights = []
    for _ in range(2):
        torch.manual_seed(0)
        agent = make_agent("CartPole-v1", 4, 2)
        env = make_env("CartPole-v1", 4)
        train_ppo(agent, env, PPOConfig(total_frames=2048, epochs=1), seed=3, progress=False)
        weights.append(agent.module.state_dict())
    for key in weights[0]:
        assert torch.equal(weights[0][key], weights[1][key]), key


def test_a_non_finite_loss_stops_unlearning(tiny_agent):
    from trl_unlearn.agents.rollouts import collect_episodes

    env = make_env("CartPole-v1", 2, seed=0)
    steps = collect_episodes(env, tiny_agent.policy, 4, seed=0)
    split = split_forget_retain(steps["episode"], steps["observation"][:, 0] > 0, min_retain_steps=1)
    agent = tiny_agent.clone()
    before = {k: v.clone() for k, v in tiny_agent.module.state_dict().items()}
    with pytest.raises(NonFiniteError, match=r"lower config\.lr"):
        unlearn(agent, steps, split, UnlearningConfig(steps=50, lr=1e30, beta=1e30), progress=False)
    # the caller's agent (the one on disk in a run) is not the one unlearned
    for key, value in tiny_agent.module.state_dict().items():
        assert torch.equal(value, before[key])
