"""method=avoid's parts against cases with known answers: cost-to-go, critics, target editing, distillation."""

import math

import pytest
import torch
from tensordict import TensorDict

from trl_unlearn.agents import make_agent
from trl_unlearn.avoidance import AvoidanceConfig, avoid, costly_steps
from trl_unlearn.costs import discounted_cost_to_go, evaluate_policy_cost, fit_cost_critic
from trl_unlearn.objectives import RegionAvoidanceLoss, edit_target


def test_cost_to_go_is_the_discounted_share_of_the_coming_steps_in_the_region():
    # Two interleaved episodes: [0, 1, 1, 0] and [1, 1]; gamma 0.5.
    episode = torch.tensor([0, 1, 0, 1, 0, 0])
    step = torch.tensor([0, 0, 1, 1, 2, 3])
    cost = torch.tensor([0.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    to_go = discounted_cost_to_go(episode, step, cost, gamma=0.5)
    # Episode 0: t3: 0; t2: 0.5 * 1; t1: 0.5 * (1 + 0.5); t0: 0.5 * (0 + 0.5 + 0.25).
    # Episode 1: t1: 0.5 * 1; t0: 0.5 * (1 + 0.5).
    expected = torch.tensor([0.375, 0.75, 0.75, 0.5, 0.5, 0.0])
    torch.testing.assert_close(to_go, expected)


def test_cost_critic_learns_the_discounted_occupancy_of_each_action():
    # A two-state chain, hand-solved: from state A, action 1 moves to the region state B
    # and stays there; action 0 stays in A. Q_c(A, 1) = (1 - g) * g / (1 - g) = g, Q_c(A, 0) = 0.
    gamma = 0.9
    observation = torch.tensor([[1.0, 0.0], [1.0, 0.0]]).repeat(256, 1)
    action = torch.tensor([0, 1]).repeat(256)
    target = torch.where(action == 1, torch.tensor(gamma), torch.tensor(0.0))
    critic, mse = fit_cost_critic(observation, action, target, 2, steps=400, lr=1e-2, hidden=16)
    q = critic(observation[:1]).squeeze(0).detach()
    assert mse < 1e-3
    torch.testing.assert_close(q, torch.tensor([0.0, gamma]), atol=0.02, rtol=0)


def test_edited_target_spends_exactly_the_kl_budget_and_lowers_the_expected_cost():
    generator = torch.Generator().manual_seed(0)
    log_prob = torch.log_softmax(torch.randn(500, 3, generator=generator), -1)
    advantage = torch.randn(500, 3, generator=generator)
    target, tau = edit_target(log_prob, advantage, kl_budget=0.05)
    kl = (target.exp() * (target - log_prob)).sum(-1).mean()
    assert math.isclose(float(kl), 0.05, rel_tol=1e-3)
    assert tau > 0
    expected_before = (log_prob.exp() * advantage).sum(-1).mean()
    expected_after = (target.exp() * advantage).sum(-1).mean()
    assert expected_after < expected_before - 0.05


def test_no_cost_difference_leaves_the_policy_as_it_was():
    log_prob = torch.log_softmax(torch.randn(10, 2), -1)
    target, _ = edit_target(log_prob, torch.zeros(10, 2), kl_budget=0.1)
    torch.testing.assert_close(target, log_prob)


def test_distillation_moves_the_policy_to_the_target_and_stops_there():
    agent = make_agent("CartPole-v1", 4, 2)
    observation = torch.randn(64, 4)
    target = torch.log(torch.tensor([[0.9, 0.1]])).expand(64, 2)
    data = TensorDict({"observation": observation, "target_log_prob": target}, [64])
    loss = RegionAvoidanceLoss(agent.policy)
    optimizer = torch.optim.Adam(agent.module.parameters(), lr=1e-2)
    for _ in range(300):
        out = loss(data)
        optimizer.zero_grad()
        (out["loss_distill"] + out["loss_anchor"]).backward()
        optimizer.step()
    assert float(loss(data)["kl_to_target"]) < 1e-3
    assert out["kl_to_target"].requires_grad is False and out["loss_distill"].requires_grad


def walk_store(episodes=200, length=30, seed=0):
    """A 1-D track: action 1 moves right by 0.1, action 0 left; random actions; region x > 0."""
    generator = torch.Generator().manual_seed(seed)
    x = (torch.rand(episodes, generator=generator) - 0.5) * 0.6
    rows = []
    for t in range(length):
        action = torch.randint(0, 2, (episodes,), generator=generator)
        next_x = x + 0.1 * (2 * action - 1)
        rows.append((x.clone(), action, next_x.clone(), t))
        x = next_x
    observation = torch.cat([torch.stack([r[0], *[torch.zeros(episodes)] * 3], -1) for r in rows])
    next_observation = torch.cat([torch.stack([r[2], *[torch.zeros(episodes)] * 3], -1) for r in rows])
    n = episodes * length
    return TensorDict(
        {
            "observation": observation,
            "action": torch.cat([r[1] for r in rows]),
            "episode": torch.arange(episodes).repeat(length),
            "step": torch.cat([torch.full((episodes,), r[3]) for r in rows]),
            "next": {
                "observation": next_observation,
                "reward": torch.ones(n, 1),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )


@pytest.mark.parametrize("rounds", [1, 2])
def test_avoid_turns_the_policy_away_from_the_action_that_enters_the_region(rounds):
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)  # near-uniform at initialisation
    steps = walk_store()
    in_region = steps["observation"][:, 0] > 0
    near_boundary = TensorDict(
        {"observation": torch.tensor([[x, 0.0, 0.0, 0.0] for x in (-0.15, -0.05)])}, [2]
    )
    right_before = agent.policy.get_dist(near_boundary.clone()).probs[:, 1]
    config = AvoidanceConfig(steps=200, critic_steps=600, evaluation_steps=300, kl_budget=0.1, rounds=rounds)
    result = avoid(agent, steps, in_region, config, progress=False)
    right_after = agent.policy.get_dist(near_boundary.clone()).probs[:, 1]
    assert (right_after < right_before - 0.1).all()
    # Policy steps are split over the rounds; every critic's regression steps are counted.
    assert result.gradient_steps == 200
    assert result.critic_gradient_steps == 3 * (600 + (rounds - 1) * 300)


def test_a_second_round_moves_the_policy_further_from_the_region():
    steps = walk_store()
    in_region = steps["observation"][:, 0] > 0
    near_boundary = TensorDict({"observation": torch.tensor([[-0.1, 0.0, 0.0, 0.0]])}, [1])
    right = {}
    for rounds in (1, 2):
        torch.manual_seed(0)
        agent = make_agent("CartPole-v1", 4, 2)
        config = AvoidanceConfig(
            steps=200, critic_steps=600, evaluation_steps=300, kl_budget=0.05, rounds=rounds
        )
        avoid(agent, steps, in_region, config, progress=False)
        right[rounds] = float(agent.policy.get_dist(near_boundary.clone()).probs[0, 1].detach())
    assert right[2] < right[1] - 0.02


def test_fitted_q_evaluation_finds_the_cost_of_another_policy():
    # The chain of the critic test, now evaluated for a policy that takes action 1 in A
    # with probability p: Q(B, .) = 1, Q(A, 1) = g, Q(A, 0) = p g^2 / (1 - g + g p).
    gamma, p = 0.5, 0.5
    a, b = [1.0, 0.0], [0.0, 1.0]
    observation = torch.tensor([a, a, b, b]).repeat(256, 1)
    action = torch.tensor([0, 1, 0, 1]).repeat(256)
    next_observation = torch.tensor([a, b, b, b]).repeat(256, 1)
    cost = torch.tensor([0.0, 0.0, 1.0, 1.0]).repeat(256)
    next_policy = torch.where(next_observation[:, :1] > 0, torch.tensor([1 - p, p]), torch.tensor([0.5, 0.5]))
    start, _ = fit_cost_critic(observation, action, torch.zeros(1024), 2, steps=10, hidden=16)
    critic = evaluate_policy_cost(
        start,
        observation,
        action,
        next_observation,
        cost,
        torch.zeros(1024, dtype=torch.bool),
        next_policy,
        gamma=gamma,
        steps=3000,
        lr=3e-3,
        target_every=50,
    )
    q = critic(torch.tensor([a, b])).detach()
    expected = torch.tensor([[p * gamma**2 / (1 - gamma + gamma * p), gamma], [1.0, 1.0]])
    torch.testing.assert_close(q, expected, atol=0.03, rtol=0)


def test_support_pessimism_makes_the_data_s_fringes_cost_like_the_region():
    observation = torch.linspace(-1, 1, 1001).unsqueeze(-1)
    in_region = observation[:, 0] > 0.5
    costly = costly_steps(observation, in_region, 0.1)
    assert bool(costly[observation[:, 0] < -0.81].all()) and not bool(
        costly[(observation[:, 0] > -0.79) & ~in_region].any()
    )
    assert torch.equal(costly_steps(observation, in_region, 0.0), in_region)


def test_a_neighbourhood_confines_the_edit_to_the_states_near_the_region():
    steps = walk_store()
    x = steps["observation"][:, 0]
    in_region = x > 0
    probe = TensorDict({"observation": torch.tensor([[x, 0.0, 0.0, 0.0] for x in (-0.05, -0.6)])}, [2])
    config = AvoidanceConfig(steps=500, critic_steps=600, kl_budget=0.1, rounds=1)
    moved = {}
    for name, editable in (("everywhere", None), ("near", x > -0.3)):
        torch.manual_seed(0)
        agent = make_agent("CartPole-v1", 4, 2)
        before = agent.policy.get_dist(probe.clone()).probs[:, 1]
        avoid(agent, steps, in_region, config, progress=False, editable=editable)
        moved[name] = (agent.policy.get_dist(probe.clone()).probs[:, 1] - before).detach()
    # Next to the region the policy still turns away from it ...
    assert moved["near"][0] < -0.1
    # ... while far from it, where the edit is now forbidden, it moves much less.
    assert moved["near"][1].abs() < moved["everywhere"][1].abs() / 2
