"""Your own agent: a plain TorchRL actor goes straight into the methods, and mistakes are one line."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.modules import ProbabilisticActor, TanhNormal

from tests.test_avoidance import walk_store
from trl_unlearn import (
    Agent,
    AvoidanceConfig,
    UnlearningConfig,
    UserError,
    avoid,
    load_shipped_agent,
    unlearn,
)
from trl_unlearn.store.trajectories import split_forget_retain


def own_actor(obs_dim=4, n_actions=2):
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(obs_dim, 16), nn.Tanh(), nn.Linear(16, n_actions))
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["logits"])
    return ProbabilisticActor(
        module, in_keys=["logits"], distribution_class=Categorical, return_log_prob=True
    )


def probs_right(actor, xs=(-0.15, -0.05)):
    td = TensorDict({"observation": torch.tensor([[x, 0.0, 0.0, 0.0] for x in xs])}, [len(xs)])
    with torch.no_grad():
        return actor.get_dist(td).probs[:, 1]


def test_from_actor_reads_the_sizes_off_the_actor():
    agent = Agent.from_actor(own_actor(obs_dim=3, n_actions=5), env_id="Mine-v0")
    assert (agent.obs_dim, agent.n_actions, agent.env_id) == (3, 5, "Mine-v0")
    clone = agent.clone()
    with torch.no_grad():
        next(clone.module.parameters()).add_(1.0)
    assert clone.content_hash() != agent.content_hash()


def test_avoid_takes_a_plain_actor_and_edits_it_in_place():
    actor = own_actor()
    steps = walk_store()
    before = probs_right(actor)
    # First-order checks alone: the walk store's episodes stop at step 30 untruncated, which a
    # fitted Q evaluation values as a walk that never ends.
    config = AvoidanceConfig(steps=200, critic_steps=600, evaluation_steps=0, rounds=1)
    result = avoid(actor, steps, steps["observation"][:, 0] > 0, config, progress=False)
    assert result.declined is None and result.agent.module is actor
    assert (probs_right(actor) < before - 0.05).all()


def test_the_papers_loop_takes_a_plain_actor_and_names_the_critic_its_ppo_form_needs():
    actor = own_actor()
    steps = walk_store(episodes=40, length=10)
    steps["action_log_prob"] = torch.full((steps.shape[0],), -0.69)
    split = split_forget_retain(steps["episode"], steps["observation"][:, 0] > 0)
    result = unlearn(actor, steps, split, UnlearningConfig(steps=5, lr=1e-3), progress=False)
    assert result.gradient_steps == 5
    with pytest.raises(UserError, match=r"bare actor without a critic.*policy_loss='nll'"):
        unlearn(actor, steps, split, UnlearningConfig(steps=5, policy_loss="ppo"), progress=False)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: nn.ModuleList([nn.Linear(4, 2)]), "an Agent wraps a TorchRL actor .* not a ModuleList"),
        (lambda: nn.Linear(4, 2), "not a Linear; wrap your network in TensorDictModule"),
    ],
)
def test_something_that_is_not_an_actor_is_refused_in_one_line(make, message):
    with pytest.raises(UserError, match=message):
        avoid(make(), walk_store(episodes=4), torch.zeros(120, dtype=torch.bool), AvoidanceConfig())
    with pytest.raises(UserError, match=message):
        Agent(make())


def test_an_agent_without_its_sizes_says_how_to_build_one():
    with pytest.raises(UserError, match=r"does not say its n_actions; build it with Agent\.from_actor"):
        Agent(own_actor()).n_actions  # noqa: B018


def test_a_continuous_actor_is_refused_for_the_discrete_methods():
    module = TensorDictModule(
        nn.Sequential(nn.Linear(3, 4), NormalParamExtractor()),
        in_keys=["observation"],
        out_keys=["loc", "scale"],
    )
    actor = ProbabilisticActor(module, in_keys=["loc", "scale"], distribution_class=TanhNormal)
    with pytest.raises(UserError, match="has no logits: an actor of your own must be discrete"):
        Agent.from_actor(actor)


def test_an_actor_that_reads_another_key_is_one_line():
    net = TensorDictModule(nn.Linear(4, 2), in_keys=["pixels"], out_keys=["logits"])
    actor = ProbabilisticActor(net, in_keys=["logits"], distribution_class=Categorical)
    with pytest.raises(UserError, match=r"needs in_keys=\['observation'\]"):
        Agent.from_actor(actor)


def test_the_shipped_agents_load_by_env_and_seed():
    agent = load_shipped_agent("CartPole-v1", seed=44)
    assert agent.metadata["seed"] == 44 and agent.n_actions == 2
    assert load_shipped_agent("LunarLander-v3").metadata["seed"] == 42
    with pytest.raises(UserError, match="no shipped agent for CartPole-v1 seed 7; the package ships"):
        load_shipped_agent("CartPole-v1", seed=7)
    with pytest.raises(UserError, match=r"3 shipped agents for CartPole-v1.*pass seed="):
        load_shipped_agent("CartPole-v1")
