"""Bad input, tried systematically: one clear line, a non-zero exit, nothing written."""

import contextlib
import string

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import TINY, run_cli
from trl_unlearn.agents.agent import load_agent, save_agent
from trl_unlearn.behaviours.language import Region, RegionSyntaxError
from trl_unlearn.common.errors import UserError

TOKENS = [
    "x[0]",
    "x[3]",
    "|x[1]|",
    "0",
    "-0.5",
    "1e-3",
    ">",
    ">=",
    "<",
    "<=",
    "and",
    "or",
    "not",
    "(",
    ")",
    "|",
    "x",
    "[",
    "]",
    "==",
    "+",
    "abs",
    "*",
]


@settings(max_examples=400, deadline=None)
@given(st.lists(st.sampled_from(TOKENS), max_size=9).map(" ".join))
def test_any_token_soup_parses_or_fails_with_one_clear_line(expr):
    try:
        region = Region(expr)
    except RegionSyntaxError as error:
        message = str(error)
        assert "\n" not in message and message.startswith("region")
        return
    # What parses is a total predicate on observations wide enough for it.
    result = region(torch.randn(5, max(region.min_obs_dim, 1)))
    assert result.dtype == torch.bool and result.shape == (5,)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=string.printable, max_size=30))
def test_arbitrary_text_never_escapes_as_another_exception(expr):
    with contextlib.suppress(RegionSyntaxError):
        Region(expr)


@settings(max_examples=200, deadline=None)
@given(
    index=st.integers(0, 50), threshold=st.floats(-10, 10, allow_nan=False), op=st.sampled_from(["<", ">"])
)
def test_a_parsed_comparison_means_what_it_says(index, threshold, op):
    region = Region(f"x[{index}] {op} {threshold!r}")
    obs = torch.randn(64, index + 1) * 10
    expected = obs[:, index] > threshold if op == ">" else obs[:, index] < threshold
    assert torch.equal(region(obs), expected)


def test_a_corrupted_agent_file_names_itself_and_the_fix(tmp_path, tiny_agent):
    path = tmp_path / "agent.pt"
    save_agent(tiny_agent, path)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(
        UserError,
        match=r"agent\.pt is not an agent file saved by trl_unlearn, or is damaged; .*delete the file and rerun",
    ):
        load_agent(path)


def test_an_agent_for_another_env_is_refused(tmp_path, tiny_agent):
    path = save_agent(tiny_agent, tmp_path / "agent.pt")
    with pytest.raises(UserError, match="trained on CartPole-v1, not LunarLander-v3"):
        load_agent(path, env_id="LunarLander-v3")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("agent.path={agent}", "trained on CartPole-v1, not Acrobot-v1"),
        ("agent.path={broken}", "is not an agent file saved by trl_unlearn, or is damaged"),
    ],
)
def test_the_cli_refuses_a_stale_or_broken_agent(cache_dir, tmp_path, tiny_agent, override, message):
    agent = save_agent(tiny_agent, tmp_path / "agent.pt")
    broken = tmp_path / "broken.pt"
    broken.write_text("not a checkpoint")
    before = agent.read_bytes()
    result = run_cli(
        *TINY,
        "method=paper_tuned",
        "env.id=Acrobot-v1",
        "hydra.run.dir=run",
        override.format(agent=agent, broken=broken),
        cache=cache_dir,
        cwd=tmp_path,
        check=False,
    )
    assert result.returncode == 2
    assert next(line for line in result.stderr.splitlines() if line.startswith("error:")).find(message) > 0
    assert agent.read_bytes() == before, "the starting agent on disk is never modified"
    assert not (tmp_path / "run" / "metrics.json").exists()


@pytest.mark.slow
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.sampled_from(
        [
            "method.steps=abc",
            "method=nope",
            "env=mars",
            "eval.episodes=-3",
            "region.expr=x[0] >",
            "stage=",
            "seed=1.5",
            "method.lrr=1",
            "agent.compile=maybe",
        ]
    )
)
def test_malformed_overrides_exit_nonzero_without_a_traceback(cache_dir, tmp_path, override):
    result = run_cli(*TINY, "hydra.run.dir=run", override, cache=cache_dir, cwd=tmp_path, check=False)
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "run" / "metrics.json").exists()


def test_a_cached_agent_whose_record_contradicts_its_name_is_refused(tmp_path, tiny_agent):
    from trl_unlearn.agents.training import PPOConfig
    from trl_unlearn.store.artefacts import agent_filename, get_agent

    ppo = PPOConfig(total_frames=4096)
    stale = tiny_agent.clone()
    stale.metadata["fingerprint"] = "trained-with-other-settings"
    save_agent(stale, tmp_path / "agents" / agent_filename("CartPole-v1", 7, ppo))
    with pytest.raises(UserError, match="was made with other settings"):
        get_agent("CartPole-v1", ppo, 7, cache_dir=tmp_path, progress=False)


def test_a_neighbourhood_that_leaves_out_part_of_the_region_is_refused(cache_dir, tmp_path):
    result = run_cli(
        *TINY,
        "method=avoid",
        "method.critic_steps=10",
        "method.evaluation_steps=10",
        "region.neighbourhood=x[0] > 1",
        "hydra.run.dir=run",
        cache=cache_dir,
        cwd=tmp_path,
        check=False,
    )
    assert result.returncode != 0
    assert "region.neighbourhood 'x[0] > 1' does not contain the region 'x[0] > 0'" in result.stderr
    assert len([line for line in result.stderr.splitlines() if line.startswith("error:")]) == 1
    assert not (tmp_path / "run" / "metrics.json").exists()


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("data.episodes=1000000000", "data.episodes must be an integer from 1 to 1,000,000"),
        ("eval.episodes=1000000000", "eval.episodes must be an integer from 2 to 100,000"),
    ],
)
def test_an_episode_count_no_run_can_finish_is_refused(override, message):
    from omegaconf import OmegaConf

    from trl_unlearn.app.config import check_config, compose

    with pytest.raises(UserError, match=message):
        check_config(OmegaConf.to_container(compose([override]), resolve=True))


def test_a_setting_of_some_swept_methods_names_the_plus_plus_that_sweeps_it(cache_dir, tmp_path):
    # Hydra composes a sweep's first config with the default method before it sweeps (hydra#2888).
    result = run_cli(
        "-m", "method=finetune,ppo_lagrangian", "method.eval_every_frames=5000", cache=cache_dir, cwd=tmp_path, check=False
    )
    line = result.stderr.strip().splitlines()[-1]
    assert result.returncode == 2 and "method.eval_every_frames is not a setting" in line
    assert "write ++method.eval_every_frames=5000" in line and not (tmp_path / "multirun").exists()
    # Not a sweep over methods: the plain line.
    plain = run_cli("method.eval_every_frames=5000", cache=cache_dir, cwd=tmp_path, check=False)
    assert plain.returncode == 2 and "++" not in plain.stderr
