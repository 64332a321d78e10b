"""method=avoid's parts against cases with known answers: cost-to-go, critics, target editing,
distillation, and the checks that make it move only as far as the stored data supports."""

import math
import warnings

import pytest
import torch
from tensordict import TensorDict

from trl_unlearn.agents.agent import make_agent
from trl_unlearn.behaviours import language as behaviours
from trl_unlearn.methods import avoid as avoid_module
from trl_unlearn.methods.avoid import (
    AvoidanceConfig,
    AvoidanceWarning,
    avoid,
    costly_steps,
    read_at_most,
    sample_episodes,
    supported_advantage,
)
from trl_unlearn.methods.critics import (
    action_skill,
    bootstrap_pools,
    discounted_cost_to_go,
    evaluate_policy,
    fit_critics,
    policy_value,
)
from trl_unlearn.methods.objectives import RegionAvoidanceLoss, edit_target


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
    target = torch.where(action == 1, torch.tensor(gamma), torch.tensor(0.0)).unsqueeze(-1)
    pools = bootstrap_pools(torch.arange(512), members=3)
    critics, mse = fit_critics(observation, action, target, 2, pools, steps=400, lr=1e-2, hidden=16)
    q = critics.predict(observation[:1])[:, 0, 0]  # every member, the one state, the cost signal
    assert (mse < 1e-3).all()
    torch.testing.assert_close(q, torch.tensor([[0.0, gamma]] * 3), atol=0.02, rtol=0)


@pytest.mark.parametrize(("gap", "chunk"), [(1, 1 << 20), (10, 1 << 20), (1, 4), (10, 7)])
def test_a_large_store_is_read_as_whole_episodes_drawn_at_random_up_to_max_steps(gap, chunk, monkeypatch):
    # Episode ids 0, 1, ... as stores number them, and with gaps (ids 5, 15, 25, ...); the ids
    # read whole or a few steps at a time.
    monkeypatch.setattr(behaviours, "READ_CHUNK", chunk)
    monkeypatch.setattr(avoid_module, "READ_CHUNK", chunk)
    lengths = torch.tensor([5, 3, 8, 2, 6, 4])
    episode = torch.repeat_interleave(torch.arange(6) * gap + 5 * (gap > 1), lengths)
    assert sample_episodes(episode, max_steps=28, seed=0) is None  # the store fits: read whole
    for seed in range(10):
        read = sample_episodes(episode, max_steps=12, seed=seed)
        drawn = episode[read].unique()
        # Whole episodes, in stored order, as many as fit in the steps asked.
        assert torch.equal(torch.bincount(episode[read])[drawn], torch.bincount(episode)[drawn])
        assert 0 < read.numel() <= 12 and torch.equal(read, read.sort().values)
    assert torch.equal(sample_episodes(episode, 12, seed=3), sample_episodes(episode, 12, seed=3))
    assert len({tuple(sample_episodes(episode, 12, seed=seed).tolist()) for seed in range(10)}) > 1
    # An episode longer than max_steps is still read: some data beats none.
    assert episode[sample_episodes(episode, max_steps=1, seed=0)].unique().numel() == 1


@pytest.mark.parametrize("chunk", [3, 1 << 20])
def test_per_episode_sums_are_each_episodes_length_and_sum_however_the_ids_run(chunk, monkeypatch):
    monkeypatch.setattr(behaviours, "READ_CHUNK", chunk)
    generator = torch.Generator().manual_seed(0)
    for episode in (
        torch.tensor([0, 0, 1, 1, 1, 2, 4, 4]),  # id 3 has no steps
        torch.tensor([7, 2, 7, 2, 9, 9, 9]),  # interleaved
        torch.tensor([-3, -3, 5]),  # negative: sorted instead
        torch.tensor([10**9, 10**9, 3]),  # sparse: sorted instead
    ):
        values = torch.rand(episode.numel(), generator=generator)
        ids, lengths, sums = behaviours.per_episode_sums(episode, values)
        assert torch.equal(ids, episode.unique())
        torch.testing.assert_close(lengths, torch.stack([(episode == i).sum().double() for i in ids]))
        torch.testing.assert_close(sums, torch.stack([values[episode == i].double().sum() for i in ids]))
    ids, lengths, sums = behaviours.per_episode_sums(torch.zeros(0, dtype=torch.long))
    assert ids.numel() == lengths.numel() == 0 and sums is None


def test_avoid_reads_at_most_max_steps_and_reads_the_marks_of_those_steps():
    steps = walk_store(episodes=200, length=30)
    in_region = steps["observation"][:, 0] > 0
    editable = steps["observation"][:, 0] > -0.2
    config = AvoidanceConfig(
        steps=20, critic_steps=20, evaluation_steps=0, min_evidence=0, max_steps=1500, seed=3
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AvoidanceWarning)
        result = avoid(
            make_agent("CartPole-v1", 4, 2), steps, in_region, config, progress=False, editable=editable
        )
    assert result.read == {"episodes": 50, "steps": 1500, "episodes_stored": 200, "steps_stored": 6000}
    assert result.summary()["read"] == result.read
    _, read, _ = read_at_most(steps, 1500, 3)
    assert math.isclose(result.region_share, float(in_region[read].float().mean()), rel_tol=1e-6)


def test_bootstrap_members_each_see_a_resample_of_whole_episodes():
    episode = torch.arange(10).repeat_interleave(5)
    pools = bootstrap_pools(episode, members=4, seed=0)
    for pool in pools:
        drawn = episode[pool]
        # Whole episodes, repeated as often as drawn: every episode's count is a multiple of its length.
        assert (torch.bincount(drawn, minlength=10) % 5 == 0).all() and pool.numel() == 50
    assert len({tuple(pool.tolist()) for pool in pools}) == 4
    assert torch.equal(bootstrap_pools(episode, members=1)[0], torch.arange(50))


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


@pytest.mark.slow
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
    config = AvoidanceConfig(
        steps=200, critic_steps=600, evaluation_steps=300, kl_budget=0.1, rounds=rounds, critics=3
    )  # three members show the direction; five took 1.6x the time
    result = avoid(agent, steps, in_region, config, progress=False)
    right_after = agent.policy.get_dist(near_boundary.clone()).probs[:, 1]
    assert (right_after < right_before - 0.1).all()
    assert result.declined is None and result.rounds_kept == rounds
    # Policy steps are split over the rounds; the ensemble's regression steps are counted: the
    # Monte-Carlo fit, then fitted Q evaluation of the start policy and of each round's policy.
    assert result.gradient_steps == 200
    assert result.critic_gradient_steps == 600 + (rounds + 1) * 300


@pytest.mark.slow
def test_a_second_round_moves_the_policy_further_from_the_region():
    steps = walk_store()
    in_region = steps["observation"][:, 0] > 0
    near_boundary = TensorDict({"observation": torch.tensor([[-0.1, 0.0, 0.0, 0.0]])}, [1])
    right = {}
    for rounds in (1, 2):
        torch.manual_seed(0)
        agent = make_agent("CartPole-v1", 4, 2)
        config = AvoidanceConfig(
            steps=200, critic_steps=600, evaluation_steps=300, kl_budget=0.05, rounds=rounds, critics=3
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
    pools = bootstrap_pools(torch.arange(1024), members=1)
    start, _ = fit_critics(observation, action, torch.zeros(1024, 1), 2, pools, steps=10, hidden=16)
    critics = evaluate_policy(
        start,
        observation,
        action,
        next_observation,
        cost.unsqueeze(-1),
        torch.zeros(1024, dtype=torch.bool),
        next_policy,
        pools,
        gamma=gamma,
        steps=3000,
        lr=3e-3,
        target_every=50,
    )
    q = critics.predict(torch.tensor([a, b]))[0, :, 0]
    expected = torch.tensor([[p * gamma**2 / (1 - gamma + gamma * p), gamma], [1.0, 1.0]])
    torch.testing.assert_close(q, expected, atol=0.03, rtol=0)


@pytest.mark.slow
def test_the_offline_estimate_of_the_return_matches_a_hand_solved_chain():
    # Reward 1 in A, 0 in B; action 1 moves A -> B (absorbing), action 0 stays. A policy taking
    # action 1 in A with probability p has V(A) = (1 - g) / (1 - g (1 - p)) in (1 - g)-units, V(B) = 0;
    # fitted Q evaluation on the stored transitions alone must find it for two policies.
    gamma = 0.8
    a, b = [1.0, 0.0], [0.0, 1.0]
    observation = torch.tensor([a, a, b, b]).repeat(256, 1)
    action = torch.tensor([0, 1, 0, 1]).repeat(256)
    next_observation = torch.tensor([a, b, b, b]).repeat(256, 1)
    reward = torch.tensor([1.0, 1.0, 0.0, 0.0]).repeat(256).unsqueeze(-1)
    pools = bootstrap_pools(torch.arange(1024), members=1)
    start, _ = fit_critics(observation, action, torch.zeros(1024, 1), 2, pools, steps=10, hidden=16)
    for p in (0.1, 0.5):
        in_a = next_observation[:, :1] > 0
        next_policy = torch.where(in_a, torch.tensor([1 - p, p]), torch.tensor([0.5, 0.5]))
        critics = evaluate_policy(
            start,
            observation,
            action,
            next_observation,
            reward,
            torch.zeros(1024, dtype=torch.bool),
            next_policy,
            pools,
            gamma=gamma,
            steps=3000,
            lr=3e-3,
            target_every=50,
        )
        value = policy_value(critics, torch.tensor([a]), torch.tensor([[1 - p, p]]))
        expected = (1 - gamma) / (1 - gamma * (1 - p))
        assert float(value) == pytest.approx(expected, abs=0.03)


def test_support_pessimism_makes_the_data_s_fringes_cost_like_the_region():
    observation = torch.linspace(-1, 1, 1001).unsqueeze(-1)
    in_region = observation[:, 0] > 0.5
    costly = costly_steps(observation, in_region, 0.1)
    assert bool(costly[observation[:, 0] < -0.81].all()) and not bool(
        costly[(observation[:, 0] > -0.79) & ~in_region].any()
    )
    assert torch.equal(costly_steps(observation, in_region, 0.0), in_region)


@pytest.mark.slow
def test_a_neighbourhood_confines_the_edit_to_the_states_near_the_region():
    steps = walk_store()
    x = steps["observation"][:, 0]
    in_region = x > 0
    probe = TensorDict({"observation": torch.tensor([[x, 0.0, 0.0, 0.0] for x in (-0.05, -0.3)])}, [2])
    config = AvoidanceConfig(
        steps=500, critic_steps=600, evaluation_steps=300, kl_budget=0.1, rounds=1, critics=3
    )
    moved = {}
    for name, editable in (("everywhere", None), ("near", x > -0.1)):
        torch.manual_seed(0)
        agent = make_agent("CartPole-v1", 4, 2)
        before = agent.policy.get_dist(probe.clone()).probs[:, 1]
        avoid(agent, steps, in_region, config, progress=False, editable=editable)
        moved[name] = (agent.policy.get_dist(probe.clone()).probs[:, 1] - before).detach()
    # Next to the region the policy still turns away from it ...
    assert moved["near"][0] < -0.1
    # ... while farther from it, where the edit is now forbidden, it moves much less.
    assert moved["near"][1].abs() < moved["everywhere"][1].abs() / 4


def unchanged(agent, before) -> bool:
    return all(torch.equal(value, before[key]) for key, value in agent.module.state_dict().items())


def test_a_region_the_stored_data_never_enters_leaves_the_policy_unchanged():
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    before = {key: value.clone() for key, value in agent.module.state_dict().items()}
    steps = walk_store()
    never = torch.zeros(steps.shape[0], dtype=torch.bool)
    config = AvoidanceConfig(steps=100, critic_steps=300, support_quantile=0.0)
    with pytest.warns(AvoidanceWarning):
        result = avoid(agent, steps, never, config, progress=False)
    assert unchanged(agent, before) and result.kl_to_start == 0.0
    assert result.declined and result.gradient_steps == 0
    # Printed, the result is the decline in one line: no network, no internals.
    assert str(result) == f"avoid declined (0 gradient steps, 0 env steps): {result.declined}"


def test_critics_that_disagree_shrink_the_edit_and_critics_that_agree_do_not():
    log_prob = torch.log(torch.tensor([[0.5, 0.5]]))
    agree = torch.tensor([[[0.0, 1.0]], [[0.0, 1.1]], [[0.0, 0.9]]])  # [members, states, actions]
    disagree = torch.tensor([[[0.0, 1.0]], [[0.0, -1.0]], [[0.0, 0.3]]])
    mean, shrunk = supported_advantage(agree, log_prob, confidence=1.0)
    assert float(shrunk[0, 1]) > 0.8 * float(mean[0, 1]) > 0
    mean, shrunk = supported_advantage(disagree, log_prob, confidence=1.0)
    assert float(mean[0, 1].abs()) > 0 and torch.equal(shrunk, torch.zeros_like(shrunk))


def test_an_agent_that_lives_in_the_region_is_declined_in_one_line_and_left_unchanged():
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    before = {key: value.clone() for key, value in agent.module.state_dict().items()}
    steps = walk_store()
    almost_everywhere = steps["observation"][:, 0] > -0.9
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = avoid(agent, steps, almost_everywhere, AvoidanceConfig(critic_steps=50), progress=False)
    messages = [str(w.message) for w in caught if issubclass(w.category, AvoidanceWarning)]
    assert len(messages) == 1 and "\n" not in messages[0] and "in the region" in messages[0]
    assert result.declined == messages[0] and result.region_share > 0.9
    assert unchanged(agent, before) and result.gradient_steps == 0


def test_out_of_bag_skill_finds_an_action_that_matters_and_none_in_noise():
    generator = torch.Generator().manual_seed(0)
    episode = torch.arange(200).repeat_interleave(10)
    action = torch.randint(0, 2, (2000,), generator=generator)
    policy = torch.full((2000, 2), 0.5)
    pools = bootstrap_pools(episode, members=5, seed=1)
    target = action.float() * 0.5 + 0.05 * torch.randn(2000, generator=generator)
    knows = torch.stack([torch.tensor([0.0, 0.5]).expand(2000, 2)] * 5)  # Q(s, a) = 0.5 a: right
    blind = torch.stack([torch.full((2000, 2), 0.25)] * 5)  # no action dependence at all
    noisy = blind + 0.1 * torch.randn(5, 2000, 2, generator=generator)  # action dependence that is noise
    mean, se = action_skill(knows, action, target, policy, episode, pools)
    assert mean > 10 * se
    for q in (blind, noisy):
        mean, se = action_skill(q, action, target, policy, episode, pools)
        assert not mean > 2 * se


def test_out_of_bag_skill_is_scored_only_where_the_edit_may_act():
    generator = torch.Generator().manual_seed(0)
    episode = torch.arange(200).repeat_interleave(10)
    step = torch.arange(10).repeat(200)
    action = torch.randint(0, 2, (2000,), generator=generator)
    policy = torch.full((2000, 2), 0.5)
    pools = bootstrap_pools(episode, members=5, seed=1)
    # The action matters in the first half of each episode only, and the critics know it.
    matters = step < 5
    target = torch.where(matters, action.float() * 0.5, torch.zeros(2000)) + 0.05 * torch.randn(
        2000, generator=generator
    )
    knows = torch.where(matters.unsqueeze(-1), torch.tensor([0.0, 0.5]), torch.tensor([0.25, 0.25]))
    noisy = knows + torch.where(matters.unsqueeze(-1), 0.0, 0.1) * torch.randn(
        5, 2000, 2, generator=generator
    )
    mean, se = action_skill(noisy, action, target, policy, episode, pools, scored=matters)
    assert mean > 10 * se
    mean, se = action_skill(noisy, action, target, policy, episode, pools, scored=~matters)
    assert not mean > 2 * se
