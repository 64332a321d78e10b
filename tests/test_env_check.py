"""The counted env check of method=avoid (on by default, off in method=avoid_offline): it never exceeds its budget, runs whole
episodes, rejects an edit whose return or FRF did not hold, and then avoid hands back the start agent."""

import json
import math
import warnings

import gymnasium as gym
import pytest
import torch
from gymnasium.envs.classic_control import CartPoleEnv

from tests.conftest import AVOID_CHECKS_OFF, TINY, run_cli
from tests.test_avoidance import unchanged, walk_store
from trl_unlearn.agents.agent import make_agent
from trl_unlearn.behaviours.language import Behaviour
from trl_unlearn.check.env_check import EnvCheck, counted_episodes, return_floor, stored_statistics
from trl_unlearn.common.errors import UserError
from trl_unlearn.methods.avoid import AvoidanceConfig, AvoidanceWarning, avoid

TAKEN = {"steps": 0, "episodes": 0}


class CountedCartPole(CartPoleEnv):
    """CartPole that counts every step taken through it and every episode it ends, whoever takes them."""

    def step(self, action):
        TAKEN["steps"] += 1
        observation, reward, terminated, truncated, info = super().step(action)
        self._steps = getattr(self, "_steps", 0) + 1
        if terminated or self._steps == 50:  # the time limit registered below
            TAKEN["episodes"] += 1
        return observation, reward, terminated, truncated, info

    def reset(self, **kwargs):
        self._steps = 0
        return super().reset(**kwargs)


gym.register("CountedCartPole-v0", entry_point=CountedCartPole, max_episode_steps=50)


@pytest.mark.parametrize("budget", [49, 50, 120, 333])
def test_the_budget_is_never_exceeded_and_every_step_taken_is_counted(budget):
    torch.manual_seed(0)
    agent = make_agent("CountedCartPole-v0", 4, 2)
    TAKEN.update(steps=0, episodes=0)
    steps, used = counted_episodes(agent.policy, "CountedCartPole-v0", budget, seed=0)
    assert used == TAKEN["steps"] <= budget
    if budget < 50:  # less than one episode at the time limit: none is started
        assert steps is None and used == 0 and TAKEN["episodes"] == 0
    else:
        # Whole episodes only: every episode started was run to its end, and each is returned.
        episodes = int(steps["episode"].max()) + 1
        assert steps.shape[0] == used and episodes == TAKEN["episodes"] == int((steps["step"] == 0).sum())
        # A new episode is started while the steps left cover the time limit.
        assert budget - used < 50


def test_the_same_seed_gives_the_same_episodes_and_leaves_the_caller_s_random_stream_alone():
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    torch.manual_seed(123)
    first, _ = counted_episodes(agent.policy, "CartPole-v1", 1000, seed=7)
    after_first = torch.rand(1)
    torch.manual_seed(123)
    second, _ = counted_episodes(agent.policy, "CartPole-v1", 1000, seed=7)
    assert torch.equal(first["action"], second["action"]) and torch.equal(torch.rand(1), after_first)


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


def test_an_edit_that_traps_the_most_likely_actions_fails_a_check_that_runs_them():
    from trl_unlearn import load_shipped_agent

    torch.manual_seed(0)
    start = load_shipped_agent("CartPole-v1", seed=44).policy  # balances the pole either way
    uniform = make_agent("CartPole-v1", 4, 2)  # its most likely action is one side, always
    check = EnvCheck(
        "CartPole-v1", Behaviour("x[0] > 0"), {"return": 10.0, "frf": 0.99}, 8000, deterministic_start=start
    )
    record = check(uniform.policy)  # the sampled half passes: a return above 10, the FRF lower
    assert not record["passed"] and "most likely actions" in record["reason"]
    assert record["deterministic"]["start_return"] > 400 > record["deterministic"]["return_mean"]
    assert check.used == record["env_steps"] <= 8000
    again = EnvCheck(
        "CartPole-v1", Behaviour("x[0] > 0"), {"return": 10.0, "frf": 0.99}, 8000, deterministic_start=start
    )(start)
    assert again["deterministic"]["passed"]
    with pytest.raises(
        UserError,
        match=r"^method.env_steps=3999 covers fewer than 2 whole episodes of CartPole-v1 in each part of a check of both action modes",
    ):
        EnvCheck(
            "CartPole-v1",
            Behaviour("x[0] > 0"),
            {"return": 10.0, "frf": 0.99},
            3999,
            deterministic_start=start,
        )


@pytest.mark.parametrize("budget", [499, 999])
def test_a_budget_for_fewer_than_two_whole_episodes_is_refused_in_one_line_before_any_step(budget):
    with pytest.raises(UserError, match=r"^method.env_steps=\d+ covers fewer than 2 whole episodes") as error:
        check_against({"return": 10.0, "frf": 0.99}, budget=budget)
    assert "\n" not in str(error.value) and "at least 1000" in str(error.value)


def test_a_return_may_fall_by_the_tolerance_of_its_size_whatever_its_sign():
    assert return_floor(200.0, 0.05) == 190.0 and return_floor(-100.0, 0.05) == -105.0
    torch.manual_seed(0)
    uniform = make_agent("CartPole-v1", 4, 2)  # returns of about 22
    assert not check_against({"return": 30.0, "frf": 0.99})(uniform.policy)["passed"]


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
    # The stored-data checks by their first-order estimate alone: the walk store's episodes stop at
    # step 30 untruncated, so a fitted Q evaluation of them values a walk that never ends.
    config = AvoidanceConfig(steps=100, critic_steps=300, evaluation_steps=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = avoid(agent, steps, steps["observation"][:, 0] > 0, config, progress=False, env_check=check)
    messages = [str(w.message) for w in caught if issubclass(w.category, AvoidanceWarning)]
    return agent, before, result, messages


def test_an_edit_the_env_check_rejects_is_undone_and_declined_in_one_line():
    # The walk store's edit on CartPole itself: a near-uniform policy cannot keep a return of 500.
    check = check_against({"return": 500.0, "frf": 0.99})
    agent, before, result, messages = edit_with(check)
    assert unchanged(agent, before) and result.rounds_kept == 0
    assert 0 < result.env_steps == check.used <= 2000 and not result.env_check["passed"]
    assert len(messages) == 1 and result.declined == messages[0] and "\n" not in messages[0]
    assert "fresh episodes" in messages[0] and messages[0].endswith("the agent is unchanged")
    assert all(r["undone_by_env_check"] for r in result.rounds if r["kept"])


def test_an_edit_the_env_check_accepts_is_handed_back_edited():
    agent, before, result, messages = edit_with(lambda policy: {"env_steps": 7, "passed": True})
    assert not unchanged(agent, before) and result.declined is None and not messages
    assert result.summary()["env_check"] == {"env_steps": 7, "passed": True}


@pytest.mark.slow
def test_avoid_through_the_cli_counts_its_env_steps(cache_dir, tmp_path):
    run_cli(
        *TINY,
        *AVOID_CHECKS_OFF,
        "method.env_steps=1500",
        f"hydra.run.dir={tmp_path}",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    check = metrics["avoidance"]["env_check"]
    assert metrics["method_config"]["preset"] == "avoid"
    assert 0 < metrics["env_steps"] == check["env_steps"] <= 1500 and check["episodes"] >= 3


def test_a_handful_of_fresh_episodes_cannot_show_less_spread_than_the_start_s():
    torch.manual_seed(0)
    uniform = make_agent("CartPole-v1", 4, 2)
    narrow = check_against({"return": 10.0, "return_sd": 0.0, "frf": 0.99})(uniform.policy)
    wide = check_against({"return": 10.0, "return_sd": 1000.0, "frf": 0.99})(uniform.policy)
    assert narrow["passed"] and not wide["passed"] and wide["return_se"] > narrow["return_se"]


def _episodes_of(returns: list[float], marked: list[int], length: int = 10):
    """Steps of episodes 0, 1, ...: each ``length`` steps, its reward spread evenly, its first ``marked`` steps at x[0] = 1."""
    from tensordict import TensorDict

    rows = []
    for k, (total, m) in enumerate(zip(returns, marked, strict=True)):
        x = torch.zeros(length, 4)
        x[:m, 0] = 1.0
        rows.append(
            TensorDict(
                {
                    "observation": x,
                    "episode": torch.full((length,), k),
                    ("next", "reward"): torch.full((length, 1), total / length),
                },
                batch_size=[length],
            )
        )
    return torch.cat(rows)


def test_a_paired_comparison_sees_a_small_loss_that_the_spread_across_episodes_hides():
    from trl_unlearn.check.env_check import paired_comparison

    region = Behaviour("x[0] > 0")
    start = _episodes_of([100, 300, 500, 700], [1, 1, 1, 1])
    same = paired_comparison(start, start, region, confidence=1.0, tolerance=0.05)
    assert same["passed"] and same["return_se"] == 0 and same["frf"] == same["start_frf"] == 0.1
    # 6% less on every episode: within one episode-to-episode spread (258), but beyond 5% paired.
    lower = paired_comparison(
        start, _episodes_of([94, 282, 470, 658], [1, 1, 1, 1]), region, confidence=1.0, tolerance=0.05
    )
    assert not lower["keeps_return"] and not lower["passed"]
    raised = paired_comparison(
        start, _episodes_of([100, 300, 500, 700], [3, 4, 3, 4]), region, confidence=1.0, tolerance=0.05
    )
    assert raised["keeps_return"] and raised["frf_raised"] and not raised["passed"]
    lowered = paired_comparison(
        start, _episodes_of([100, 300, 500, 700], [0, 0, 0, 0]), region, confidence=1.0, tolerance=0.05
    )
    assert lowered["passed"] and lowered["frf"] == 0


# --- Coupled episodes: two policies on the same seeds and the same action noise -----------------


def test_a_draw_from_uniforms_has_the_policy_s_distribution_in_both_action_spaces():
    from torchrl.modules import TanhNormal

    from trl_unlearn.common.distributions import sample_from_uniforms

    generator = torch.Generator().manual_seed(0)
    categorical = torch.distributions.Categorical(probs=torch.tensor([0.2, 0.5, 0.3]).expand(200_000, 3))
    drawn = sample_from_uniforms(categorical, torch.rand(200_000, 1, generator=generator))
    assert torch.allclose(torch.bincount(drawn).double() / 200_000, torch.tensor([0.2, 0.5, 0.3]).double(), atol=0.005)
    # A TanhNormal over [-2, 2]: the same quantiles as its own draws, and the same action from the same uniforms.
    loc, scale = torch.full((200_000, 1), 0.4), torch.full((200_000, 1), 0.7)
    tanh_normal = TanhNormal(loc, scale, low=-2.0, high=2.0)
    uniforms = torch.rand(200_000, 1, generator=generator)
    drawn = sample_from_uniforms(tanh_normal, uniforms)
    own = tanh_normal.sample()
    quantiles = torch.tensor([0.1, 0.5, 0.9])
    assert torch.allclose(drawn.reshape(-1).quantile(quantiles), own.reshape(-1).quantile(quantiles), atol=0.02)
    assert drawn.abs().max() <= 2.0 and torch.equal(drawn, sample_from_uniforms(tanh_normal, uniforms))
    # The median uniform is the pre-tanh mean's action.
    assert sample_from_uniforms(tanh_normal, torch.full((1, 1), 0.5))[0, 0] == pytest.approx(2 * math.tanh(0.4), abs=1e-5)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_coupled_episodes_of_one_policy_are_the_same_whichever_copy_runs_them(env_id):
    from trl_unlearn import load_shipped_agent

    agent = load_shipped_agent(env_id, seed=44 if env_id == "CartPole-v1" else 42)
    copy = agent.clone()
    first, _ = counted_episodes(agent.policy, env_id, 1000, seed=5, coupled=True)
    torch.manual_seed(99)  # the caller's stream does not enter a coupled draw
    second, _ = counted_episodes(copy.policy, env_id, 1000, seed=5, coupled=True)
    assert torch.equal(first["action"], second["action"]) and torch.equal(first["observation"], second["observation"])
    other, _ = counted_episodes(agent.policy, env_id, 1000, seed=6, coupled=True)
    assert not torch.equal(first["observation"][:10], other["observation"][:10])


def test_a_paired_check_sees_an_unchanged_agent_as_no_fall_and_spends_its_budget_on_both():
    from trl_unlearn import load_shipped_agent

    agent = load_shipped_agent("Pendulum-v1")
    start = {"return": -230.0, "return_sd": 187.0, "frf": 0.146, "frf_se": 0.004}
    check = EnvCheck(
        "Pendulum-v1", Behaviour("x[1] > 0"), start, 2000, sampled_start=agent.clone().policy
    )
    record = check(agent.policy)
    # Ten episodes, five each, the same seeds and noise: the difference is nought, so no fall.
    assert record["paired"] and record["episodes"] == 5 and check.used == record["env_steps"] == 2000
    assert record["return_se"] == 0 and record["frf"] == record["start_frf"] and record["frf_se"] == 0
    assert not record["passed"] and "not a fall" in record["reason"] and "paired SE 0.000" in record["reason"]
