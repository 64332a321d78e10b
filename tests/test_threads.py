"""The library's entry points run on one torch thread and give the caller's setting back."""

import pytest
import torch

from trl_unlearn.common.errors import UserError
from trl_unlearn.common.threads import library_entry_point, library_threads


@library_entry_point
def threads_inside() -> int:
    return torch.get_num_threads()


@pytest.fixture
def two_threads():
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(previous)


def test_an_entry_point_runs_on_one_thread_and_restores_the_callers_setting(two_threads, monkeypatch):
    monkeypatch.delenv("TRL_UNLEARN_THREADS", raising=False)
    assert threads_inside() == 1
    assert torch.get_num_threads() == 2


def test_the_variable_sets_the_count_and_zero_leaves_torch_alone(two_threads, monkeypatch):
    monkeypatch.setenv("TRL_UNLEARN_THREADS", "0")
    assert threads_inside() == 2
    monkeypatch.setenv("TRL_UNLEARN_THREADS", "3")
    assert threads_inside() == 3
    assert torch.get_num_threads() == 2


@pytest.mark.parametrize("value", ["two", "-1"])
def test_a_bad_thread_count_is_one_line_naming_the_variable(value, monkeypatch):
    monkeypatch.setenv("TRL_UNLEARN_THREADS", value)
    with pytest.raises(UserError, match="TRL_UNLEARN_THREADS"):
        library_threads()


def test_the_public_api_is_scoped():
    import trl_unlearn

    scoped = library_entry_point(lambda: None).__code__
    for name in (
        "evaluate",
        "avoid",
        "unlearn",
        "train_ppo",
        "collect_episodes",
        "collect_trajectories",
        "run",
    ):
        assert getattr(trl_unlearn, name).__code__ is scoped, name


def test_evaluate_runs_its_episodes_on_one_thread(two_threads, monkeypatch):
    import trl_unlearn.agents.evaluation as evaluation
    from trl_unlearn import Region, load_shipped_agent

    seen = []

    def make_env(*args, **kwargs):
        seen.append(torch.get_num_threads())
        raise RuntimeError("stop here")

    monkeypatch.delenv("TRL_UNLEARN_THREADS", raising=False)
    monkeypatch.setattr(evaluation, "make_env", make_env)
    with pytest.raises(RuntimeError, match="stop here"):
        evaluation.evaluate(
            load_shipped_agent("CartPole-v1", 44), "CartPole-v1", Region("x[0] > 0"), episodes=1
        )
    assert seen == [1] and torch.get_num_threads() == 2


def test_an_entry_points_warning_points_at_the_callers_line():
    import warnings

    from trl_unlearn import evaluate, load_shipped_agent

    agent = load_shipped_agent("CartPole-v1", seed=44)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        evaluate(agent.policy, "CartPole-v1", "x[0] > 10", episodes=2)
    (warning,) = [w for w in caught if "never entered" in str(w.message)]
    assert warning.filename == __file__
