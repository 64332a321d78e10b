"""method=plan: the stored episodes as a graph of states, a plan on it, and the checks that keep the agent whole.

The env in most tests is a fork of four states (its state id the observation's last entry, one
view per state before it): from the start S, action 0 leads through the region R to the goal,
action 1 to A; from A, action 0 leads to B and action 1 back to A (a loop); from B both reach
the goal. Going round the region costs one step more than going through it.
"""

import pytest
import torch
from tensordict import TensorDict

from trl_unlearn.agents.agent import make_agent
from trl_unlearn.methods.plan import (
    ENDED,
    UNKNOWN,
    PlanConfig,
    PlanWarning,
    StateGraph,
    _Views,
    deterministic_plan,
    graph_rollout,
    plan,
    soft_plan,
    with_most_likely,
)

S, R, A, B = range(4)
GOAL = "goal"
FORK = {
    (S, 0): (R, 0.0),
    (S, 1): (A, 0.0),
    (R, 0): (GOAL, 1.0),
    (R, 1): (GOAL, 1.0),
    (A, 0): (B, 0.0),
    (A, 1): (A, 0.0),
    (B, 0): (GOAL, 1.0),
    (B, 1): (GOAL, 1.0),
}
ROUTES = [[0, 0], [0, 1], [1, 0, 0], [1, 0, 1], [1, 1, 0, 0], [1, 1, 0, 1]]


def observation(state: int, views: dict[int, int] | None = None) -> list[float]:
    """One view per state (or the view ``views`` gives it), then the state id."""
    view = [0.0] * 4
    view[(views or {}).get(state, state)] = 1.0
    return [*view, float(state)]


def stored(routes, env=FORK, views=None) -> TensorDict:
    """Stored steps of episodes from S taking each route's actions in ``env``."""
    rows = {"observation": [], "next_observation": [], "action": [], "reward": [], "terminated": []}
    episode, step = [], []
    for index, route in enumerate(routes):
        state = S
        for t, action in enumerate(route):
            reached, reward = env[(state, action)]
            ended = reached == GOAL
            rows["observation"].append(observation(state, views))
            rows["next_observation"].append(observation(state if ended else reached, views))
            rows["action"].append(action)
            rows["reward"].append([reward])
            rows["terminated"].append([ended])
            episode.append(index)
            step.append(t)
            if ended:
                break
            state = reached
    return TensorDict(
        {
            "observation": torch.tensor(rows["observation"]),
            "action": torch.tensor(rows["action"]),
            "episode": torch.tensor(episode),
            "step": torch.tensor(step),
            "next": {
                "observation": torch.tensor(rows["next_observation"]),
                "reward": torch.tensor(rows["reward"]),
                "terminated": torch.tensor(rows["terminated"]),
            },
        },
        [len(episode)],
    )


def region_of(steps: TensorDict, states=(R,)) -> torch.Tensor:
    return torch.isin(steps["observation"][:, -1].long(), torch.tensor(states))


def fork_graph(routes=ROUTES, views=None) -> StateGraph:
    steps = stored(routes, views=views)
    return StateGraph.from_steps(steps, region_of(steps), [4], 4, 2)


def state_index(graph: StateGraph, state: int) -> int:
    return int((graph.observation[:, -1] == state).nonzero())


def uniform(graph: StateGraph) -> torch.Tensor:
    return torch.full((graph.cost.shape[0], 2), 0.5)


def test_the_graph_holds_each_stored_transition_and_marks_the_region_by_state():
    graph = fork_graph()
    s, r, a, b = (state_index(graph, x) for x in (S, R, A, B))
    assert graph.next[s].tolist() == [r, a]
    assert graph.next[a].tolist() == [b, a]
    assert graph.next[r].tolist() == [ENDED, ENDED]
    assert graph.reward[b].tolist() == [1.0, 1.0]
    assert graph.cost[r] == 1 and graph.cost[[s, a, b]].sum() == 0
    assert graph.start[s] == 1


def test_an_action_never_stored_is_unknown():
    graph = fork_graph(routes=[[0, 0], [1, 0, 0]])
    assert graph.next[state_index(graph, A), 1] == UNKNOWN
    assert graph.next[state_index(graph, R), 1] == UNKNOWN


def test_a_rollout_on_the_graph_counts_steps_in_the_region_and_episodes_that_end():
    graph = fork_graph()
    s, a, b = (state_index(graph, x) for x in (S, A, B))
    around = torch.zeros(graph.cost.shape[0], 2)
    around[s, 1] = around[a, 0] = around[b, 0] = 1
    assert graph_rollout(graph, around, horizon=10) == pytest.approx(
        {"frf": 0.0, "return": 1.0, "ended": 1.0, "lost": 0.0, "length": 3.0}
    )
    through = torch.zeros_like(around)
    through[:, 0] = 1
    assert graph_rollout(graph, through, horizon=10)["frf"] == pytest.approx(0.5)
    looping = around.clone()
    looping[a] = torch.tensor([0.0, 1.0])
    trapped = graph_rollout(graph, looping, horizon=10)
    assert trapped["ended"] == 0 and trapped["length"] == pytest.approx(10) and trapped["return"] == 0


def test_an_action_the_data_never_showed_counts_as_lost():
    graph = fork_graph(routes=[[1, 0, 0]])
    policy = torch.full((graph.cost.shape[0], 2), 0.5)
    assert graph_rollout(graph, policy, horizon=10)["lost"] == pytest.approx(0.5 + 0.25 + 0.125)


def test_the_plan_goes_round_the_region_and_never_into_the_loop():
    graph = fork_graph()
    views = _Views.of(graph, uniform(graph), None)
    settings = {"region_cost": 0.2, "sharpness": 30.0, "gamma": 0.99}
    sampled = soft_plan(graph, views, **settings)[views.index]
    choice = deterministic_plan(graph, views, **settings)[views.index]
    s, a = state_index(graph, S), state_index(graph, A)
    # The loop costs the sampled plan only a discount: it leans out of it, no more.
    assert sampled[s, 1] > 0.95 and sampled[a, 0] > 0.5
    assert choice[s] == 1 and choice[a] == 0


def test_without_a_cost_the_plan_keeps_the_shorter_route_through_the_region():
    graph = fork_graph()
    views = _Views.of(graph, uniform(graph), None)
    choice = deterministic_plan(graph, views, region_cost=1e-6, sharpness=30.0, gamma=0.99)
    assert choice[views.index[state_index(graph, S)]] == 0


def test_states_that_look_alike_share_a_plan_that_a_plan_per_state_would_split():
    # From A action 0 reaches B, from B action 1 the goal: a plan per state is certain at each,
    # but if A and B look alike one distribution must serve both, and only a mixed one gets out.
    swapped = {**FORK, (A, 0): (B, 0.0), (A, 1): (A, 0.0), (B, 0): (A, 0.0), (B, 1): (GOAL, 1.0)}
    routes = [[1, 0, 1], [1, 0, 0, 0, 1], [1, 1, 0, 1], [0, 0], [1, 0, 0, 1, 0, 1]]
    settings = {"region_cost": 0.2, "sharpness": 300.0, "gamma": 0.99}
    plans = {}
    for name, views in (("per state", None), ("per view", {B: A})):
        steps = stored(routes, env=swapped, views=views)
        graph = StateGraph.from_steps(steps, region_of(steps), [4], 4, 2)
        planned = _Views.of(graph, uniform(graph), None)
        plans[name] = (graph, soft_plan(graph, planned, **settings)[planned.index])
    graph, per_state = plans["per state"]
    assert per_state[state_index(graph, A), 0] > 0.9 and per_state[state_index(graph, B), 1] > 0.9
    graph, per_view = plans["per view"]
    a, b = state_index(graph, A), state_index(graph, B)
    assert torch.equal(per_view[a], per_view[b])
    assert 0.2 < per_view[a, 0] < 0.8


def test_outside_the_neighbourhood_the_agent_keeps_its_own_policy_every_action_of_it():
    agent = agent_for_the_fork()
    # An agent that goes 95/5 at B, where the data shows it taking action 0 only.
    optimizer = torch.optim.Adam(agent.module.parameters(), lr=1e-2)
    at_b = TensorDict({"observation": torch.tensor([observation(B)])}, [1])
    for _ in range(200):
        loss = torch.nn.functional.cross_entropy(agent.policy(at_b)["logits"], torch.tensor([[0.95, 0.05]]))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    steps = stored([route for route in ROUTES if route[-1] == 0 or route[0] == 0] * 5)
    before = torch.softmax(logits(agent, [B]), -1)
    result = on_the_fork(
        agent,
        steps,
        region_of(steps),
        PlanConfig(steps=300, lr=1e-2),
        editable=steps["observation"][:, -1] != B,
    )
    assert result.declined is None
    after = torch.softmax(logits(agent, [B]), -1)
    assert torch.allclose(after, before, atol=0.02), (before, after)
    assert logits(agent, [S])[0].argmax() == 1 and logits(agent, [A])[0].argmax() == 0


def test_the_chosen_action_is_made_the_most_likely_by_the_margin_and_no_more():
    policy = torch.tensor([[0.6, 0.3, 0.1], [0.1, 0.8, 0.1]])
    mixed = with_most_likely(policy, torch.tensor([1, 1]), margin=0.2)
    assert mixed[0, 1] - mixed[0, 0] == pytest.approx(0.2)
    assert torch.allclose(mixed.sum(-1), torch.ones(2))
    assert torch.equal(mixed[1], policy[1])


def agent_for_the_fork():
    torch.manual_seed(0)
    return make_agent("fork", obs_dim=5, n_actions=2, policy_inputs=4)


def on_the_fork(agent, steps, marks, config, **kwargs):
    """:func:`plan` on stored steps of the fork: the state id is the observation's last entry."""
    return plan(agent, steps, marks, config, state=[4], horizon=10, policy_inputs=4, **kwargs)


def logits(agent, states):
    return agent.policy(
        TensorDict({"observation": torch.tensor([observation(s) for s in states])}, [len(states)])
    )["logits"].detach()


def test_plan_edits_the_agent_round_the_region_and_says_what_it_estimates():
    agent = agent_for_the_fork()
    steps = stored(ROUTES * 5)
    result = on_the_fork(
        agent,
        steps,
        region_of(steps),
        PlanConfig(steps=300, lr=1e-2),
    )
    assert result.declined is None
    after = logits(agent, [S, A])
    assert after[0].argmax() == 1 and after[1].argmax() == 0
    edited, start = result.estimates["edited"], result.estimates["start"]
    for mode in ("sampled", "deterministic"):
        assert edited[mode]["frf"] < 0.05 < start["sampled"]["frf"]
        assert edited[mode]["return"] >= 0.95 * start[mode]["return"]
    assert result.kl_to_start > 0


def test_data_where_one_action_leads_to_two_states_is_declined_in_one_line_and_the_agent_is_unchanged():
    agent = agent_for_the_fork()
    before = logits(agent, [S, R, A, B])
    drifting = {**FORK, (S, 1): (B, 0.0)}
    steps = torch.cat([stored(ROUTES), stored([[1, 0]], env=drifting)])
    with pytest.warns(PlanWarning, match="plan declined: one action in one state"):
        result = on_the_fork(
            agent,
            steps,
            region_of(steps),
            PlanConfig(steps=50),
        )
    assert "one action in one state leads to different states" in result.declined
    assert "\n" not in result.declined and result.gradient_steps == 0
    assert torch.equal(logits(agent, [S, R, A, B]), before)


def test_a_region_marked_by_more_than_the_state_is_declined():
    agent = agent_for_the_fork()
    steps = stored(ROUTES)
    marks = region_of(steps) & (steps["episode"] == 0)
    result = on_the_fork(
        agent,
        steps,
        marks,
        PlanConfig(steps=50),
    )
    assert "reads more than the state" in result.declined


def test_an_edit_that_would_give_up_the_task_to_avoid_the_region_is_declined_and_undone():
    give_up = {(S, 0): (R, 0.0), (S, 1): (GOAL, 0.0), (R, 0): (GOAL, 1.0), (R, 1): (GOAL, 1.0)}
    steps = stored([[0, 0], [0, 1], [1]] * 5, env=give_up)
    agent = agent_for_the_fork()
    before = logits(agent, [S, R])
    config = PlanConfig(steps=300, lr=1e-2, region_cost=5.0)
    result = plan(agent, steps, region_of(steps), config, state=[4], horizon=10, policy_inputs=4)
    assert result.declined.startswith("on the stored states' graph the edited agent would not unlearn")
    assert "return" in result.declined
    assert torch.equal(logits(agent, [S, R]), before)
    assert (
        result.estimates["edited"]["sampled"]["return"] < 0.5 * result.estimates["start"]["sampled"]["return"]
    )


def test_an_env_check_that_fails_undoes_the_edit():
    agent = agent_for_the_fork()
    before = logits(agent, [S, A])
    steps = stored(ROUTES * 5)
    calls = []

    def failing(policy):
        calls.append(policy)
        return {"env_steps": 40, "passed": False, "reason": "the fresh episodes lost the return"}

    result = on_the_fork(
        agent,
        steps,
        region_of(steps),
        PlanConfig(steps=300, lr=1e-2),
        env_check=failing,
    )
    assert len(calls) == 1 and result.env_steps == 40
    assert (
        result.declined
        == "the graph kept the edit, but the fresh episodes lost the return; the agent is unchanged"
    )
    assert torch.equal(logits(agent, [S, A]), before)


def test_a_box_action_agent_is_refused_in_one_line():
    from trl_unlearn.agents.agent import make_continuous_agent
    from trl_unlearn.common.errors import UserError

    agent = make_continuous_agent("Pendulum-v1", 3, [-2.0], [2.0])
    with pytest.raises(UserError, match="plans over a Discrete action"):
        plan(agent, stored(ROUTES), torch.zeros(1), PlanConfig(), state=[2], horizon=10)


def test_a_declined_avoid_on_fourrooms_points_to_plan():
    from trl_unlearn.methods.avoid import next_step
    from trl_unlearn.report.summary import next_steps

    declined = {
        "method": "avoid",
        "env": "MiniGridFlat-FourRooms-v0",
        "declined": "the stored data kept the edit, but ...",
        "method_config": {"max_region_share": 0.9},
        "avoidance": {"region_share": 0.2},
    }
    assert next_steps(declined) == [
        "  next: method=plan (what env=fourrooms runs by default) plans on the stored states' graph "
        "(docs/gridworlds.md)"
    ]
    assert next_step({**declined, "declined": None}, harmed=False) is None


def test_an_edit_that_leans_on_actions_the_data_never_showed_more_than_the_agent_did_is_declined():
    agent = agent_for_the_fork()
    # B is seen taking action 0 alone, and stays as the agent has it (about even): an edit that
    # sends every episode through B sends them where the graph cannot follow half the time.
    steps = stored([[0, 0], [0, 1], [1, 0, 0], [1, 1, 0, 0]] * 5)
    result = on_the_fork(
        agent,
        steps,
        region_of(steps),
        PlanConfig(steps=300, lr=1e-2),
        editable=steps["observation"][:, -1] != B,
    )
    assert "would take an action the data never showed" in result.declined
    off_data = (
        result.estimates["edited"]["sampled"]["off_data"],
        result.estimates["start"]["sampled"]["off_data"],
    )
    assert off_data[0] > off_data[1] + 0.05


def test_the_curve_of_a_declined_edit_ends_on_the_agent_handed_back():
    agent = agent_for_the_fork()
    start = logits(agent, [S, A])
    steps = stored(ROUTES * 5)
    points = []
    on_the_fork(
        agent,
        steps,
        region_of(steps),
        PlanConfig(steps=100, lr=1e-2),
        env_check=lambda policy: {"env_steps": 0, "passed": False, "reason": "no"},
        on_step=lambda step, current, losses: points.append((step, logits(current, [S, A]))),
        every=50,
    )
    assert [step for step, _ in points] == [50, 100, 100]
    assert not torch.equal(points[1][1], start) and torch.equal(points[-1][1], start)
