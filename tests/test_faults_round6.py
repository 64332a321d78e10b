"""Faults, round six (the red team's A-F): each test failed before the fix it names, unless it says otherwise."""

import json
import os
from pathlib import Path

import pytest

from tests.conftest import TINY, TINY_BUDGET, run_cli
from tests.test_faults import one_error_line
from trl_unlearn.common.errors import UserError

QUICK = [*TINY, "progress=false"]


@pytest.fixture(scope="module")
def cartpole_agent():
    from trl_unlearn import load_shipped_agent

    return load_shipped_agent("CartPole-v1", 44)


@pytest.fixture(scope="module")
def pendulum_agent():
    from trl_unlearn import load_shipped_agent

    return load_shipped_agent("Pendulum-v1", 42)


# --- A: a folder where the run writes a file is refused, and nothing of the user's is removed -------


@pytest.mark.parametrize(
    ("name", "method"),
    [
        ("config.yaml", "paper"),
        ("job_overrides.json", "paper"),
        ("error.txt", "paper"),
        ("metrics.json", "paper"),
        ("agent.pt", "paper"),
        ("curve.png", "paper"),
        ("training.ckpt", "finetune"),
    ],
)
def test_a_folder_named_as_a_run_file_is_refused_and_kept(cache_dir, tmp_path, name, method):
    folder = tmp_path / "D" / name
    folder.mkdir(parents=True)
    (folder / "mine.txt").write_text("the user's own file")
    settings = QUICK if method == "paper" else [*TINY_BUDGET, "method.env_steps=2048"]
    result = run_cli(
        *settings, f"method={method}", "hydra.run.dir=D", cache=cache_dir, cwd=tmp_path, check=False
    )
    assert result.returncode == 2, result.stderr[-3000:]
    line = one_error_line(result)
    assert f"D/{name} is a folder, not a file this run writes" in line and "hydra.run.dir" in line
    assert (folder / "mine.txt").read_text() == "the user's own file"
    assert not (tmp_path / "D" / "metrics.json").is_file() and not (tmp_path / "D" / "agent.pt").is_file()


def test_run_refuses_a_folder_named_metrics_json_before_it_removes_anything(tmp_path):
    from trl_unlearn import compose, run

    out = tmp_path / "out"
    (out / "metrics.json").mkdir(parents=True)
    (out / "metrics.json" / "mine.txt").write_text("kept")
    (out / "curve.csv").write_text("an earlier run's curve")
    config = compose(["method=paper", f"cache_dir={tmp_path / 'cache'}"])
    with pytest.raises(UserError, match=r"metrics\.json is a folder, not a file this run writes.*output_dir"):
        run(config, out)
    assert (out / "metrics.json" / "mine.txt").read_text() == "kept"
    assert (out / "curve.csv").read_text() == "an earlier run's curve"


# --- B: Python calls that raised raw exceptions ---------------------------------------------------


@pytest.mark.parametrize(("policy_of", "env_id"), [("pendulum", "CartPole-v1"), ("cartpole", "Pendulum-v1")])
def test_evaluate_refuses_a_policy_of_another_env_in_one_line(
    cartpole_agent, pendulum_agent, policy_of, env_id
):
    from trl_unlearn import evaluate

    policy = (pendulum_agent if policy_of == "pendulum" else cartpole_agent).policy
    with pytest.raises(UserError, match=rf"the policy does not take {env_id}'s observations") as caught:
        evaluate(policy, env_id, "x[0] > 0", episodes=2)
    assert "\n" not in str(caught.value)


def test_collect_trajectories_refuses_a_policy_of_another_env(pendulum_agent, tmp_path):
    from trl_unlearn import collect_trajectories

    with pytest.raises(UserError, match=r"does not take CartPole-v1's observations"):
        collect_trajectories(
            pendulum_agent.policy, "CartPole-v1", tmp_path / "store", episodes=2, progress=False
        )
    assert list(tmp_path.iterdir()) == []


def test_online_refuses_another_envs_agent_and_a_dict_config(cartpole_agent, tmp_path):
    """Already one UserError before this round (b61ad88, e90950f): kept as a guard."""
    from trl_unlearn import OnlineConfig, collect_trajectories, online, stored_steps

    steps = stored_steps(
        collect_trajectories(cartpole_agent.policy, "CartPole-v1", tmp_path / "s", episodes=3, progress=False)
    )
    with pytest.raises(UserError, match="Pendulum-v1"):
        online(cartpole_agent, steps, "x[0] > 0", "Pendulum-v1", OnlineConfig())
    with pytest.raises(UserError, match="config"):
        online(cartpole_agent, steps, "x[0] > 0", "CartPole-v1", {"seed": 1})
    with pytest.raises(UserError, match="evaluate\\(\\) takes an Agent"):
        from trl_unlearn import evaluate

        evaluate(None, "CartPole-v1", "x[0] > 0")


def test_collect_trajectories_onto_a_file_is_refused_and_the_file_kept(cartpole_agent, tmp_path):
    from trl_unlearn import collect_trajectories

    target = tmp_path / "a_file"
    target.write_text("mine")
    with pytest.raises(UserError, match=r"a_file is a file, and collect_trajectories writes a store folder"):
        collect_trajectories(cartpole_agent.policy, "CartPole-v1", target, episodes=5, progress=False)
    assert target.read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_save_agent_to_a_folder_or_an_unwritable_place_is_one_line(cartpole_agent, tmp_path):
    from trl_unlearn import save_agent

    folder = tmp_path / "some_dir"
    folder.mkdir()
    with pytest.raises(UserError, match=r"some_dir is a folder; save_agent writes a file"):
        save_agent(cartpole_agent, folder)
    assert list(folder.iterdir()) == []
    with pytest.raises(UserError, match=r"cannot be written to /proc/x\.pt"):
        save_agent(cartpole_agent, "/proc/x.pt")


def test_run_into_an_existing_file_is_refused(tmp_path):
    from trl_unlearn import compose, run

    target = tmp_path / "a_file"
    target.write_text("mine")
    with pytest.raises(UserError, match=r"a_file is a file, and run\(\) writes a run folder there"):
        run(compose(["method=paper", f"cache_dir={tmp_path / 'cache'}"]), target)
    assert target.read_text() == "mine"


# --- C: Region's env_id and features are checked ---------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "said"),
    [
        ({"features": 5}, "features must be a mapping of names to observation indices"),
        ({"env_id": 5}, "env_id must be a Gymnasium id"),
        ({"features": {"speed": -1}}, "an observation index is a whole number"),
    ],
)
def test_region_refuses_a_features_or_env_id_of_the_wrong_kind(kwargs, said):
    from trl_unlearn import Region

    with pytest.raises(UserError, match=said):
        Region("x[0] > 0", **kwargs)


# --- D, E: env.features and expressions that can never match, refused at build time ----------------


@pytest.mark.parametrize(
    ("override", "said"),
    [
        (
            "+env.features={speed: 99}",
            "env.features gives 'speed' the index 99, beyond CartPole-v1's 4-dimensional",
        ),
        (
            "+env.features={cart_position: 2}",
            "cart_position is CartPole-v1's built-in name for x[0]",
        ),
        (
            "region.expr='x[0] > 0 then within 0 steps: x[0] < 0'",
            "'within 0 steps' at column 22 needs at least 1 step",
        ),
        ("region.expr='action == 99'", "compares the action with 99, but CartPole-v1's actions are 0 and 1"),
    ],
)
def test_features_and_expressions_that_cannot_match_are_named(cache_dir, tmp_path, override, said):
    result = run_cli(
        *QUICK, "method=paper", override, "hydra.run.dir=run", cache=cache_dir, cwd=tmp_path, check=False
    )
    assert result.returncode == 2, result.stderr[-3000:]
    line = one_error_line(result)
    assert said in line and "forget set is empty" not in line, line


def test_a_custom_feature_at_its_builtin_index_and_within_one_step_are_accepted():
    from trl_unlearn import Behaviour

    Behaviour("cart_position > 0", env_id="CartPole-v1", features={"cart_position": 0, "speed": 1})
    Behaviour("x[0] > 0 then within 1 steps: action in (0, 1)", env_id="CartPole-v1")


# --- F: the relearn audit's --budget ---------------------------------------------------------------


@pytest.fixture(scope="module")
def finished_run(cache_dir, tmp_path_factory):
    cwd = tmp_path_factory.mktemp("finished6")
    run_cli(*QUICK, "method=paper", "hydra.run.dir=run", cache=cache_dir, cwd=cwd)
    return cwd / "run"


@pytest.mark.parametrize("budget", ["-5", "0", "99999999999999999999", "many"])
def test_the_relearn_audit_refuses_a_budget_that_is_no_frame_count(cache_dir, finished_run, budget, tmp_path):
    before = json.loads((finished_run / "metrics.json").read_text())
    result = run_cli(
        "relearn", str(finished_run), "--budget", budget,
        module="trl_unlearn.check.audit", cache=cache_dir, cwd=tmp_path, check=False,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr[-3000:]
    assert f"--budget {budget} is not a number of PPO frames" in one_error_line(result)
    assert not (finished_run / "audit.json").exists()
    assert json.loads((finished_run / "metrics.json").read_text()) == before
    assert Path(finished_run).is_dir()


# --- red team round 3: raw exceptions from the Python API ------------------------------------------


@pytest.mark.parametrize(
    ("settings", "said"),
    [
        ({"lr": -1.0}, "config.lr must be"),
        ({"lr": float("nan")}, "config.lr must be"),
        ({"frames_per_batch": 0}, "config.frames_per_batch must be"),
        ({"total_frames": -5}, "config.total_frames must be"),
    ],
)
def test_train_ppo_refuses_a_config_out_of_range(cartpole_agent, settings, said):
    import copy

    from trl_unlearn.agents.training import PPOConfig, train_ppo
    from trl_unlearn.envs.vector import make_env

    agent = copy.deepcopy(cartpole_agent)
    env = make_env("CartPole-v1", 2)
    with pytest.raises(UserError, match=said):
        train_ppo(agent, env, PPOConfig(**settings), seed=0, progress=False)
    env.close()


@pytest.mark.parametrize("num_envs", [0, -1, 2.5])
def test_make_env_refuses_a_count_of_envs_that_is_no_count(num_envs):
    from trl_unlearn.envs.vector import make_env

    with pytest.raises(UserError, match="num_envs must be a positive integer"):
        make_env("CartPole-v1", num_envs)


def _two_steps():
    import torch
    from tensordict import TensorDict

    return TensorDict({"observation": torch.zeros(2, 4), "action": torch.zeros(2, dtype=torch.long)}, [2])


@pytest.mark.parametrize(
    ("steps", "in_region", "kwargs", "said"),
    [
        (None, "x[0] > 0", {}, r"^avoid takes steps as a TensorDict of stored steps, got NoneType"),
        ("two", "nan", {}, r"^in_region must be a boolean tensor \(or 0/1 integers\), got a float32 tensor"),
        ("two", "x[0] > 0", {"editable": "zeros2f"}, r"^editable must be a boolean tensor"),
        ("two", "x[0] > 0", {"editable": "zeros3b"}, r"^editable holds 3 marks for 2 stored steps"),
        ("two", "twos", {}, r"^in_region must be a boolean tensor \(or 0/1 integers\), got a int64"),
        (
            "two",
            [True, False],
            {},
            r"^in_region must be a boolean tensor of one mark per stored step, got list",
        ),
    ],
)
def test_avoid_refuses_steps_and_masks_of_the_wrong_kind(cartpole_agent, steps, in_region, kwargs, said):
    import torch

    from trl_unlearn import AvoidanceConfig, avoid

    masks = {
        "nan": torch.full((2,), float("nan")),
        "twos": torch.full((2,), 2),
        "zeros2f": torch.zeros(2),
        "zeros3b": torch.zeros(3, dtype=torch.bool),
    }
    steps = _two_steps() if steps == "two" else steps
    in_region = masks.get(in_region, in_region) if isinstance(in_region, str) else in_region
    kwargs = {k: masks[v] for k, v in kwargs.items()}
    with pytest.raises(UserError, match=said) as error:
        avoid(cartpole_agent.clone(), steps, in_region, AvoidanceConfig(), progress=False, **kwargs)
    assert "\n" not in str(error.value)


def test_avoid_reads_a_0_1_integer_mask_as_marks(cartpole_agent):
    import torch

    from trl_unlearn.methods.avoid import _checked_marks

    marks, editable = _checked_marks(
        cartpole_agent, _two_steps(), torch.tensor([0, 1]), torch.tensor([1, 1], dtype=torch.uint8)
    )
    assert marks.dtype == torch.bool and marks.tolist() == [False, True] and editable.tolist() == [True, True]


@pytest.mark.parametrize("output_dir", [5, None, b"runs"])
def test_run_refuses_an_output_dir_that_is_no_path(tmp_path, output_dir):
    from trl_unlearn import compose, run

    config = compose(["method=paper", f"cache_dir={tmp_path / 'cache'}"])
    with pytest.raises(UserError, match=r"^run\(\) takes output_dir as a str or Path, got"):
        run(config, output_dir)
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize(
    ("overrides", "said"),
    [
        (
            "method=paper",
            r"^compose\(\) takes a list of overrides, got str 'method=paper'; .*compose\(\['method=paper'\]\)",
        ),
        ([5], r"^compose\(\) takes overrides as strings, got 5 \(int\)"),
    ],
)
def test_compose_takes_a_list_of_overrides(overrides, said):
    from trl_unlearn import compose

    with pytest.raises(UserError, match=said):
        compose(overrides)


def test_collect_trajectories_into_an_unwritable_folder_is_one_line(cartpole_agent):
    from trl_unlearn import collect_trajectories

    with pytest.raises(UserError, match=r"^the store's folder /proc cannot be made or written to"):
        collect_trajectories(cartpole_agent.policy, "CartPole-v1", "/proc/xx", episodes=2, progress=False)


@pytest.mark.parametrize("metadata", [{"x": object()}, ["x"]])
def test_collect_trajectories_refuses_metadata_json_cannot_hold(cartpole_agent, tmp_path, metadata):
    from trl_unlearn import collect_trajectories

    with pytest.raises(
        UserError, match=r"^collect_trajectories( takes metadata as a dict|' metadata must hold)"
    ):
        collect_trajectories(
            cartpole_agent.policy,
            "CartPole-v1",
            tmp_path / "s",
            episodes=2,
            metadata=metadata,
            progress=False,
        )
    assert list(tmp_path.iterdir()) == []


def test_save_agent_refuses_a_fifo_and_keeps_it(cartpole_agent, tmp_path):
    import stat

    from trl_unlearn import save_agent

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(UserError, match=r"pipe is not a regular file \(a device, FIFO or socket\)"):
        save_agent(cartpole_agent, fifo)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert [p.name for p in tmp_path.iterdir()] == ["pipe"]
