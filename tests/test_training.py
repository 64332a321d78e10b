"""PPO pre-training: the fast paths change nothing but the speed, unless asked to."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from trl_unlearn.agents import collection, training
from trl_unlearn.agents.agent import make_agent
from trl_unlearn.agents.training import PPOConfig, train_ppo
from trl_unlearn.envs.vector import make_env


def trained_weights(**settings) -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    config = PPOConfig(total_frames=4096, epochs=2, **settings)
    train_ppo(agent, make_env("CartPole-v1", 8), config, seed=3, progress=False)
    return agent.module.state_dict()


def test_the_fast_collection_trains_exactly_as_torchrls_collector_over_the_agents_policy(monkeypatch):
    fast = trained_weights()
    monkeypatch.setattr(collection, "policy_sampler", lambda policy: None)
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
        drawn = collection.rollout_sampler(agent)(observation.clone())
    assert torch.equal(drawn["action"], expected["action"])
    assert torch.equal(drawn["action_log_prob"], expected["action_log_prob"])


@pytest.mark.parametrize(("env_id", "entropy_coeff"), [("CartPole-v1", 0.01), ("Pendulum-v1", 0.0)])
def test_the_training_loss_is_clip_ppo_loss_on_the_agents_operators_bit_for_bit(env_id, entropy_coeff):
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    from trl_unlearn.agents.agent import new_agent
    from trl_unlearn.envs.vector import env_spec

    torch.manual_seed(0)
    agent = new_agent(env_spec(env_id))
    collector = collection.make_collector(
        make_env(env_id, 8, seed=0), agent, frames_per_batch=512, total_frames=512
    )
    batch = next(iter(collector))
    collector.shutdown()
    GAE(gamma=0.99, lmbda=0.95, value_network=agent.value, average_gae=False)(batch)
    flat = batch.reshape(-1).select(*training._PPO_KEYS)
    config = PPOConfig(entropy_coeff=entropy_coeff)
    ours = training._ppo_loss(*training._loss_operators(agent), config)
    # A make_agent CartPole agent's loss runs plain-tensor views of its modules; a Box agent's, its own.
    assert isinstance(ours.actor_network, training._CategoricalActor) == (env_id == "CartPole-v1")
    settings = {
        "clip_epsilon": 0.2,
        "critic_coeff": 0.5,
        "loss_critic_type": "l2",
        "normalize_advantage": True,
    }
    torchrls = ClipPPOLoss(
        agent.policy,
        agent.value,
        entropy_coeff=entropy_coeff,
        entropy_bonus=entropy_coeff > 0,
        functional=False,
        **settings,
    )
    parameters = list(agent.module.parameters())
    assert [id(p) for p in ours.parameters()] == [id(p) for p in torchrls.parameters()], "the same clip order"
    for start in range(0, 512, 64):
        minibatch = flat[start : start + 64]
        for name in ours.out_keys:
            assert torch.equal(ours(minibatch)[name], torchrls(minibatch)[name]), name
        mine = torch.autograd.grad(training._minibatch_loss(ours, compile=False)(minibatch), parameters)
        theirs = torch.autograd.grad(training._minibatch_loss(torchrls, compile=False)(minibatch), parameters)
        assert all(torch.equal(a, b) for a, b in zip(mine, theirs, strict=True))


def test_the_compiled_loss_is_the_eager_loss_up_to_rounding():
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    collector = collection.make_collector(
        make_env("CartPole-v1", 8, seed=0), agent, frames_per_batch=512, total_frames=512
    )
    batch = next(iter(collector))
    GAE(gamma=0.99, lmbda=0.95, value_network=agent.value)(batch)
    minibatch = batch.reshape(-1)[:64].select(*training._PPO_KEYS)
    loss_module = ClipPPOLoss(agent.policy, agent.value, entropy_coeff=0.01, functional=False)
    results = []
    for compile in (False, True):
        agent.module.zero_grad()
        loss = training._minibatch_loss(loss_module, compile=compile)(minibatch)
        loss.backward()
        results.append((loss.detach(), [p.grad.clone() for p in loss_module.parameters()]))
    (eager, eager_grads), (compiled, compiled_grads) = results
    torch.testing.assert_close(compiled, eager, rtol=1e-5, atol=1e-6)
    for want, have in zip(eager_grads, compiled_grads, strict=True):
        torch.testing.assert_close(have, want, rtol=1e-4, atol=1e-6)


def test_compiling_names_a_different_agent_and_the_eager_default_keeps_the_shipped_names():
    from trl_unlearn.store.artefacts import SHIPPED_AGENTS, agent_filename

    shipped = {path.name for path in SHIPPED_AGENTS.glob("CartPole-v1-*.pt")}
    assert agent_filename("CartPole-v1", 42, PPOConfig()) in shipped
    assert agent_filename("CartPole-v1", 42, PPOConfig(compile=True)) not in shipped


def test_compiling_without_a_cpp_compiler_is_one_clear_error(monkeypatch):
    from trl_unlearn.common.errors import UserError

    monkeypatch.setattr(training.shutil, "which", lambda name: None)
    agent = make_agent("CartPole-v1", 4, 2)
    with pytest.raises(UserError, match=r"needs a C\+\+ compiler.*agent.compile=false"):
        train_ppo(agent, make_env("CartPole-v1", 8), PPOConfig(total_frames=2048, compile=True), seed=0)
