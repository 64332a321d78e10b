"""BehavioralUnlearningLoss: ascent on forget steps, descent on retain steps, an anchor to theta_0."""

import re

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss

from trl_unlearn.agents.agent import make_agent
from trl_unlearn.methods.objectives import BehavioralUnlearningLoss, RegionAvoidanceLoss


def batch(n=32, n_forget=16, seed=0):
    generator = torch.Generator().manual_seed(seed)
    forget = torch.zeros(n, dtype=torch.bool)
    forget[:n_forget] = True
    return TensorDict(
        {
            "observation": torch.randn(n, 4, generator=generator),
            "action": torch.randint(0, 2, (n,), generator=generator),
            "action_log_prob": torch.full((n,), -0.7),
            "advantage": torch.randn(n, 1, generator=generator),
            "forget": forget,
        },
        [n],
    )


def log_probs(agent, data):
    with torch.no_grad():
        return agent.policy.get_dist(data.clone()).log_prob(data["action"])


def sgd_step(loss_module, data, terms, lr=0.05):
    out = loss_module(data)
    total = sum(out[t] for t in terms)
    loss_module.zero_grad()
    total.backward()
    with torch.no_grad():
        for p in loss_module.parameters():
            if p.grad is not None:
                p -= lr * p.grad


@pytest.mark.parametrize("policy_loss", ["nll", "ppo"])
def test_forget_term_lowers_the_probability_of_forget_actions(policy_loss):
    agent = make_agent("CartPole-v1", 4, 2)
    data = batch()
    if policy_loss == "ppo":
        data["advantage"] = torch.ones(32, 1)  # ascent on the surrogate of good actions
        data["action_log_prob"] = log_probs(agent, data)
    before = log_probs(agent, data)
    loss = BehavioralUnlearningLoss(agent.policy, policy_loss=policy_loss)
    for _ in range(5):
        sgd_step(loss, data, ["loss_forget"])
    after = log_probs(agent, data)
    forget = data["forget"]
    assert after[forget].mean() < before[forget].mean() - 1e-3


def test_retain_term_raises_the_probability_of_retain_actions():
    agent = make_agent("CartPole-v1", 4, 2)
    data = batch()
    before = log_probs(agent, data)
    loss = BehavioralUnlearningLoss(agent.policy, alpha=1.0)
    for _ in range(5):
        sgd_step(loss, data, ["loss_retain"])
    retain = ~data["forget"]
    assert log_probs(agent, data)[retain].mean() > before[retain].mean() + 1e-3


def test_anchor_is_zero_at_theta0_and_grows_away_from_it():
    agent = make_agent("CartPole-v1", 4, 2)
    loss = BehavioralUnlearningLoss(agent.policy, beta=0.1)
    out = loss(batch())
    assert out["loss_anchor"].item() == 0.0
    distances = []
    for scale in (0.01, 0.1):
        with torch.no_grad():
            for p in agent.policy.parameters():
                p.add_(scale)
        distances.append(loss(batch())["loss_anchor"].item())
    n_params = sum(p.numel() for p in agent.policy.parameters())
    assert distances[0] == pytest.approx(0.1 * n_params * 0.01**2, rel=1e-3)
    assert distances[1] > distances[0]


def test_alpha_and_beta_scale_their_terms():
    agent = make_agent("CartPole-v1", 4, 2)
    data = batch()
    one = BehavioralUnlearningLoss(agent.policy, alpha=1.0)(data)
    three = BehavioralUnlearningLoss(agent.policy, alpha=3.0)(data)
    assert three["loss_retain"].item() == pytest.approx(3 * one["loss_retain"].item(), rel=1e-5)
    assert three["loss_forget"].item() == pytest.approx(one["loss_forget"].item())


def test_ppo_retain_term_is_clip_ppo_surrogate():
    agent = make_agent("CartPole-v1", 4, 2)
    data = batch(n_forget=0)
    data["action_log_prob"] = log_probs(agent, data) + 0.1 * torch.randn(32)
    ours = BehavioralUnlearningLoss(agent.policy, alpha=1.0, policy_loss="ppo")(data)
    ppo = ClipPPOLoss(
        agent.policy, agent.value, entropy_bonus=False, critic_coeff=0.0, normalize_advantage=False
    )
    ppo.loss_mask_key = None
    reference = ppo(data.clone())["loss_objective"]
    assert ours["loss_retain"].item() == pytest.approx(reference.item(), rel=1e-5)


def test_diagnostics_are_detached_and_losses_are_not():
    agent = make_agent("CartPole-v1", 4, 2)
    out = BehavioralUnlearningLoss(agent.policy)(batch())
    for key in ("loss_forget", "loss_retain"):
        assert out[key].requires_grad
    for key in ("forget_log_prob", "retain_log_prob", "anchor_distance", "forget_fraction"):
        assert not out[key].requires_grad
    assert out["forget_fraction"].item() == 0.5


def test_keys_can_be_renamed():
    agent = make_agent("CartPole-v1", 4, 2)
    loss = BehavioralUnlearningLoss(agent.policy)
    loss.set_keys(forget="unwanted")
    data = batch().rename_key_("forget", "unwanted")
    assert "unwanted" in loss.in_keys
    assert torch.isfinite(loss(data)["loss_forget"])
    with pytest.raises(ValueError):
        loss.set_keys(not_a_key="x")


def test_masked_steps_are_left_out_of_both_sets():
    agent = make_agent("CartPole-v1", 4, 2)
    loss = BehavioralUnlearningLoss(agent.policy)
    loss.loss_mask_key = "valid"
    data = batch()
    data["valid"] = torch.ones(32, dtype=torch.bool)
    data["valid"][8:16] = False
    masked = loss(data)["loss_forget"]
    only_valid = loss(torch.cat([data[:8], data[16:]]))["loss_forget"]
    assert masked.item() == pytest.approx(only_valid.item(), rel=1e-5)


def test_works_with_a_continuous_actor():
    module = TensorDictModule(
        nn.Sequential(nn.Linear(3, 4), NormalParamExtractor()),
        in_keys=["observation"],
        out_keys=["loc", "scale"],
    )
    actor = ProbabilisticActor(module, in_keys=["loc", "scale"], distribution_class=TanhNormal)
    data = TensorDict(
        {
            "observation": torch.randn(10, 3),
            "action": torch.rand(10, 2) * 1.8 - 0.9,
            "forget": torch.arange(10) < 5,
        },
        [10],
    )
    out = BehavioralUnlearningLoss(actor)(data)
    (out["loss_forget"] + out["loss_retain"] + out["loss_anchor"]).backward()
    assert all(p.grad is not None for p in actor.parameters())


def test_composes_with_clip_ppo_loss_on_one_actor():
    agent = make_agent("CartPole-v1", 4, 2)
    data = batch()
    data["state_value"] = torch.zeros(32, 1)
    data["value_target"] = torch.zeros(32, 1)
    unlearning = BehavioralUnlearningLoss(agent.policy)
    ppo = ClipPPOLoss(agent.policy, agent.value, entropy_coeff=0.01)
    total = sum(v for k, v in unlearning(data).items() if k.startswith("loss_"))
    total = total + sum(v for k, v in ppo(data.clone()).items() if k.startswith("loss_"))
    total.backward()
    shared = agent.module.module[0].module[0].weight  # the trunk both losses train
    assert shared.grad is not None and shared.grad.abs().sum() > 0


def test_moves_with_the_module_state_dict():
    agent = make_agent("CartPole-v1", 4, 2)
    loss = BehavioralUnlearningLoss(agent.policy, beta=0.5)
    state = loss.state_dict()
    assert any(key.startswith("anchor_params") for key in state)
    assert state["beta"].item() == 0.5


@pytest.mark.parametrize(
    ("policy_loss", "entry", "key"),
    [
        ("nll", "forget", "forget"),
        ("nll", "action", "action"),
        ("ppo", "advantage", "advantage"),
        ("ppo", "sample_log_prob", "action_log_prob"),
    ],
)
def test_a_missing_entry_is_named_with_the_set_keys_that_renames_it(policy_loss, entry, key):
    loss = BehavioralUnlearningLoss(make_agent("CartPole-v1", 4, 2).policy, policy_loss=policy_loss)
    data = batch().exclude(key)
    with pytest.raises(
        KeyError, match=re.escape(f"'{key}' ({entry})") + ".*" + re.escape(f"set_keys({entry}=")
    ):
        loss(data)
    loss.set_keys(**{entry: "renamed"})
    data["renamed"] = batch()[key]
    assert torch.isfinite(loss(data)["loss_forget"])


def test_a_missing_target_is_named_by_the_avoidance_loss():
    loss = RegionAvoidanceLoss(make_agent("CartPole-v1", 4, 2).policy)
    with pytest.raises(KeyError, match=re.escape("set_keys(target_log_prob=...)")):
        loss(TensorDict({"observation": torch.randn(8, 4)}, [8]))


def test_a_missing_observation_is_named_as_the_actors_input():
    loss = BehavioralUnlearningLoss(make_agent("CartPole-v1", 4, 2).policy)
    with pytest.raises(KeyError, match="actor reads 'observation'"):
        loss(batch().exclude("observation"))
