"""What a new user meets in Python and in a report: errors in Python's words, refusals at the line
that wrote the mistake, and tables that say what they cannot tell."""

import re

import pytest
import torch

from tests.conftest import run_cli
from trl_unlearn import Region, evaluate, load_agent, load_shipped_agent
from trl_unlearn.common.errors import UserError
from trl_unlearn.common.threads import in_python_names


def test_python_errors_name_the_arguments_passed_not_the_clis_settings(tmp_path):
    with pytest.raises(UserError) as missing:
        load_agent(tmp_path / "nope.pt")
    assert "the agent's path" in str(missing.value) and "agent.path" not in str(missing.value)
    agent = load_shipped_agent("CartPole-v1", 44)
    with pytest.raises(UserError) as unknown:
        evaluate(agent, "CartPol-v1", "x[0] > 0", episodes=2)
    assert "check env_id" in str(unknown.value) and "env.id" not in str(unknown.value)
    # A behaviour over named features on a mistyped env: the env is what is wrong, not the expression.
    with pytest.raises(UserError, match="unknown Gymnasium environment id 'CartPol-v1'"):
        evaluate(agent.policy, "CartPol-v1", "cart_position > 0", episodes=2)


def test_the_clis_setting_names_become_pythons():
    assert (
        in_python_names("set method.env_steps to at least 10000") == "set config.env_steps to at least 10000"
    )
    assert in_python_names("method.env_steps=2500 pays for no round") == "env_steps=2500 pays for no round"
    assert in_python_names("e.g. region.expr='x[0] > 0'") == "e.g. 'x[0] > 0'"
    assert in_python_names("check region.expr") == "check the behaviour's expression"
    assert in_python_names("at most eval.episodes") == "at most episodes"


def test_a_region_reading_a_dimension_the_env_lacks_is_refused_where_it_is_written():
    with pytest.raises(UserError, match=r"reads x\[7\] but CartPole-v1 has 4-dimensional observations"):
        Region("x[7] > 0", env_id="CartPole-v1")
    assert Region("x[3] > 0", env_id="CartPole-v1").dims_used == (3,)


def test_an_expression_cut_short_by_the_shell_says_to_quote_it():
    with pytest.raises(UserError, match="quote the whole override"):
        Region("x[0]")


def test_a_report_row_of_a_failed_run_keeps_its_columns_and_few_seeds_get_no_interval(tmp_path):
    from trl_unlearn.report.tables import Run, ci_rows, per_seed_rows

    failed = tmp_path / "1_ours_seed42"
    failed.mkdir()
    (failed / "error.txt").write_text("region reads x[9]\n")
    header, rule, row = per_seed_rows([Run(failed, None, overrides=["region.expr=x[9] > 0"])])
    assert row.count("|") == header.count("|") == rule.count("|")
    assert "`region.expr=x[9] > 0`" in row
    metrics = {"after": {"frf": 0.1, "return_mean": 500.0}, "method": "online"}
    section = ("CartPole-v1", "x[0] > 0")
    (line,) = ci_rows({(section, "online", "ours"): [metrics, metrics]}, section)[2:]
    assert "[n < 3]" in line and "IQM" not in line


def test_a_next_line_keeps_the_runs_own_behaviour_without_job_overrides_and_quotes_it_once(tmp_path):
    import json

    from trl_unlearn.report.summary import rerun

    metrics = {"env": "CartPole-v1", "region": "cart_velocity > 0.2", "seed": 3, "base_seed": 44,
               "method_config": {"preset": "ours"}}  # fmt: skip
    line = rerun(tmp_path, metrics, method__kl_budget=1.0)  # a run of the Python API: no job_overrides.json
    assert line == (
        "python -m trl_unlearn method=ours env.id=CartPole-v1 'region.expr=cart_velocity > 0.2' seed=3 "
        "base_seed=44 method.kl_budget=1.0"
    )
    (tmp_path / "job_overrides.json").write_text(json.dumps({"overrides": ["region.expr='x[0] > 0'"]}))
    assert rerun(tmp_path, metrics) == "python -m trl_unlearn 'region.expr=x[0] > 0'"


def test_an_unknown_env_id_is_said_as_such_where_the_region_is_written():
    with pytest.raises(UserError, match=r"^unknown Gymnasium environment id 'CartPol-v1'"):
        Region("cart_position > 0", env_id="CartPol-v1")


def test_an_override_the_shell_split_at_its_spaces_says_to_quote_it():
    from trl_unlearn.app.config import compose

    with pytest.raises(UserError, match="quote an override whose value has spaces or == whole"):
        compose(["region.expr=action", "==", "1"])


def test_python_calls_with_arguments_of_the_wrong_kind_are_one_clear_error():
    from trl_unlearn import OnlineConfig, online

    agent = load_shipped_agent("CartPole-v1", 44)
    for call, said in (
        (lambda: load_agent(None), "load_agent() takes the agent file's path"),
        (lambda: evaluate(None, "CartPole-v1", "x[0] > 0"), "evaluate() takes an Agent"),
        (lambda: evaluate(agent, 5, "x[0] > 0"), "takes env_id as a Gymnasium id"),
        (lambda: evaluate(agent, "CartPole-v1", "x[0] > 0", seed=1.5), "takes seed as a whole number"),
        (
            lambda: online(agent, None, "x[0] > 0", "CartPole-v1", OnlineConfig()),
            "takes stored as a TensorDictBase",
        ),
    ):
        with pytest.raises(UserError, match=re.escape(said)):
            call()


@pytest.mark.parametrize("command", [["trl_unlearn.features"], ["trl_unlearn.report", "--help"]])
def test_a_listing_piped_into_a_reader_that_has_gone_ends_quietly(command):
    import os
    import subprocess
    import sys

    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader (`| head`) has read what it wanted and gone: every write fails
    try:
        listing = subprocess.run(
            [sys.executable, "-m", *command], stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120
        )
    finally:
        os.close(write_end)
    assert "Traceback" not in listing.stderr, listing.stderr
    assert listing.returncode in (0, 1), listing.stderr


@pytest.mark.parametrize(
    ("override", "guess"),
    [("mehtod=ours", "did you mean method?"), ("method.kl_budgt=0.5", "did you mean method.kl_budget?"),
     ("eval.episods=3", "did you mean eval.episodes?")],
)  # fmt: skip
def test_a_mistyped_setting_is_named_with_the_setting_it_is_closest_to(override, guess):
    from trl_unlearn import compose

    with pytest.raises(UserError) as error:
        compose([override])
    assert f"{override.split('=')[0]} is not a setting; {guess}" in str(error.value)
    assert "RunConfig" not in str(error.value) and "Key '" not in str(error.value)


@pytest.mark.parametrize(
    ("change", "said"),
    [({"target": 5.0}, "config.target must be a number in (0, 1], got 5.0"),
     ({"target": float("nan")}, "config.target must be a number in (0, 1], got nan"),
     ({"seed": "a"}, "config.seed must be an integer"),
     ({"env_steps": 10**30}, "config.env_steps must be a positive integer up to"),
     ({"return_tolerance": -3.0}, "config.return_tolerance must be a number in [0, 1]"),
     ({"lr": 1e308}, "config.lr must be a number in (0, 0.1]")],
)  # fmt: skip
def test_a_python_config_out_of_range_is_refused_as_the_clis_would_be(change, said):
    import dataclasses

    from tensordict import TensorDict

    from trl_unlearn import OnlineConfig, online

    agent = load_shipped_agent("CartPole-v1", 44)
    stored = TensorDict({"observation": torch.zeros(3, 4)}, [3])
    with pytest.raises(UserError) as error:
        online(agent, stored, "x[0] > 0", "CartPole-v1", dataclasses.replace(OnlineConfig(), **change))
    assert said in str(error.value)


def test_a_budget_that_pays_for_no_round_is_refused_at_the_size_that_would():
    from tensordict import TensorDict

    from trl_unlearn import OnlineConfig, online
    from trl_unlearn.methods.online import with_check_steps

    agent = load_shipped_agent("CartPole-v1", 44)
    stored = TensorDict({"observation": torch.zeros(3, 4)}, [3])
    config = with_check_steps(OnlineConfig(), "CartPole-v1")
    with pytest.raises(UserError) as error:
        online(agent, stored, "x[0] > 0", "CartPole-v1", config.__class__(env_steps=10_000))
    # 4,000 round steps, twice 2,000 most-likely-action steps, 6,000 check steps.
    assert f"at least {config.round_steps + 2 * config.deterministic_steps + config.check_steps}" in str(
        error.value
    )


def test_every_env_preset_runs_ours_as_typed_past_its_budget_checks():
    # `method=ours env=<preset>` must not be refused for its own budgets (LunarLanderContinuous's
    # 1,000-step episodes were, by the default check's 6,000 steps, after its store was collected).
    from trl_unlearn import compose
    from trl_unlearn.common.validation import user_presets
    from trl_unlearn.methods.online import OnlineConfig, check_budgets

    for env in user_presets("env"):
        if env in ("hopper", "walker2d", "halfcheetah"):
            continue  # their ids need the mujoco extra; their 1,000-step episodes are LunarLanderContinuous's
        config = compose(["method=ours", f"env={env}"])
        method = OnlineConfig(**{k: v for k, v in config.method.items()})
        check_budgets(method, config.env.id, paired=False)
        check_budgets(method, config.env.id, paired=True)


def test_a_budget_that_cannot_pay_for_the_check_is_refused_before_the_store_is_collected(tmp_path):
    empty = tmp_path / "cache"  # no store of the shipped agent's yet: one collected would be seen here
    result = run_cli("method=ours", "method.check_steps=100", cache=empty, cwd=tmp_path, check=False)
    assert result.returncode == 2 and "method.check_steps=100 covers fewer than 2 whole episodes" in result.stderr
    assert not (empty / "trajectories").exists() or not any((empty / "trajectories").iterdir())
