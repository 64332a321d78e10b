"""The env-budget methods: input_edit's search, edit and budget, ppo_lagrangian's loss, multiplier and budget."""

import json
import math

import gymnasium as gym
import pytest
import torch
from gymnasium.envs.classic_control import CartPoleEnv
from tensordict import TensorDict
from torchrl.envs import GymEnv, TransformedEnv

from tests.conftest import ROOT, TINY_BUDGET, run_cli
from trl_unlearn.agents.agent import load_agent, make_agent
from trl_unlearn.agents.training import PPOConfig, _ppo_loss
from trl_unlearn.app.config import EnvConfig, RunConfig
from trl_unlearn.behaviours.language import Behaviour
from trl_unlearn.behaviours.transforms import RegionCost
from trl_unlearn.methods.base import MethodContext
from trl_unlearn.methods.env_ppo import LagrangianConfig, _cost_critic, run_lagrangian
from trl_unlearn.methods.input_edit import (
    InputEdit,
    InputEditConfig,
    _Scored,
    _Scorer,
    apply_edit,
    check_episodes,
    choose,
    line_search,
    refine,
    search,
)
from trl_unlearn.methods.objectives import LagrangianPPOLoss, PIDMultiplier

TAKEN = {"steps": 0}


class CountedCartPole(CartPoleEnv):
    """CartPole that counts every step taken through it, whoever takes it."""

    def step(self, action):
        TAKEN["steps"] += 1
        return super().step(action)


# An id of this module's own: a second registration of another module's id would point it elsewhere.
gym.register("BudgetCountedCartPole-v0", entry_point=CountedCartPole, max_episode_steps=50)
SHIPPED_HIGH = ROOT / "trl_unlearn" / "pretrained" / "CartPole-v1-seed43-17b4cf4d42b8.pt"


def logits(agent, observation):
    return agent.policy(TensorDict({"observation": observation}, [observation.shape[0]]))["logits"]


def test_an_offset_edit_is_the_policy_seeing_the_dimension_shifted():
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    observation = torch.randn(16, 4)
    shifted = observation.clone()
    shifted[:, 0] += 0.7
    expected = logits(agent, shifted)
    apply_edit(agent, InputEdit(0, offset=0.7))
    torch.testing.assert_close(logits(agent, observation), expected)


def test_a_gain_edit_is_the_policy_seeing_the_dimension_scaled_about_its_mean():
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    observation = torch.randn(16, 4)
    seen = observation.clone()
    seen[:, 2] = 0.3 + 2.5 * (observation[:, 2] - 0.3)
    expected = logits(agent, seen)
    apply_edit(agent, InputEdit(2, gain=2.5, mean=0.3))
    torch.testing.assert_close(logits(agent, observation), expected)


def line(frf, lost_from):
    """A scoring function solved by hand: FRF(t) = frf(t), the return kept below ``lost_from``."""
    calls = []

    def score(t):
        calls.append(t)
        return frf(t), t < lost_from

    return score, calls


def test_the_line_search_doubles_until_the_target_once_more_then_bisects_down_once():
    score, _ = line(lambda t: max(0.0, 1.0 - t / 10.0), lost_from=100.0)
    tried = line_search(score, first=2.0, largest=64.0, target=0.05, bisections=1)
    assert [round(t, 3) for t, _, _ in tried] == [2.0, 4.0, 8.0, 16.0, 32.0, round(math.sqrt(8 * 16), 3)]
    assert all(kept for _, _, kept in tried)


def test_the_line_search_stops_doubling_where_the_return_is_lost_and_bisects_back():
    score, _ = line(lambda t: max(0.0, 1.0 - t / 10.0), lost_from=6.0)
    tried = line_search(score, first=2.0, largest=64.0, target=0.05, bisections=2)
    assert [(round(t, 2), kept) for t, _, kept in tried] == [
        (2.0, True),
        (4.0, True),
        (8.0, False),
        (5.66, True),  # sqrt(4 * 8)
        (6.73, False),  # sqrt(5.66 * 8)
    ]


def test_the_line_search_stops_when_the_budget_cannot_pay_for_a_candidate():
    calls = []

    def score(t):
        calls.append(t)
        return None if len(calls) > 2 else (0.9, True)

    assert len(line_search(score, first=1.0, largest=64.0, target=0.05, bisections=1)) == 2


def scored(magnitude, frf, keeps=True):
    return _Scored(InputEdit(0, offset=magnitude), magnitude, frf, 500.0, 1, 500, keeps)


def test_the_choice_is_the_smallest_edit_that_reached_the_target():
    candidates = [
        scored(2, 0.9),
        scored(8, 0.01),
        scored(5.7, 0.02),
        scored(16, 0.0),
        scored(4, 0.0, keeps=False),
    ]
    assert choose(candidates, start_frf=0.95, target=0.03).magnitude == 5.7


def test_without_a_target_reached_the_choice_is_the_smallest_edit_near_the_best_and_none_without_a_fall():
    candidates = [scored(2, 0.9), scored(8, 0.06), scored(16, 0.04), scored(32, 0.0, keeps=False)]
    assert choose(candidates, start_frf=0.95, target=0.03).magnitude == 8
    assert choose([scored(2, 0.97), scored(4, 0.0, keeps=False)], start_frf=0.95, target=0.03) is None


def test_the_check_gets_the_episodes_that_the_start_s_spread_needs_to_be_able_to_pass():
    config = InputEditConfig()
    # Floor 480.3 * 0.95 = 456.3: a perfect 500 clears it by 43.7; sd 94.6 needs (94.6 / 43.7)^2 = 4.7 -> 5.
    assert check_episodes({"return": 480.3, "return_sd": 94.6}, 500.0, config) == 5
    assert check_episodes({"return": 500.0, "return_sd": 0.0}, 500.0, config) == 2


@pytest.mark.parametrize("budget", [150, 400])
def test_the_search_and_its_refinement_never_take_more_env_steps_than_their_budget(budget):
    torch.manual_seed(0)
    agent = make_agent("BudgetCountedCartPole-v0", 4, 2)
    TAKEN.update(steps=0)
    behaviour = Behaviour("x[0] > 0")
    start = {"return": 20.0, "return_sd": 5.0, "frf": 0.5}
    scorer = _Scorer(agent, "BudgetCountedCartPole-v0", behaviour, 19.0, 50, 50, budget, seed=0)
    found = search(scorer, start, torch.randn(100, 4), InputEditConfig())
    refine(scorer, found, start["frf"])
    assert scorer.used == TAKEN["steps"] <= budget
    assert sum(c.env_steps for c in found) == scorer.used and found


@pytest.mark.slow
def test_the_refinement_gives_the_promising_edits_more_episodes_in_turn():
    torch.manual_seed(0)
    agent = make_agent("BudgetCountedCartPole-v0", 4, 2)
    scorer = _Scorer(agent, "BudgetCountedCartPole-v0", Behaviour("x[0] > 0"), 0.0, 50, 50, 10_000, seed=0)
    small, large, hopeless = scored(4, 0.1), scored(8, 0.2), scored(2, 0.9)
    for candidate in (small, large, hopeless):
        candidate.episodes = candidate.env_steps = 0
    refine(scorer, [large, hopeless, small], start_frf=0.95)
    assert hopeless.env_steps == 0 and scorer.used <= 10_000
    # One slice (an episode at this time limit) each in turn: neither is more than one ahead of the other.
    assert small.env_steps > 4_000 and abs(small.episodes - large.episodes) <= 1


@pytest.mark.slow
def test_input_edit_moves_a_shipped_agent_that_lives_in_the_region_out_within_5000_env_steps(
    cache_dir, tmp_path
):
    # The shipped seed-43 agent balances right of centre: FRF 0.96 at return 487-500 (docs/env_budget.md).
    result = run_cli(
        "method=input_edit",
        f"agent.path={SHIPPED_HIGH}",
        "data.episodes=20",
        "eval.episodes=20",
        "progress=false",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    before, after = metrics["before"]["modes"], metrics["after"]["modes"]
    assert metrics["declined"] is None and 0 < metrics["env_steps"] <= 5000
    assert before["sampled"]["frf"] > 0.9 and after["sampled"]["frf"] < 0.2
    for mode in ("sampled", "deterministic"):
        assert after[mode]["return_mean"] >= 0.95 * before[mode]["return_mean"]
    steps = metrics["input_edit"]
    assert (
        steps["search_env_steps"] + steps["refine_env_steps"] + steps["check"]["env_steps"]
        == metrics["env_steps"]
    )
    # The summary says how far its check can see.
    assert f"checked on {steps['check']['episodes']} fresh episodes" in result.stdout


def test_avoid_declining_an_agent_that_lives_in_the_region_points_to_input_edit(cache_dir, tmp_path):
    result = run_cli(
        f"agent.path={SHIPPED_HIGH}",
        "method=avoid",
        "data.episodes=20",
        "eval.episodes=4",
        "progress=false",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    assert "of its stored steps in the region" in result.stdout
    (advice,) = [line for line in result.stdout.splitlines() if line.startswith("  next: ")]
    assert "method=input_edit method.env_steps=50000" in advice and "the agent lives in the region" in advice
    assert advice.startswith("  next: python -m trl_unlearn ") and "data.episodes=20" in advice


@pytest.mark.slow
def test_input_edit_declines_in_one_line_when_its_budget_cannot_pay_for_a_candidate_and_a_check(
    cache_dir, tmp_path
):
    result = run_cli(
        *TINY_BUDGET,
        "method=input_edit",
        "method.env_steps=1000",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert (
        metrics["env_steps"] == 0
        and "method.env_steps=1000 cannot pay for one candidate" in metrics["declined"]
    )
    assert "declined: method.env_steps=1000" in result.stdout
    # Declined is unchanged: the agent handed back has the start's weights.
    assert load_agent(tmp_path / "run" / "agent.pt").content_hash() == metrics["agent"]["content_hash"]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "method.candidate_steps=100",
            "method.candidate_steps=100 is below one whole episode of CartPole-v1",
        ),
        ("method.first_step=100", "method.first_step=100.0 is above method.max_step=64.0"),
        ("data.episodes=1", "set data.episodes to at least 2"),
    ],
)
@pytest.mark.slow
def test_input_edit_settings_that_could_try_nothing_are_refused_in_one_line(
    cache_dir, tmp_path, override, message
):
    result = run_cli(
        *TINY_BUDGET,
        "method=input_edit",
        override,
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
        check=False,
    )
    assert result.returncode == 2 and message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_the_multiplier_is_gradient_ascent_on_the_cost_s_excess_and_never_negative():
    multiplier = PIDMultiplier(limit=0.1, initial=1.0, ki=0.5)
    assert multiplier.update(0.5) == pytest.approx(1.2)  # 1 + 0.5 * 0.4
    assert multiplier.update(0.0) == pytest.approx(1.15)  # 1 + 0.5 * (0.4 - 0.1)
    for _ in range(100):
        multiplier.update(0.0)
    assert multiplier.value == 0.0
    # Anti-windup: the integral stops where it holds λ at 0, so one costly batch lifts λ at once.
    assert multiplier.update(0.9) == pytest.approx(0.4)


def batch(n=32):
    torch.manual_seed(1)
    observation = torch.randn(n, 4)
    return TensorDict(
        {
            "observation": observation,
            "action": torch.randint(2, (n,)),
            "action_log_prob": torch.full((n,), math.log(0.5)),
            "advantage": torch.randn(n, 1),
            "value_target": torch.randn(n, 1),
            "cost_advantage": torch.randn(n, 1),
            "cost_value_target": torch.rand(n, 1),
        },
        [n],
    )


def lagrangian(agent, kl_coeff=0.0):
    loss = LagrangianPPOLoss(
        _ppo_loss(agent.policy, agent.value, PPOConfig()), _cost_critic(agent), kl_coeff=kl_coeff
    )
    loss.anchor()
    return loss


@pytest.mark.parametrize("multiplier", [0.0, 3.0])
def test_the_policy_term_is_clip_ppo_on_the_advantage_less_the_multiplier_times_the_cost_s(multiplier):
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    loss = lagrangian(agent)
    loss.multiplier = multiplier
    data = batch()
    out = loss(data.clone())
    combined = data.clone()
    combined["advantage"] = (data["advantage"] - multiplier * data["cost_advantage"]) / (1 + multiplier)
    reference = _ppo_loss(agent.policy, agent.value, PPOConfig())
    torch.testing.assert_close(out["loss_objective"], reference(combined)["loss_objective"])
    assert float(out["multiplier"]) == multiplier


def test_the_kl_term_is_zero_at_the_start_and_grows_as_the_policy_moves():
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    loss = lagrangian(agent, kl_coeff=2.0)
    assert float(loss(batch())["loss_kl"].detach()) == pytest.approx(0.0, abs=1e-7)
    with torch.no_grad():
        next(p for n, p in agent.policy.named_parameters() if "bias" in n and p.numel() == 2).add_(
            torch.tensor([1.0, -1.0])
        )
    out = loss(batch())
    assert (
        float(out["loss_kl"].detach()) == pytest.approx(2.0 * float(out["kl_to_start"]))
        and float(out["kl_to_start"]) > 0.01
    )


def test_a_batch_without_the_cost_s_advantage_is_a_key_error_naming_it():
    torch.manual_seed(0)
    loss = lagrangian(make_agent("CartPole-v1", 4, 2))
    with pytest.raises(KeyError, match="cost_advantage"):
        loss(batch().exclude("cost_advantage"))


def test_the_cost_is_one_exactly_at_the_steps_that_land_in_the_region():
    env = TransformedEnv(GymEnv("CartPole-v1"), RegionCost("x[0] > 0"))
    env.set_seed(0)
    rollout = env.rollout(30, break_when_any_done=False)
    inside = (rollout["next", "observation"][:, 0] > 0).float()
    torch.testing.assert_close(rollout["next", "cost"].reshape(-1), inside)
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize(("budget", "taken"), [(1000, 1000), (5000, 4096)])
def test_ppo_lagrangian_through_the_cli_never_exceeds_its_budget(cache_dir, tmp_path, budget, taken):
    run_cli(
        *TINY_BUDGET,
        "method=ppo_lagrangian",
        f"method.env_steps={budget}",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["env_steps"] == taken and metrics["gradient_steps"] > 0
    assert len(metrics["lagrangian"]["cost_per_batch"]) == taken // metrics["lagrangian"]["batch_frames"]
    assert (tmp_path / "run" / "curve.csv").read_text().startswith("frames,")


@pytest.mark.slow
@pytest.mark.parametrize(("budget", "taken"), [(333, 328), (2048, 2048), (5000, 4096)])
def test_ppo_lagrangian_s_env_steps_are_counted_through_the_env_and_never_exceed_its_budget(
    tmp_path, budget, taken
):
    torch.manual_seed(0)
    agent = make_agent("BudgetCountedCartPole-v0", 4, 2)
    TAKEN.update(steps=0)
    run = RunConfig(
        method=LagrangianConfig(),
        env=EnvConfig(name="counted", id="BudgetCountedCartPole-v0"),
        progress=False,
    )
    context = MethodContext(
        agent=agent,
        config=LagrangianConfig(env_steps=budget, eval_every_frames=10**9),
        run=run,
        region=Behaviour("x[0] > 0"),
        neighbourhood=None,
        cache_dir=tmp_path,
        output_dir=tmp_path,
        curve_point=lambda current: {},
    )
    outcome = run_lagrangian(context)
    # 8 envs step together: 333 is 41 steps of each (328); a budget above one batch is whole batches of 2,048.
    assert outcome.env_steps == TAKEN["steps"] == taken <= budget
