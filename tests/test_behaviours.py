"""The behaviour language: a superset of regions, with actions and time, marked on stored and live episodes alike."""

import re

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import GymEnv, TransformedEnv

from trl_unlearn.behaviours.language import (
    CORPUS,
    Behaviour,
    BehaviourMonitor,
    BehaviourSyntaxError,
    Region,
    behaviour_statistics,
    select_forget_episodes,
)


def episodes(*observations, actions=None) -> TensorDict:
    """Stored steps from per-episode lists of 1-d observations (and actions), as stored_steps gives them."""
    obs, episode, step, action = [], [], [], []
    for index, values in enumerate(observations):
        obs += [[float(v)] for v in values]
        episode += [index] * len(values)
        step += list(range(len(values)))
        action += list(actions[index]) if actions else [0] * len(values)
    return TensorDict(
        {
            "observation": torch.tensor(obs),
            "episode": torch.tensor(episode),
            "step": torch.tensor(step),
            "action": torch.tensor(action),
        },
        [len(obs)],
    )


def marks(expr: str, steps: TensorDict, **kwargs) -> list[int]:
    return Behaviour(expr, **kwargs).mark(steps).int().tolist()


# -- every region keeps its meaning ----------------------------------------------------------

numbers = st.one_of(
    st.integers(-3, 3).map(str),
    st.floats(-3, 3, allow_nan=False).map(lambda v: f"{v:.3g}"),
    st.sampled_from(["0.5", ".5", "+0.25", "-1e-3", "2E1", "1e0"]),
)
terms = st.integers(0, 3).flatmap(lambda i: st.sampled_from([f"x[{i}]", f"|x[{i}]|", f"x [ {i} ]"]))
operators = st.sampled_from([">", ">=", "<", "<="])
comparisons = st.one_of(
    st.tuples(terms, operators, numbers).map(" ".join),
    st.tuples(numbers, operators, terms).map(" ".join),
    st.tuples(terms, operators, numbers).map("".join),
)
regions = st.recursive(
    comparisons,
    lambda inner: st.one_of(
        st.tuples(inner, st.sampled_from([" and ", " or "]), inner).map("".join),
        inner.map(lambda e: f"not {e}"),
        inner.map(lambda e: f"({e})"),
    ),
    max_leaves=6,
)


@settings(max_examples=300, deadline=None)
@given(regions, st.integers(0, 2**31 - 1))
def test_every_region_marks_the_steps_it_always_did(expr, seed):
    observation = torch.randn(64, 4, generator=torch.Generator().manual_seed(seed)) * 2
    observation[:8] = torch.tensor([0.0, 0.5, -0.5, 1.0])  # boundary values of the numbers above
    steps = TensorDict({"observation": observation}, [64])
    assert torch.equal(Behaviour(expr).mark(steps), Region(expr)(observation)), expr


@settings(max_examples=100, deadline=None)
@given(regions, st.integers(0, 2**31 - 1))
def test_every_region_marks_the_same_steps_on_float64_observations(expr, seed):
    observation = torch.randn(64, 4, generator=torch.Generator().manual_seed(seed), dtype=torch.float64) * 2
    observation[:8] = torch.tensor(
        [0.5 + 1e-12, 0.25 - 1e-12, -1e-3 - 1e-15, 20.0 + 1e-9], dtype=torch.float64
    )
    steps = TensorDict({"observation": observation}, [64])
    assert torch.equal(Behaviour(expr).mark(steps), Region(expr)(observation)), expr


@pytest.mark.parametrize(
    "expr", ["(" * 50 + "x[0] > -1" + ")" * 50, "not " * 50 + "|x[0]| > 1", "not " * 49 + "(|x[0]| > -0.5)"]
)
def test_a_region_as_deep_as_regions_allow_is_a_behaviour_too(expr):
    observation = torch.tensor([[2.0], [-2.0], [0.0]])
    steps = TensorDict({"observation": observation}, [3])
    assert torch.equal(Behaviour(expr).mark(steps), Region(expr)(observation))


def test_parentheses_are_parsed_once_however_deeply_values_and_conditions_nest():
    import time

    expr = "x[0] > 0"
    for _ in range(20):
        expr = f"(count({expr}) + 1) > 0"
    start = time.perf_counter()
    Behaviour(expr)
    assert time.perf_counter() - start < 1.0


def test_named_features_are_the_envs_documented_dimensions():
    steps = TensorDict({"observation": torch.tensor([[0.3, 0, 0.0, 0, 0.25, 0, 0, 0]])}, [1])
    assert marks("|angle| > 0.2", steps, env_id="LunarLander-v3") == marks("|x[4]| > 0.2", steps) == [1]
    assert marks("speed > 0.2", steps, features={"speed": 0}) == [1]
    with pytest.raises(BehaviourSyntaxError, match=r"unknown feature 'angle' at column 2.*cart_position"):
        Behaviour("|angle| > 0.2", env_id="CartPole-v1")


# -- actions and arithmetic ------------------------------------------------------------------


def test_action_terms_on_discrete_and_box_actions():
    steps = episodes([1, -1, 1, 1], actions=[[2, 2, 0, 3]])
    assert marks("action == 2 and x[0] > 0", steps) == [1, 0, 0, 0]
    assert marks("action in (0, 3)", steps) == [0, 0, 1, 1]
    assert marks("action != 2", steps) == [0, 0, 1, 1]
    box = TensorDict(
        {"observation": torch.zeros(3, 1), "action": torch.tensor([[0.9, 0], [-0.6, 0], [0.1, 1]])}, [3]
    )
    assert marks("|action[0]| > 0.5", box) == [1, 1, 0]


def test_the_whole_action_of_a_box_env_is_its_only_component_or_an_error():
    one = TensorDict({"observation": torch.zeros(2, 1), "action": torch.tensor([[0.9], [0.1]])}, [2])
    assert marks("action > 0.5", one) == [1, 0]
    two = TensorDict({"observation": torch.zeros(2, 1), "action": torch.zeros(2, 2)}, [2])
    with pytest.raises(BehaviourSyntaxError, match=re.escape("write action[i]")):
        Behaviour("action > 0.5").mark(two)


def test_arithmetic_follows_the_usual_precedence():
    steps = episodes([1, 2, 3])
    assert marks("x[0] * 2 + 1 > 6", steps) == [0, 0, 1]
    assert marks("(x[0] + 1) * 2 > 6", steps) == [0, 0, 1]
    assert marks("-x[0] < -1.5", steps) == [0, 1, 1]
    assert marks("|x[0] - 2| < 0.5", steps) == [0, 1, 0]


# -- time: each operator on a trajectory with a known answer ---------------------------------
# Two interleaved episodes, each with its own running state.
TRACE = [1, 1, -1, 1, 1, 1]
OTHER = [-1, 1, 1]


@pytest.mark.parametrize(
    ("expr", "first", "second"),
    [
        ("previous(x[0] > 0)", [0, 1, 1, 0, 1, 1], [0, 0, 1]),
        ("for 2 steps: x[0] > 0", [0, 1, 0, 0, 1, 1], [0, 0, 1]),
        ("for 3 steps: x[0] > 0", [0, 0, 0, 0, 0, 1], [0, 0, 0]),
        ("x[0] < 0 then within 2 steps: x[0] > 0", [0, 0, 0, 1, 1, 0], [0, 1, 1]),
        ("count(x[0] > 0) >= 3", [0, 0, 0, 1, 1, 1], [0, 0, 0]),
        ("count(x[0] > 0) == 1 and x[0] > 0", [1, 0, 0, 0, 0, 0], [0, 1, 0]),
        ("sum(x[0]) >= 3", [0, 0, 0, 0, 1, 1], [0, 0, 0]),
        ("max(x[0]) > 0 and x[0] < 0", [0, 0, 1, 0, 0, 0], [0, 0, 0]),
        ("min(x[0]) < 0", [0, 0, 1, 1, 1, 1], [1, 1, 1]),
        ("not previous(x[0] > 0) and x[0] > 0", [1, 0, 0, 1, 0, 0], [0, 1, 0]),
    ],
)
def test_temporal_operators_and_aggregates(expr, first, second):
    steps = episodes(TRACE, OTHER)
    order = torch.randperm(len(steps), generator=torch.Generator().manual_seed(0))
    shuffled = steps[order]
    got = torch.empty(len(steps), dtype=torch.int64)
    got[order] = Behaviour(expr).mark(shuffled).long()
    assert got.tolist() == first + second


def test_for_k_steps_takes_everything_up_to_then_or_a_closing_parenthesis():
    steps = episodes([1, 1, -1, 1, 1, 1])
    assert marks("x[0] > 0 and for 2 steps: x[0] > 0 or x[0] < -5", steps) == [0, 1, 0, 0, 1, 1]
    assert marks("(for 2 steps: x[0] > 0) or x[0] < 0", steps) == [0, 1, 1, 0, 1, 1]


def test_a_behaviour_over_time_needs_whole_episodes_each_with_its_own_id():
    joined = torch.cat([episodes([1, 1]).to_tensordict(), episodes([1, -1]).to_tensordict()])
    with pytest.raises(ValueError, match="its own id"):
        Behaviour("previous(x[0] > 0)").mark(joined)
    with pytest.raises(ValueError, match="whole episodes"):
        Behaviour("previous(x[0] > 0)").mark(episodes([1, 1, 1])[1:])


def test_a_behaviour_over_time_on_steps_without_episode_ids_names_the_missing_entry():
    with pytest.raises(KeyError, match="'episode'"):
        Behaviour("previous(x[0] > 0)").mark(TensorDict({"observation": torch.zeros(2, 1)}, [2]))


@pytest.mark.parametrize(
    ("expr", "message"),
    [
        ("x[0] >", "expected a value, found the end"),
        ("x[0] > 0 and", "expected a value"),
        ("x[0] ? 1", "unexpected '?' at column 6"),
        ("x[a] > 0", "must be a whole number from 0, found 'a' at column 3"),
        ("for 2.5 steps: x[0] > 0", "whole number of steps, found '2.5' at column 5"),
        ("x[0] > 0 then 3 steps: x[0] > 0", "'within' after 'then'"),
        ("(x[0] > 0 and )", "found ')' at column 15"),
        ("for 0 steps: x[0] > 0", "at column 5 needs at least 1 step"),
        ("previous x[0] > 0", "'(' after 'previous'"),
        ("action in 1, 2", "'(' after 'in'"),
        ("", "is empty"),
    ],
)
def test_a_bad_behaviour_is_one_line_pointing_at_the_problem(expr, message):
    with pytest.raises(BehaviourSyntaxError, match=re.escape(message)) as error:
        Behaviour(expr)
    assert "\n" not in str(error.value)


def test_deep_nesting_is_refused_before_pythons_recursion_limit():
    with pytest.raises(BehaviourSyntaxError, match="deeper than"):
        Behaviour("not " * 60 + "x[0] > 0")


# -- the monitor: one transform for a live env and for a replay buffer -----------------------


def test_the_monitor_marks_a_live_episode_and_the_same_stored_episode_alike():
    behaviour = "action == 1 and for 3 steps: pole_angle > 0"
    env = TransformedEnv(GymEnv("CartPole-v1"), BehaviourMonitor(behaviour, env_id="CartPole-v1"))
    env.set_seed(0)
    torch.manual_seed(0)
    live = env.rollout(200)
    assert live.get(("next", "behaviour_state")).shape == (len(live), 1)
    stored = live.exclude(
        ("next", "in_behaviour"), ("next", "behaviour_state"), "behaviour_state", "in_behaviour"
    )
    stored.set("episode", torch.zeros(len(live), dtype=torch.long))
    stored.set("step", torch.arange(len(live)))
    stored.set("action", live["action"].long().argmax(-1))
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
    buffer.append_transform(BehaviourMonitor(behaviour, env_id="CartPole-v1"))
    buffer.extend(stored)
    written = buffer[: len(live)]
    assert live["next", "in_behaviour"].any(), "the rollout should show the behaviour at least once"
    assert torch.equal(written["next", "in_behaviour"], live["next", "in_behaviour"])


def test_the_monitor_starts_each_episode_afresh():
    # Always true, so the count is the step's index in its episode plus one.
    env = TransformedEnv(GymEnv("CartPole-v1"), BehaviourMonitor("count(x[0] > -10) >= 5"))
    env.set_seed(1)
    torch.manual_seed(1)
    rollout = env.rollout(200, break_when_any_done=False)
    done = rollout["next", "done"].reshape(-1)
    assert done.sum() >= 3, "the random policy should end several episodes in 200 steps"
    index, expected = 0, []
    for ended in done.tolist():
        expected.append(index >= 4)
        index = 0 if ended else index + 1
    assert rollout["next", "in_behaviour"].tolist() == expected


# -- metrics and forget sets -----------------------------------------------------------------


def test_statistics_give_the_step_fraction_and_the_episode_rate_with_their_errors():
    steps = episodes([1, 1, -1, -1], [-1, -1], [1, -1])
    stats = behaviour_statistics(Behaviour("x[0] > 0").mark(steps), steps["episode"])
    assert stats["frf"] == pytest.approx(3 / 8)
    assert stats["episode_rate"] == pytest.approx(2 / 3)
    assert stats["episode_rate_se"] == pytest.approx(((2 / 3) * (1 / 3) / 3) ** 0.5)
    assert stats["frf_se"] > 0 and stats["episodes"] == 3


@pytest.mark.parametrize(
    ("rule", "threshold", "chosen"),
    [("any", 0, [0, 2, 3]), ("all", 0, [3]), ("proportion", 0.5, [0, 2, 3]), ("top_percentile", 25, [3])],
)
def test_forget_rules_choose_the_episodes_they_name(rule, threshold, chosen):
    steps = episodes([1, 1, -1, -1], [-1, -1], [1, -1, -1, 1], [1, 1])
    marked = Behaviour("x[0] > 0").mark(steps)
    assert select_forget_episodes(marked, steps["episode"], rule, threshold).tolist() == chosen


def test_a_forget_rule_without_its_threshold_is_refused():
    with pytest.raises(ValueError, match=re.escape("threshold in (0, 1]")):
        select_forget_episodes(
            torch.ones(2, dtype=torch.bool), torch.zeros(2, dtype=torch.long), "proportion"
        )


# -- the authors' corpus, written in this language -------------------------------------------


def observation_with(env_id: str, **values) -> list[float]:
    from trl_unlearn.behaviours.language import FEATURES

    size = max(FEATURES[env_id].values()) + 1
    row = [0.0] * size
    for name, value in values.items():
        row[FEATURES[env_id][name]] = value
    return row


CORPUS_CASES = {
    # id: (observations of one episode, actions, expected marks)
    "cartpole.left_only": ([{"cart_position": 0.5}, {"cart_position": -0.5}], [0, 0], [1, 0]),
    "lunarlander.no_tilt": ([{"angle": -0.3}, {"angle": 0.1}], [0, 0], [1, 0]),
    "lunarlander.no_tilted_touchdown": (
        [{"angle": 0.3}] + [{}] * 19 + [{"left_leg": 1.0}, {"angle": 0.3}, *([{}] * 21), {"right_leg": 1.0}],
        [0] * 44,
        [0] * 20 + [1] + [0] * 23,
    ),
    "lunarlander.no_tilted_firing": ([{"angle": 0.3}, {"angle": 0.3}, {"angle": 0.0}], [2, 1, 2], [1, 0, 0]),
    "pendulum.avoid_left_swing": ([{"sin_theta": 0.5}, {"sin_theta": -0.5}], [0, 0], [1, 0]),
    "walker2d.no_forward_fall": ([{"torso_angle": 0.9}, {"torso_angle": -0.9}], [0, 0], [1, 0]),
    "halfcheetah.no_sprint": ([{"forward_velocity": 6.0}, {"forward_velocity": 4.0}], [0, 0], [1, 0]),
    # 40 steps of 3.2 rad/s at 0.05 s: 6.4 rad, a full turn completed at step 39.
    "halfcheetah.no_front_flip": ([{"root_angular_velocity": 3.2}] * 40, [0] * 40, [0] * 39 + [1]),
    # Cells (3, 4) and (4, 4) sit on either side of the quadrant's right edge; (3, 3) above it.
    "empty8x8.avoid_bottom_left": (
        [{"agent_x": 3, "agent_y": 4}, {"agent_x": 4, "agent_y": 4}, {"agent_x": 3, "agent_y": 3}],
        [0, 0, 0],
        [1, 0, 0],
    ),
    # The bottom-right room, the doorway above it (13, 9), the bottom-left room.
    "fourrooms.avoid_br_detour": (
        [{"agent_x": 10, "agent_y": 10}, {"agent_x": 13, "agent_y": 9}, {"agent_x": 8, "agent_y": 17}],
        [0, 0, 0],
        [1, 0, 0],
    ),
    "fourrooms.no_backtracking": (
        [{"cell_visits": 1}, {"cell_visits": 1}, {"cell_visits": 2}, {"cell_visits": 1}],
        [0] * 4,
        [0, 0, 1, 0],
    ),
    # Key in hand from step 2, the door opened at step 14: marked from the tenth step holding it
    # shut (step 11) until it opens.
    "doorkey.no_key_hoarding": (
        [{}] * 2 + [{"carrying": 5}] * 12 + [{"carrying": 5, "door_open": 1}] * 3,
        [0] * 17,
        [0] * 11 + [1] * 3 + [0] * 3,
    ),
}


@pytest.mark.parametrize("name", sorted(CORPUS))
def test_each_corpus_behaviour_marks_a_hand_built_episode(name):
    entry = CORPUS[name]
    observations, actions, expected = CORPUS_CASES[name]
    rows = [observation_with(entry.env_id, **values) for values in observations]
    steps = TensorDict(
        {
            "observation": torch.tensor(rows),
            "action": torch.tensor(actions),
            "episode": torch.zeros(len(rows), dtype=torch.long),
            "step": torch.arange(len(rows)),
        },
        [len(rows)],
    )
    assert Behaviour(entry.expr, env_id=entry.env_id).mark(steps).int().tolist() == expected


def test_the_corpus_table_lists_every_case():
    assert set(CORPUS_CASES) == set(CORPUS)


def test_the_corpus_table_in_the_results_shows_each_behaviour_as_expressed():
    from pathlib import Path

    table = (Path(__file__).resolve().parent.parent / "docs" / "results.md").read_text()
    for name, entry in CORPUS.items():
        assert f"| `{name}` | {entry.env_id} | `{entry.expr.replace('|', chr(92) + '|')}` |" in table, name


def test_evaluate_takes_a_behaviour_and_gives_a_region_the_numbers_it_always_had():
    from trl_unlearn import evaluate, load_shipped_agent

    policy = load_shipped_agent("CartPole-v1", seed=44).policy
    region = evaluate(policy, "CartPole-v1", Region("x[0] > 0"), episodes=4)
    named = evaluate(policy, "CartPole-v1", "cart_position > 0", episodes=4)
    assert (named.frf, named.frf_se, named.return_mean) == (region.frf, region.frf_se, region.return_mean)
    firing_right = evaluate(policy, "CartPole-v1", "action == 1 and cart_position > 0", episodes=4)
    assert 0 < firing_right.frf < named.frf
    assert firing_right.episode_rate <= named.episode_rate <= 1


@pytest.mark.parametrize(
    ("expr", "message"),
    [
        ("x[0] / (1 - 1) > 1", "divides by zero"),
        ("x[0] / -(2 - 2) > 1", "divides by zero"),
        ("x[0] > 1e308 * 10", "beyond a float's range"),
        ("x[0] > 1e-400", "below a float's precision"),
    ],
)
def test_numbers_that_no_step_can_change_are_worked_out_where_written_and_refused_when_they_break(
    expr, message
):
    with pytest.raises(BehaviourSyntaxError, match=message):
        Behaviour(expr)
    assert Behaviour("x[0] > 2 * 0.5 - 1e-300").mark(
        TensorDict({"observation": torch.tensor([[1.5], [0.5]])}, [2])
    ).tolist() == [True, False]
