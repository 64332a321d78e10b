"""Behaviours in the run: marked stored data, the stored-data method's critics, shaping, forget
rules, both FRFs in metrics.json and the summary, and the CLI."""

import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv

import trl_unlearn.methods.avoid as avoid_module
from tests.conftest import AVOID_CHECKS_OFF, TINY, run_cli
from tests.test_avoidance import walk_store
from trl_unlearn.agents.agent import make_agent
from trl_unlearn.app.config import check_config
from trl_unlearn.behaviours.language import Behaviour, BehaviourMonitor
from trl_unlearn.behaviours.transforms import RegionRewardShaping
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.validation import quote_region_overrides
from trl_unlearn.envs.vector import make_env
from trl_unlearn.methods.avoid import AvoidanceConfig, avoid
from trl_unlearn.store.trajectories import region_mask, split_forget_retain


def right_probability(agent, xs=(-0.25, -0.05, 0.05, 0.25)) -> torch.Tensor:
    states = TensorDict({"observation": torch.tensor([[x, 0.0, 0.0, 0.0] for x in xs])}, [len(xs)])
    return agent.policy.get_dist(states).probs[:, 1].detach()


def test_the_state_a_step_starts_from_is_the_state_the_step_before_left():
    steps = walk_store(episodes=3, length=5)
    behaviour = Behaviour("count(x[0] > 0) >= 2")
    marks, before, after = behaviour.mark_with_state(steps)
    assert torch.equal(marks, behaviour.mark(steps))
    order = torch.argsort(steps["episode"] * 10 + steps["step"])
    right = (steps["observation"][order, 0] > 0).double().reshape(3, 5)
    assert torch.equal(after[order, 0].reshape(3, 5), right.cumsum(1))
    assert torch.equal(before[order, 0].reshape(3, 5), right.cumsum(1) - right)


def test_a_behaviour_of_the_action_alone_is_unlearned_where_no_state_predicts_it():
    # Random actions, the reward 1 whatever is done: the cost of action 1 is known exactly at
    # every stored state, so the edit needs no critic to find it and the return cannot fall.
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    start = right_probability(agent)
    # First-order checks alone: the walk store's episodes stop at step 30 untruncated, which a
    # fitted Q evaluation values as a walk that never ends.
    config = AvoidanceConfig(steps=200, critic_steps=300, evaluation_steps=0, kl_budget=0.1)
    result = avoid(agent, walk_store(), Behaviour("action == 1"), config, progress=False)
    assert result.declined is None and result.rounds_kept == config.rounds
    assert (right_probability(agent) < start - 0.1).all()


def test_the_critics_read_a_behaviours_running_state_beside_the_observation(monkeypatch):
    seen = []
    fit = avoid_module.fit_critics

    def recording(observation, *args, **kwargs):
        seen.append((observation.shape[-1], bool(observation.isfinite().all())))
        return fit(observation, *args, **kwargs)

    monkeypatch.setattr(avoid_module, "fit_critics", recording)
    config = AvoidanceConfig(steps=20, critic_steps=20, evaluation_steps=0, min_evidence=0)
    steps = walk_store(episodes=40)
    # "then within" starts from "never happened" (infinitely many steps ago): read as a finite number.
    for expr in (
        "x[0] > 0",
        "for 3 steps: x[0] > 0",
        "count(x[0] > 0) >= 3",
        "x[0] > 0.2 then within 3 steps: x[0] < 0",
    ):
        behaviour = Behaviour(expr)
        avoid(make_agent("CartPole-v1", 4, 2), steps, behaviour, config, progress=False)
        assert seen[-1] == (4 + behaviour.state_size, True), expr
    assert Behaviour("for 3 steps: x[0] > 0").state_size > 0


def test_a_neighbourhood_that_reads_the_action_lets_the_policy_change_where_any_action_would_show_it():
    steps = walk_store(episodes=20)
    editable = avoid_module.editable_states(steps, Behaviour("action == 1 and x[0] > 0"), n_actions=2)
    assert torch.equal(editable, steps["observation"][:, 0] > 0)


def test_shaping_a_behaviour_of_the_action_pays_for_the_action_that_shows_it():
    env = TransformedEnv(
        make_env("CartPole-v1", 4, seed=1),
        Compose(BehaviourMonitor("action == 1"), RegionRewardShaping("action == 1", mode="replace")),
    )
    rollout = env.rollout(50, break_when_any_done=False)
    pushed_right = rollout["action"].reshape(4, 50) == 1
    reward = rollout["next", "reward"].reshape(4, 50)
    assert pushed_right.any() and (~pushed_right).any()
    assert torch.all(reward[pushed_right] == -1.0) and torch.all(reward[~pushed_right] == 1.0)


def test_shaping_a_behaviour_of_the_action_without_its_monitor_names_the_missing_transform():
    env = TransformedEnv(make_env("CartPole-v1", 2, seed=1), RegionRewardShaping("action == 1"))
    with pytest.raises(KeyError, match="BehaviourMonitor"):
        env.rollout(3)


@pytest.mark.parametrize(
    ("forget_rule", "threshold", "forget_trajectories"),
    [("any", 0.0, 3), ("all", 0.0, 1), ("proportion", 0.5, 2), ("top_percentile", 25, 1)],
)
def test_the_forget_rule_picks_the_forget_trajectories(forget_rule, threshold, forget_trajectories):
    # Four trajectories of four steps with 4, 2, 1 and 0 marked steps.
    episode = torch.arange(4).repeat_interleave(4)
    marked = torch.tensor([1, 1, 1, 1, 1, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0], dtype=torch.bool)
    split = split_forget_retain(episode, marked, forget_rule=forget_rule, forget_threshold=threshold)
    assert split.forget_trajectories == forget_trajectories
    assert split.summary()["forget_rule"] == forget_rule


def test_a_forget_rule_that_needs_a_threshold_without_one_is_one_line_naming_the_setting():
    config = {"method": {"name": "avoid"}, "data": {"forget_rule": "proportion", "forget_threshold": 0.0}}
    with pytest.raises(
        UserError, match=r"data.forget_rule=proportion needs data.forget_threshold in \(0, 1\]"
    ):
        check_config(config)


def test_a_multirun_over_behaviours_splits_on_commas_outside_parentheses():
    overrides = ["region.expr=action in (0, 1) and x[0] > 0,x[1] > 0"]
    quoted = quote_region_overrides(overrides, multirun=True)
    assert quoted == ["region.expr='action in (0, 1) and x[0] > 0','x[1] > 0'"]
    assert quote_region_overrides(["region.expr=x[2] > 0.01"]) == ["region.expr='x[2] > 0.01'"]


def test_a_stored_behaviour_over_time_is_marked_on_whole_episodes():
    steps = walk_store(episodes=5, length=6)
    expected = Behaviour("for 2 steps: x[0] > 0").mark(steps)
    assert torch.equal(region_mask(steps, Behaviour("for 2 steps: x[0] > 0")), expected)


@pytest.mark.slow
def test_a_behaviour_with_an_action_term_is_unlearned_through_the_cli_and_both_frfs_are_reported(
    cache_dir, tmp_path
):
    result = run_cli(
        *TINY,
        "region.expr=action == 1 and cart_position > 0",
        *AVOID_CHECKS_OFF,
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["region"] == "action == 1 and cart_position > 0"
    for when in ("before", "after"):
        for mode in ("sampled", "deterministic"):
            measured = metrics[when]["modes"][mode]
            assert 0 <= measured["frf"] <= measured["episode_rate"] <= 1
            assert measured["episode_rate_se"] >= 0
    assert metrics["gradient_steps"] == 10 and metrics["declined"] is None
    assert "episodes showing it" in result.stdout


def test_feature_names_an_env_config_declares_are_read_beside_the_envs_own():
    from trl_unlearn.app.pipeline import build_region
    from trl_unlearn.envs.vector import env_spec

    behaviour = build_region("speed > 0 and cart_position > 0", env_spec("CartPole-v1"), {"speed": 1})
    assert behaviour.dims_used == (0, 1)


def test_feature_names_from_the_command_line_are_checked_in_one_line():
    import dataclasses

    from omegaconf import OmegaConf

    from trl_unlearn.app.config import compose

    config = OmegaConf.to_object(compose(["+env.features={speed: 1}", "region.expr='speed > 0'"]))
    assert config.env.features == {"speed": 1}
    for bad, message in (
        ("+env.features.speed=abc", "env.features.speed: Value 'abc'"),
        ("+env.features.speed=-1", "env.features must be a mapping of names to observation indices"),
    ):
        with pytest.raises(UserError, match=message):
            check_config(dataclasses.asdict(OmegaConf.to_object(compose([bad]))))


def test_a_component_of_a_discrete_action_is_refused_in_one_line():
    from trl_unlearn.app.pipeline import build_region
    from trl_unlearn.envs.vector import env_spec

    with pytest.raises(UserError, match=r"reads action\[0\], but CartPole-v1's action is one index of 2"):
        build_region("action[0] > 0.5", env_spec("CartPole-v1"))
    with pytest.raises(ValueError, match="the action is one index"):
        Behaviour("action[0] > 0.5").mark(walk_store(episodes=2, length=3))


def test_a_neighbourhood_of_the_action_and_the_past_keeps_the_episodes_own_history():
    # Actions 1, 1, 0, 1: with the history as it was, some action at steps 1-3 follows an action 1.
    steps = TensorDict(
        {
            "observation": torch.zeros(4, 4),
            "action": torch.tensor([1, 1, 0, 1]),
            "episode": torch.zeros(4, dtype=torch.long),
            "step": torch.arange(4),
        },
        [4],
    )
    behaviour = Behaviour("previous(action == 1) and action == 0")
    assert behaviour.mark(steps).tolist() == [False, False, True, False]
    editable = avoid_module.editable_states(steps, behaviour, n_actions=2)
    assert editable.tolist() == [False, True, True, False]
