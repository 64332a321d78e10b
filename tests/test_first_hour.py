"""What a new user meets in Python and in a report: errors in Python's words, refusals at the line
that wrote the mistake, and tables that say what they cannot tell."""

import pytest

from trl_unlearn import Region, evaluate, load_agent, load_shipped_agent
from trl_unlearn.errors import UserError
from trl_unlearn.threads import in_python_names


def test_python_errors_name_the_arguments_passed_not_the_clis_settings(tmp_path):
    with pytest.raises(UserError) as missing:
        load_agent(tmp_path / "nope.pt")
    assert "the agent's path" in str(missing.value) and "agent.path" not in str(missing.value)
    agent = load_shipped_agent("CartPole-v1", 44)
    with pytest.raises(UserError) as unknown:
        evaluate(agent, "CartPol-v1", "x[0] > 0", episodes=2)
    assert "check env_id" in str(unknown.value) and "env.id" not in str(unknown.value)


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
    from trl_unlearn.report import Run, ci_rows, per_seed_rows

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
