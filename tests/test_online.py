"""method=online (what method=ours runs): known answers on a two-armed episode, the budget, declines, the offset."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from trl_unlearn.agents.agent import make_agent
from trl_unlearn.behaviours.language import Behaviour
from trl_unlearn.check.env_check import counted_episodes
from trl_unlearn.common.errors import UserError
from trl_unlearn.methods.online import OnlineConfig, input_offset, online

HORIZON = 20
SAFE_REWARD, COSTLY_REWARD = 0.9, 1.0


class TwoArms(gym.Env):
    """Twenty steps; action 1 pays 1.0 and is the behaviour, action 0 pays 0.9. Counts every step taken."""

    steps_taken = 0
    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.array([0.5], np.float32), {}

    def step(self, action):
        TwoArms.steps_taken += 1
        reward = COSTLY_REWARD if int(action) == 1 else SAFE_REWARD
        return np.array([0.5], np.float32), reward, False, False, {}


ENV_ID = "TwoArmsForOnlineTests-v0"
gym.register(ENV_ID, entry_point=TwoArms, max_episode_steps=HORIZON)
BEHAVIOUR = Behaviour("action == 1")
START_P = 0.9  # the start agent takes the costly arm nine times in ten


def start_agent():
    torch.manual_seed(0)
    agent = make_agent(ENV_ID, 1, 2)
    head = [m for m in agent.policy.modules() if isinstance(m, torch.nn.Linear)][-1]  # the logits layer
    with torch.no_grad():
        head.weight.zero_()
        head.bias.copy_(torch.tensor([0.0, float(np.log(START_P / (1 - START_P)))]))
    return agent


def stored(agent, episodes=200, env_id=ENV_ID):
    steps, _ = counted_episodes(agent.policy, env_id, episodes * HORIZON, seed=1)
    return steps


def costly_probability(agent) -> float:
    dist = agent.policy.get_dist(TensorDict({"observation": torch.tensor([[0.5]])}, [1]))
    return float(dist.probs[0, 1].detach())


def expected_return(p: float) -> float:
    return HORIZON * (SAFE_REWARD + (COSTLY_REWARD - SAFE_REWARD) * p)


CONFIG = OnlineConfig(
    env_steps=12_000,
    round_steps=1_000,
    check_steps=2_000,
    deterministic_steps=200,
    seed=3,
    stored_steps=4_000,
)


def test_the_return_constraint_binds_where_hand_solved():
    # Sampled, the return keeps 95% of the start's while p >= 0.405; the most likely arm must stay the
    # costly one (the safe arm alone pays 18 < 95% of 20), so under both modes the optimum is p just
    # above 0.5: the lowest share of the behaviour whose returns both hold.
    agent = start_agent()
    result = online(agent, stored(agent), BEHAVIOUR, ENV_ID, CONFIG)
    p = costly_probability(agent)
    assert result.declined is None, result.declined
    floor = 0.95 * expected_return(START_P)
    assert expected_return(p) >= floor - 0.02  # the handed-back policy keeps the sampled return
    assert 0.5 < p < 0.75  # the most likely arm unchanged, and well on the way from 0.9 to 0.5
    kept = result.rounds[result.kept_round - 1]
    assert kept["return_bound"] >= floor
    # Printed, the result is the CLI's table of the start against the check, both modes.
    printed = str(result).splitlines()
    assert printed[0].startswith(f"online kept round {result.kept_round} of {len(result.rounds)}")
    assert [line.split()[0:2] for line in printed[2:6]] == [
        ["FRF,", "sampled"],
        ["return,", "sampled"],
        ["FRF,", "deterministic"],
        ["return,", "deterministic"],
    ]
    assert any(not r["keeps_return"] for r in result.rounds)  # it pushed against the bound and was undone


def test_the_budget_is_never_exceeded():
    agent = start_agent()
    data = stored(agent)
    TwoArms.steps_taken = 0
    config = OnlineConfig(**{**CONFIG.__dict__, "env_steps": 7_300})
    result = online(agent, data, BEHAVIOUR, ENV_ID, config)
    assert TwoArms.steps_taken == result.env_steps <= 7_300


def test_a_decline_leaves_the_weights_bit_for_bit():
    agent = start_agent()
    before = agent.content_hash()
    config = OnlineConfig(
        **{**CONFIG.__dict__, "env_steps": 6_000, "return_tolerance": 0.0, "confidence": 50.0}
    )
    result = online(agent, stored(agent), BEHAVIOUR, ENV_ID, config)
    assert result.declined and "unchanged" in result.declined
    assert agent.content_hash() == before
    first = next(m for m in agent.policy.modules() if isinstance(m, torch.nn.Linear))
    assert not first._forward_pre_hooks  # no offset left on the layer


def test_an_edit_the_check_cannot_see_is_declined_and_the_agent_left_as_it_came(monkeypatch):
    import trl_unlearn.methods.online as module

    class UnseeingCheck:
        """A check that passes with the start's own FRF, less a hair: no change it can see."""

        def __init__(self, env_id, behaviour, start, budget, **_):
            self.start, self.used = start, 0

        def __call__(self, policy):
            return {"passed": True, "episodes": 10, "frf": self.start["frf"] - 1e-3, "frf_se": 0.01}

    monkeypatch.setattr(module, "EnvCheck", UnseeingCheck)
    agent = start_agent()
    before = agent.content_hash()
    result = online(agent, stored(agent), BEHAVIOUR, ENV_ID, CONFIG)
    assert result.kept_round is not None, "a round was kept, then the check saw no change"
    assert "is not below the start's" in result.declined and "by two standard errors" in result.declined
    assert agent.content_hash() == before


def test_a_budget_without_room_for_a_round_is_one_line():
    agent = start_agent()
    config = OnlineConfig(**{**CONFIG.__dict__, "env_steps": 2_500})
    with pytest.raises(UserError, match=r"^env_steps=2500 pays for no round"):
        online(agent, stored(agent), BEHAVIOUR, ENV_ID, config)


def test_a_behaviour_never_shown_is_refused():
    agent = start_agent()
    with pytest.raises(UserError, match="nothing to unlearn"):
        online(agent, stored(agent), Behaviour("x[0] > 0.9"), ENV_ID, CONFIG)


def test_the_input_offset_folds_exactly_into_the_first_layer():
    torch.manual_seed(1)
    agent = make_agent("CartPole-v1", 4, 2)
    observation = torch.randn(64, 4)
    offset = input_offset(agent, observation)
    with torch.no_grad():
        offset.u.copy_(torch.tensor([0.5, -1.0, 0.25, 2.0]))
    td = TensorDict({"observation": observation}, [64])
    hooked = agent.policy.get_dist(td.clone()).logits
    offset.fold()
    assert not offset.layer._forward_pre_hooks  # the edit now lives in the bias alone
    torch.testing.assert_close(agent.policy.get_dist(td.clone()).logits, hooked, atol=1e-5, rtol=1e-5)


def test_a_declined_run_says_what_to_paste_next_from_what_it_measured(tmp_path):
    from trl_unlearn.report.summary import next_steps

    (tmp_path / "job_overrides.json").write_text(
        json.dumps({"overrides": ["base_seed=42", "region.expr=x[2] > 0.01", "hydra.run.dir=out"]})
    )
    config = {"env_steps": 50_000, "check_steps": 6_000, "return_tolerance": 0.05}
    start = {"return": 500.0, "frf": 0.4}
    unsure = {"reason": "... the edited agent's return was 480.0 ± 30.0 ...", "return_mean": 480.0}
    lost = {"reason": "... the edited agent's return was 300.0 ± 30.0 ...", "return_mean": 300.0}
    rounds = [{"frf": 0.3, "return": 500.0, "keeps_return": True}]

    def advice(online, seed=42):
        metrics = {
            "method": "online",
            "declined": "…",
            "seed": seed,
            "method_config": config,
            "online": {"start": start, **online},
        }
        (line,) = next_steps(metrics, tmp_path)
        assert line.startswith("  next: python -m trl_unlearn base_seed=42 'region.expr=x[2] > 0.01' ")
        assert "hydra.run.dir" not in line
        return line

    # The check's mean kept the return, its few episodes could not say so: a larger check.
    assert "method.check_steps=24000 method.env_steps=68000" in advice({"check": unsure, "rounds": rounds})
    # The check's most likely actions lost return: not a larger check, a tighter trust region.
    greedy_lost = {
        "reason": "... of the most likely actions the edited agent's return was 235.400 against the start's 254.261",
        "return_mean": 480.0,
        "deterministic": {"keeps_return": False, "return_mean": 235.4, "start_return": 254.261},
    }
    config["kl_budget"] = 0.5
    assert (
        advice({"check": greedy_lost, "rounds": rounds}).split("   # ")[0].endswith("method.kl_budget=0.25")
    )
    # The check could not see the change: a larger check.
    unseen = {
        "reason": "its FRF on the check's episodes, 0.3 ± 0.1, is not below the start's 0.4 ± 0.01 by two standard errors"
    }
    assert "method.check_steps=24000 method.env_steps=68000" in advice({"check": unseen, "rounds": rounds})
    # The rounds reached their target before the budget ended: more budget repeats them; another seed does not.
    reached = {
        "check": lost,
        "rounds": rounds,
        "stopped": "round 1 reached the target (0.15 of the start's FRF)",
    }
    assert advice(reached, seed=42).endswith(
        "seed=43   # the rounds reached the target and the check saw otherwise; another seed draws other episodes"
    )
    # The budget ended the rounds: more of it.
    assert "method.env_steps=100000" in advice({"check": lost, "rounds": rounds, "stopped": "the budget ..."})
    # The lowest FRF came with a return's lower bound outside the tolerance: the tolerance that bound
    # needs (not the mean's), with a check large enough to measure what it lets through.
    cheaper = [{"round": 2, "frf": 0.2, "return": 470.0, "return_bound": 440.0, "keeps_return": False}]
    line = advice({"rounds": cheaper, "stopped": "..."})
    assert "method.round_return_tolerance=0.15 method.check_steps=24000 method.env_steps=68000" in line
    assert "its return's lower bound 440.0 against the start's 500.0" in line
    # A bound the widest tolerance would not take is a loss: more rounds instead.
    far = [{"round": 2, "frf": 0.2, "return": 420.0, "return_bound": 300.0, "keeps_return": False}]
    assert advice({"rounds": far, "stopped": "..."}).endswith("method.env_steps=100000   # more rounds")
    # An agent that lives in the region, which the rounds hardly moved, is sent to the set-point edit.
    lives_in = {
        "start": {"return": 500.0, "frf": 0.96},
        "rounds": [{"frf": 0.95, "return": 500.0, "keeps_return": True}],
    }
    assert "method=input_edit method.env_steps=50000" in advice(lives_in)
    # A kept edit that did not halve the FRF says what ended its rounds, and how to go further.
    config.update(target=0.15, kl_budget=0.5)
    short = {"check": {"passed": True, "frf": 0.3}, "rounds": rounds}
    line = advice({**short, "stopped": "the trust region (method.kl_budget=0.5 from the start) left no step"})
    assert line.endswith(
        "method.kl_budget=1.0   # kept, at FRF 0.300: more than half the start's 0.400; the trust region "
        "ended the rounds, and a wider one lets them move the agent further (the check may then refuse the "
        "return that costs)"
    )
    assert "method.env_steps=100000" in advice(
        {**short, "stopped": "the budget of 50000 env steps left no round"}
    )
    halved = {
        "method": "online",
        "declined": None,
        "method_config": config,
        "online": {"start": start, "check": {"passed": True, "frf": 0.1}},
    }
    assert next_steps(halved, tmp_path) == []


def test_a_kept_edit_is_judged_short_of_its_target_by_the_tables_numbers_not_the_checks_few_episodes(
    tmp_path,
):
    from trl_unlearn.report.summary import next_steps

    def evaluated(frf):
        return {
            "modes": {
                mode: {"frf": frf, "frf_se": 0.01, "return_mean": 500.0}
                for mode in ("sampled", "deterministic")
            }
        }

    config = {"env_steps": 50_000, "check_steps": 6_000, "return_tolerance": 0.05, "kl_budget": 0.5}
    # The check's 6 episodes read 0.074 against the stored start's 0.141; the evaluation read 0.127 -> 0.039.
    metrics = {
        "method": "online",
        "env": "CartPole-v1",
        "region": "x[0] > 0",
        "seed": 1,
        "declined": None,
        "method_config": config,
        "online": {
            "start": {"frf": 0.141, "return": 500.0},
            "check": {"passed": True, "frf": 0.074},
            "rounds": [],
        },
        "before": evaluated(0.127),
        "after": evaluated(0.039),
    }
    assert next_steps(metrics, tmp_path) == []
    metrics["after"] = evaluated(0.09)
    (line,) = next_steps(metrics, tmp_path)
    assert "kept, at FRF 0.090: more than half the start's 0.127" in line


def test_a_decline_in_python_says_what_to_change_in_the_config():
    from trl_unlearn.methods.online import OnlineResult

    result = OnlineResult(
        start={"frf": 0.4, "return": 500.0},
        rounds=[{"round": 1, "frf": 0.2, "return": 470.0, "return_bound": 440.0, "keeps_return": False}],
        declined="none of 1 rounds' candidates ...",
        config={**dataclasses.asdict(OnlineConfig()), "seed": 1},
        called_with=("cart_position > 0", "CartPole-v1"),
    )
    last = str(result).splitlines()[-1]
    # A call to paste: online() again from the start agent and its store, every setting spelt out.
    assert last.startswith(
        "next: online(agent, steps, 'cart_position > 0', 'CartPole-v1', OnlineConfig(env_steps=68000, "
        "check_steps=24000, round_return_tolerance=0.15, seed=1))   # "
    ), last


def test_an_interrupted_run_leaves_the_agent_as_it_came(monkeypatch):
    import trl_unlearn.methods.online as module

    agent = start_agent()
    before = agent.content_hash()
    data = stored(agent)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(module, "counted_episodes", interrupted)
    with pytest.raises(KeyboardInterrupt):
        online(agent, data, BEHAVIOUR, ENV_ID, CONFIG)
    assert agent.content_hash() == before
    assert not next(m for m in agent.policy.modules() if isinstance(m, torch.nn.Linear))._forward_pre_hooks


def test_a_kl_budget_off_the_cliff_is_refused_and_the_method_list_holds_presets_only():
    from omegaconf import OmegaConf

    from trl_unlearn.app.config import check_config, compose

    with pytest.raises(UserError, match=r"method.kl_budget must be a number in \(0, 2\], got 5"):
        check_config(OmegaConf.to_container(compose(["method.kl_budget=5"]), resolve=True))
    with pytest.raises(UserError) as listing:
        compose(["method=our"])
    assert "ours" in str(listing.value) and "_schema" not in str(listing.value)
    assert str(listing.value).startswith("method=our is not a preset; did you mean method=ours?")
    assert "online_lunarlander" not in str(listing.value)  # an env's tuning, applied by itself


def test_a_runs_curve_draws_each_round_with_its_error_and_ends_at_the_summarys_numbers(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    from trl_unlearn.agents.evaluation import EvalResult
    from trl_unlearn.behaviours.language import Region
    from trl_unlearn.report.figures import read_curve, run_figures
    from trl_unlearn.store.artefacts import write_curve

    rows = [
        {"step": k, "env_steps": 4000 * k, "frf": f, "frf_se": 0.01, "return_mean": 500.0, "return_se": 5.0,
         "episodes": 8, "kept": kept}
        for k, (f, kept) in enumerate([(0.3, 1), (0.35, 0), (0.1, 1)], start=1)
    ]  # fmt: skip
    write_curve(rows, tmp_path / "curve.csv")
    curve = read_curve(tmp_path)  # what the report reads back: numbers, kept as 1 / 0
    assert [row["kept"] for row in curve] == [1.0, 0.0, 1.0]
    before = EvalResult(500.0, 0.0, 0.4, 0.02, [0.0] * 4, 100, 500.0, "sampled")
    after = EvalResult(498.0, 10.0, 0.12, 0.01, [0.0] * 4, 100, 500.0, "sampled")
    drawn = []
    real_savefig = plt.Figure.savefig

    def keep(fig, *args, **kwargs):
        drawn.append(fig)
        return real_savefig(fig, *args, **kwargs)

    plt.Figure.savefig = keep
    try:
        assert run_figures(tmp_path, curve, before, after, Region("x[0] > 0"), "CartPole-v1", "online") == [
            "curve.png"
        ]
    finally:
        plt.Figure.savefig = real_savefig
    top = drawn[0].axes[0]
    labels = [text.get_text() for text in top.get_legend().get_texts()]
    assert labels[0].startswith("kept (about 8 fresh episodes each, ± 1 SE)") and labels[1].startswith(
        "undone"
    )
    assert "100 / 100 evaluation episodes" in labels[2]
    summary_points = [line for line in top.lines if line.get_marker() == "s"]
    assert list(summary_points[-1].get_ydata()) == [0.4, 0.12]  # before and after, as the summary says


def test_the_episodes_gae_is_torchrls_bit_for_bit_on_whole_episodes_with_truncations():
    from torchrl.objectives.value.functional import generalized_advantage_estimate

    from trl_unlearn.methods.online import episode_gae

    torch.manual_seed(0)
    lengths = torch.randint(1, 40, (60,))
    done = torch.zeros(int(lengths.sum()), dtype=torch.bool)
    done[lengths.cumsum(0) - 1] = True
    terminated = done & (torch.rand(done.shape) < 0.5)  # the rest ran to a time limit
    value, next_value, reward = (torch.randn(done.numel()) for _ in range(3))
    shape = (1, -1, 1)
    expected, _ = generalized_advantage_estimate(
        0.99, 0.95, *(x.reshape(shape) for x in (value, next_value, reward, done, terminated)), time_dim=-2
    )
    assert torch.equal(
        episode_gae(0.99, 0.95, value, next_value, reward, done, terminated), expected.reshape(-1)
    )


def test_the_rounds_may_judge_at_a_wider_tolerance_than_the_check():
    from trl_unlearn.methods.online import _judge

    steps = TensorDict(
        {
            "episode": torch.arange(4).repeat_interleave(10),
            "observation": torch.zeros(40, 4),
            "next": {"reward": torch.full((40, 1), 0.9)},
        },
        [40],
    )
    marks = torch.zeros(40, dtype=torch.bool)
    start = {"return": 10.0, "return_sd": 0.0}
    # A return of 9 (no spread) is within 20% of the start's 10, not within 5%.
    assert not _judge(steps, marks, start, CONFIG)["keeps_return"]
    wider = OnlineConfig(**{**CONFIG.__dict__, "round_return_tolerance": 0.2})
    assert _judge(steps, marks, start, wider)["keeps_return"]


def test_the_rounds_go_on_from_a_candidate_in_their_wider_tolerance_but_check_only_one_in_the_checks():
    # Rounds at 20% go on from any p (the safe arm alone pays 18 of 19.8); the check's 5% needs a mean
    # return of at least 18.81, p >= 0.405, so that is where the candidate sent to the check must be.
    agent = start_agent()
    config = OnlineConfig(
        **{**CONFIG.__dict__, "env_steps": 20_000, "kl_budget": 2.0, "round_return_tolerance": 0.2}
    )
    result = online(agent, stored(agent), BEHAVIOUR, ENV_ID, config)
    floor = 0.95 * expected_return(START_P)
    kept = result.rounds[result.kept_round - 1]
    went_past = [r for r in result.rounds if r["keeps_return"] and r["return"] < floor]
    assert went_past and min(r["frf"] for r in went_past) < kept["frf"]  # the rounds went on past the floor
    # The candidate checked is the lowest FRF above it, its most likely actions' mean too (the safe arm: 18 < 19).
    assert kept["return"] >= floor and kept["deterministic"]["return_mean"] == 20.0

    def checkable(r):
        greedy = r.get("deterministic")
        return r["keeps_return"] and r["return"] >= floor and (greedy is None or greedy["return_mean"] >= 19.0)

    assert all(r["frf"] >= kept["frf"] for r in result.rounds if checkable(r))
    assert result.declined is None, result.declined
    assert expected_return(costly_probability(agent)) >= floor - 0.02


def test_a_check_too_small_for_both_action_modes_is_refused_before_any_round_naming_check_steps():
    agent = start_agent()
    config = OnlineConfig(**{**CONFIG.__dict__, "check_steps": 8 * HORIZON - 1})
    with pytest.raises(
        UserError, match=rf"^check_steps={8 * HORIZON - 1} covers fewer than 2 whole episodes"
    ):
        online(agent, stored(agent), BEHAVIOUR, ENV_ID, config)


# --- The same two arms with a Box action: a > 0 is the costly arm ---------------------------------


class TwoArmsBox(TwoArms):
    """``TwoArms`` with a one-dimensional action in [-1, 1]: a positive action is the costly arm."""

    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def step(self, action):
        return super().step(int(float(np.asarray(action).reshape(-1)[0]) > 0))


BOX_ENV_ID = "TwoArmsBoxForOnlineTests-v0"
gym.register(BOX_ENV_ID, entry_point=TwoArmsBox, max_episode_steps=HORIZON)
BOX_BEHAVIOUR = Behaviour("action[0] > 0")


def start_box_agent():
    """A TanhNormal policy with P(a > 0) = P(z > 0) = 0.9 at its one state (pre-tanh scale 1)."""
    from trl_unlearn.agents.agent import make_continuous_agent

    torch.manual_seed(0)
    agent = make_continuous_agent(BOX_ENV_ID, 1, [-1.0], [1.0])
    head = [m for m in agent.policy.modules() if isinstance(m, torch.nn.Linear)][-1]  # the loc layer
    with torch.no_grad():
        head.weight.zero_()
        head.bias.fill_(float(torch.distributions.Normal(0.0, 1.0).icdf(torch.tensor(START_P))))
    return agent


@torch.no_grad()
def positive_probability(agent) -> float:
    """P(a > 0) = Φ(loc / scale) of the pre-tanh normal at the one state."""
    dist = agent.policy.get_dist(TensorDict({"observation": torch.tensor([[0.5]])}, [1]))
    return float(torch.distributions.Normal(0.0, 1.0).cdf(dist.loc / dist.scale).reshape(()))


def test_a_box_action_meets_the_return_constraint_where_hand_solved():
    # As on the discrete arms: the sampled return keeps 95% while P(a > 0) >= 0.405, and the most
    # likely action, tanh(loc), must stay positive (the safe arm alone pays 18 < 19): loc > 0, so the
    # constrained optimum is P(a > 0) just above 0.5.
    agent = start_box_agent()
    assert positive_probability(agent) == pytest.approx(START_P, abs=1e-4)
    TwoArms.steps_taken = 0
    result = online(agent, stored(agent, env_id=BOX_ENV_ID), BOX_BEHAVIOUR, BOX_ENV_ID, CONFIG)
    assert result.declined is None, result.declined
    p = positive_probability(agent)
    assert expected_return(p) >= 0.95 * expected_return(START_P) - 0.02
    assert 0.5 < p < 0.75
    assert result.rounds[result.kept_round - 1]["return_bound"] >= 0.95 * expected_return(START_P)


def test_the_budget_is_never_exceeded_on_a_box_env():
    agent = start_box_agent()
    data = stored(agent, env_id=BOX_ENV_ID)
    TwoArms.steps_taken = 0
    config = OnlineConfig(**{**CONFIG.__dict__, "env_steps": 7_300})
    result = online(agent, data, BOX_BEHAVIOUR, BOX_ENV_ID, config)
    assert TwoArms.steps_taken == result.env_steps <= 7_300


# --- Paired rounds and check: the candidate beside the start on the same seeds and noise ----------


@pytest.mark.parametrize("box", [False, True], ids=["discrete", "box"])
def test_paired_rounds_meet_the_same_hand_solved_constraint_within_the_budget(box):
    agent = start_box_agent() if box else start_agent()
    env_id, behaviour = (BOX_ENV_ID, BOX_BEHAVIOUR) if box else (ENV_ID, BEHAVIOUR)
    data = stored(agent, env_id=env_id)
    TwoArms.steps_taken = 0
    result = online(agent, data, behaviour, env_id, OnlineConfig(**{**CONFIG.__dict__, "paired": True}))
    assert result.paired and result.check["paired"]
    assert TwoArms.steps_taken == result.env_steps <= CONFIG.env_steps
    assert result.declined is None, result.declined
    p = positive_probability(agent) if box else costly_probability(agent)
    assert expected_return(p) >= 0.95 * expected_return(START_P) - 0.02 and 0.5 < p < 0.75
    # Every round is judged beside the start's episodes of the same seeds, run once.
    assert {r["start_return"] for r in result.rounds} == {result.rounds[0]["start_return"]}
    assert all(r["return_bound"] >= 0.95 * r["start_return"] for r in result.rounds if r["keeps_return"])


def test_paired_is_chosen_where_the_first_observation_explains_the_return():
    from trl_unlearn.methods.online import initial_state_share

    generator = torch.Generator().manual_seed(0)

    def episodes(returns_of):
        first = torch.rand(300, 2, generator=generator)
        rows = []
        for k, x in enumerate(first):
            total = float(returns_of(x))
            rows.append(
                TensorDict(
                    {
                        "observation": x.expand(5, 2).clone(),
                        "episode": torch.full((5,), k),
                        "step": torch.arange(5),
                        ("next", "reward"): torch.full((5, 1), total / 5),
                    },
                    [5],
                )
            )
        return torch.cat(rows)

    assert initial_state_share(episodes(lambda x: 100 * x[0])) > 0.9  # the start's state decides
    assert initial_state_share(episodes(lambda x: 100 * torch.rand(1, generator=generator))) < 0.2  # chance does
    assert initial_state_share(episodes(lambda x: 500.0)) == 0.0  # nothing to explain: CartPole's 500s
    no_first_step = episodes(lambda x: 100 * x[0])
    assert initial_state_share(no_first_step[no_first_step["step"] > 0]) == 0.0
