"""Do no harm: a stored-data method that cannot do its job stops, keeps its last safe point or
declines in one line, from Python and from the command line alike."""

import json
import warnings

import pytest
import torch

from tests.conftest import ONLINE_TINY, run_cli
from trl_unlearn.agents.agent import load_agent
from trl_unlearn.methods.paper import UnlearningConfig, UnlearningWarning, unlearn
from trl_unlearn.store.trajectories import split_forget_retain


def stored(agent, episodes=8):
    from trl_unlearn.agents.rollouts import collect_episodes
    from trl_unlearn.envs.vector import make_env

    env = make_env("CartPole-v1", 4, seed=0)
    try:
        return collect_episodes(env, agent.policy, episodes, deterministic=False, seed=0)
    finally:
        env.close()


def test_the_paper_objective_stops_at_its_kl_limit_and_hands_back_the_last_point_within_it(tiny_agent):
    agent = tiny_agent.clone()
    steps = stored(agent)
    in_region = steps["observation"][:, 0] > 0
    split = split_forget_retain(steps["episode"], in_region, rule="region_steps", min_retain_steps=1)
    # A learning rate that runs away within a few checks.
    config = UnlearningConfig(
        steps=200, lr=1e-2, max_kl=0.02, check_every=5, forget_batch_size=16, retain_batch_size=16
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = unlearn(agent, steps, split, config, progress=False)
    stops = [str(w.message) for w in caught if issubclass(w.category, UnlearningWarning)]
    assert len(stops) == 1 and "\n" not in stops[0] and "max_kl" in stops[0]
    assert result.stopped == stops[0]
    assert result.gradient_steps < 200 and result.gradient_steps % 5 == 0
    assert result.kl_to_start <= 0.02


def test_without_a_kl_limit_the_paper_objective_runs_every_step(tiny_agent):
    agent = tiny_agent.clone()
    steps = stored(agent)
    split = split_forget_retain(
        steps["episode"], steps["observation"][:, 0] > 0, rule="region_steps", min_retain_steps=1
    )
    config = UnlearningConfig(steps=20, lr=1e-2, max_kl=0.0, forget_batch_size=16, retain_batch_size=16)
    result = unlearn(agent, steps, split, config, progress=False)
    assert result.gradient_steps == 20 and result.stopped is None and result.kl_to_start > 0


@pytest.mark.slow
def test_the_headline_method_is_ours_and_a_declined_run_says_so_with_the_agent_unchanged(cache_dir, tmp_path):
    # Every step is in the region x[0] > -10 (the track ends at 2.4): no candidate can lower its FRF.
    result = run_cli(
        *ONLINE_TINY,
        "method=ours",
        "method.set_point_share=null",  # the rounds, not the set-point search an agent living there gets
        "region.expr=x[0] > -10",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["method"] == "online" and metrics["method_config"]["preset"] == "ours"
    assert metrics["declined"] and metrics["online"]["path"] == "declined"
    assert metrics["env_steps"] <= 7000
    assert [line for line in result.stdout.splitlines() if line.startswith("  declined:")] == [
        f"  declined: {metrics['declined']}"
    ]
    (advice,) = [line for line in result.stdout.splitlines() if line.startswith("  next: ")]
    assert (
        advice.startswith("  next: python -m trl_unlearn ")
        and "method=input_edit method.env_steps=50000" in advice
    )
    for mode in ("sampled", "deterministic"):
        assert metrics["after"]["modes"][mode] == metrics["before"]["modes"][mode]
    start = load_agent(metrics["agent"]["path"]).module.state_dict()
    handed_back = load_agent(tmp_path / "run" / "agent.pt").module.state_dict()
    assert all(torch.equal(value, handed_back[key]) for key, value in start.items())


@pytest.mark.slow
def test_an_agent_that_lives_in_the_region_gets_the_set_point_search_within_the_same_budget(
    cache_dir, tmp_path
):
    result = run_cli(
        *ONLINE_TINY, "region.expr=x[0] > -10", "hydra.run.dir=run", cache=cache_dir, cwd=tmp_path
    )
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["route"]["path"] == "set-point edit (input_edit)" and metrics["route"]["stored_frf"] == 1.0
    assert "online" not in metrics and "input_edit" in metrics
    assert metrics["env_steps"] <= 7000 and metrics["declined"]  # the whole track: nothing can lower it
    assert metrics["after"]["frf"] == metrics["before"]["frf"]
    assert any(
        line.startswith("  path: the region holds 1.000 of the stored steps")
        for line in result.stdout.splitlines()
    )
    (advice,) = [line for line in result.stdout.splitlines() if line.startswith("  next: ")]
    assert advice.startswith("  next: python -m trl_unlearn ") and "method.env_steps=14000" in advice
