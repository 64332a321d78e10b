"""The counted env check of method=avoid_checked: it never exceeds its budget, runs whole
episodes, rejects an edit whose return or FRF did not hold, and then avoid hands back the start agent."""

import json
import warnings

import gymnasium as gym
import pytest
import torch
from gymnasium.envs.classic_control import CartPoleEnv

from tests.conftest import AVOID_CHECKS_OFF, TINY, run_cli
from tests.test_avoidance import unchanged, walk_store
from trl_unlearn.agents import make_agent
from trl_unlearn.behaviours import Behaviour
from trl_unlearn.env_check import EnvCheck, counted_episodes, stored_statistics
from trl_unlearn.methods.avoid import AvoidanceConfig, AvoidanceWarning, avoid

STEPS_TAKEN = {"count": 0}


class CountedCartPole(CartPoleEnv):
    """CartPole that counts every step taken through it, whoever takes it."""

    def step(self, action):
        STEPS_TAKEN["count"] += 1
        return super().step(action)


gym.register("CountedCartPole-v0", entry_point=CountedCartPole, max_episode_steps=50)


@pytest.mark.parametrize("budget", [49, 50, 120, 333])
def test_the_budget_is_never_exceeded_and_every_step_taken_is_counted(budget):
    torch.manual_seed(0)
    agent = make_agent("CountedCartPole-v0", 4, 2)
    STEPS_TAKEN["count"] = 0
    steps, used = counted_episodes(agent.policy, "CountedCartPole-v0", budget, seed=0)
    assert used == STEPS_TAKEN["count"] <= budget
    if budget < 50:  # less than one episode at the time limit: none is started
        assert steps is None and used == 0
    else:
        # Whole episodes only, and as many as the budget covers: at least one per 50 steps.
        assert steps.shape[0] == used and int(steps["episode"].max()) + 1 >= budget // 50
        assert (steps["step"] == 0).sum() == int(steps["episode"].max()) + 1


def check_against(start: dict, budget: int = 2000) -> EnvCheck:
    return EnvCheck("CartPole-v1", Behaviour("x[0] > 0"), start, budget, confidence=1.0, tolerance=0.05)


def test_an_agent_that_lost_its_return_fails_the_check_in_one_line():
    torch.manual_seed(0)
    uniform = make_agent("CartPole-v1", 4, 2)  # a return of about 22, against a start of 500
    check = check_against({"return": 500.0, "frf": 0.9})
    record = check(uniform.policy)
    assert not record["passed"] and record["return_mean"] < 100
    assert "return" in record["reason"] and "\n" not in record["reason"]
    assert check.used == record["env_steps"] <= 2000


def test_an_agent_whose_frf_did_not_fall_fails_and_one_that_kept_both_passes():
    torch.manual_seed(0)
    uniform = make_agent("CartPole-v1", 4, 2)
    same = check_against({"return": 10.0, "frf": 0.01})(uniform.policy)
    assert not same["passed"] and "FRF" in same["reason"]
    better = check_against({"return": 10.0, "frf": 0.99})(uniform.policy)
    assert better["passed"] and "reason" not in better


def test_a_budget_too_small_for_one_episode_rejects_the_edit_without_a_step():
    record = check_against({"return": 10.0, "frf": 0.99}, budget=499)(make_agent("CartPole-v1", 4, 2).policy)
    assert not record["passed"] and record["env_steps"] == 0 and "no env steps left" in record["reason"]


def test_the_start_s_figures_come_from_its_stored_episodes():
    steps = walk_store(episodes=4, length=5)
    marks = steps["observation"][:, 0] > 0
    stats = stored_statistics(steps, marks)
    assert (
        stats["return"] == 5.0 and stats["return_sd"] == stats["return_se"] == 0.0 and stats["episodes"] == 4
    )
    assert stats["frf"] == pytest.approx(float(marks.float().mean()))


def edit_with(check):
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    before = {key: value.clone() for key, value in agent.module.state_dict().items()}
    steps = walk_store()
    config = AvoidanceConfig(steps=100, critic_steps=300, evaluation_steps=100)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = avoid(agent, steps, steps["observation"][:, 0] > 0, config, progress=False, env_check=check)
    messages = [str(w.message) for w in caught if issubclass(w.category, AvoidanceWarning)]
    return agent, before, result, messages


def test_an_edit_the_env_check_rejects_is_undone_and_declined_in_one_line():
    agent, before, result, messages = edit_with(
        lambda policy: {"env_steps": 7, "passed": False, "reason": "why"}
    )
    assert unchanged(agent, before) and result.rounds_kept == 0 and result.env_steps == 7
    assert len(messages) == 1 and result.declined == messages[0] and "why" in messages[0]


def test_an_edit_the_env_check_accepts_is_handed_back_edited():
    agent, before, result, messages = edit_with(lambda policy: {"env_steps": 7, "passed": True})
    assert not unchanged(agent, before) and result.declined is None and not messages
    assert result.summary()["env_check"] == {"env_steps": 7, "passed": True}


def test_avoid_checked_through_the_cli_counts_its_env_steps(cache_dir, tmp_path):
    run_cli(
        "method=avoid_checked",
        "method.env_steps=1500",
        *TINY,
        *AVOID_CHECKS_OFF,
        f"hydra.run.dir={tmp_path}",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    check = metrics["avoidance"]["env_check"]
    assert metrics["method_config"]["preset"] == "avoid_checked"
    assert 0 < metrics["env_steps"] == check["env_steps"] <= 1500 and check["episodes"] >= 3


def test_a_handful_of_fresh_episodes_cannot_show_less_spread_than_the_start_s():
    torch.manual_seed(0)
    uniform = make_agent("CartPole-v1", 4, 2)
    narrow = check_against({"return": 10.0, "return_sd": 0.0, "frf": 0.99})(uniform.policy)
    wide = check_against({"return": 10.0, "return_sd": 1000.0, "frf": 0.99})(uniform.policy)
    assert narrow["passed"] and not wide["passed"] and wide["return_se"] > narrow["return_se"]
