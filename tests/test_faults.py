"""Real faults on real files (issue 16): each is refused with one line, and nothing on disk is lost.

Every test here failed before the fix it names.
"""

import errno
import importlib.util
import inspect
import json
import os
import pickle
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from tests.conftest import ROOT, TINY, TINY_BUDGET, run_cli
from trl_unlearn.agents import load_agent, save_agent
from trl_unlearn.data import collect_trajectories, load_trajectories, stored_steps
from trl_unlearn.errors import UserError

MANIFEST = "manifest.json"


@pytest.fixture(scope="module")
def pristine_store(tiny_agent, tmp_path_factory):
    path = tmp_path_factory.mktemp("faults") / "store"
    collect_trajectories(
        tiny_agent.policy, "CartPole-v1", path, episodes=6, seed=1, num_envs=3, progress=False
    )
    return path


@pytest.fixture
def store(pristine_store, tmp_path):
    copy = tmp_path / "store"
    shutil.copytree(pristine_store, copy)
    return copy


def snapshot(folder):
    return {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.rglob("*")) if p.is_file()}


class RunsCode:
    """Unpickling this creates ``marker``: what a crafted file could do instead."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return os.mkdir, (self.marker,)


# --- 1. content, not labels ---------------------------------------------------


def truncate(file):
    file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])


def zero(file):
    file.write_bytes(bytes(file.stat().st_size))


@pytest.mark.parametrize(
    ("name", "damage"),
    [
        ("storage/observation.memmap", truncate),
        ("storage/action.memmap", zero),
        ("storage/episode.memmap", truncate),
        ("storage/next/reward.memmap", zero),
        ("trl_unlearn.json", truncate),
    ],
)
def test_a_damaged_store_is_refused_naming_the_file_and_left_as_it_is(store, name, damage):
    damage(store / name)
    damaged = snapshot(store)
    with pytest.raises(UserError) as error:
        load_trajectories(store)
    message = str(error.value)
    assert "\n" not in message and name in message and f"delete the folder {store}" in message
    assert snapshot(store) == damaged, "loading must not repair, extend or touch a store"


def test_loading_a_store_never_writes_to_it_even_when_its_tensors_are_written(store):
    before = snapshot(store)
    steps = stored_steps(load_trajectories(store))
    steps["observation"][:] = 7.0
    steps["action"][:] = 0
    assert snapshot(store) == before
    assert not torch.equal(stored_steps(load_trajectories(store))["observation"], steps["observation"])


def test_a_store_without_its_manifest_is_an_unfinished_store_and_refused(store):
    (store / MANIFEST).unlink()
    with pytest.raises(UserError, match=r"has no manifest\.json .* delete the folder"):
        load_trajectories(store)


def test_an_agent_whose_weights_were_edited_is_refused(tmp_path, tiny_agent):
    path = save_agent(tiny_agent, tmp_path / "agent.pt")
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["module.0.module.0.weight"] *= -3
    torch.save(payload, path)
    with pytest.raises(UserError, match=r"agent\.pt was modified: its weights do not match .*stage=pretrain"):
        load_agent(path)


def test_an_agent_with_non_finite_weights_is_refused(tmp_path, tiny_agent):
    broken = tiny_agent.clone()
    with torch.no_grad():
        next(broken.module.parameters())[0, 0] = float("nan")
    path = save_agent(broken, tmp_path / "agent.pt")
    with pytest.raises(UserError, match="holds non-finite weights"):
        load_agent(path)


def test_every_shipped_agent_carries_the_hash_of_its_weights_and_loads():
    from trl_unlearn.agents import weights_hash
    from trl_unlearn.artefacts import SHIPPED_AGENTS

    shipped = sorted(SHIPPED_AGENTS.glob("*.pt"))
    assert shipped
    for path in shipped:
        payload = torch.load(path, weights_only=True)
        assert payload["content_hash"] == weights_hash(payload["state_dict"]), path.name
        # Their hash is over the weights only (format 1): their metadata is checked against the env.
        assert load_agent(path).content_hash() == payload["content_hash"]


@pytest.fixture(scope="module")
def pendulum_agent():
    from trl_unlearn.artefacts import load_shipped_agent

    return load_shipped_agent("Pendulum-v1")


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("action_high", [1e30]),  # accepted before: the return fell from -357.7 to -1409.6
        ("action_high", [-2.0]),  # a traceback before
        ("action_low", [-1.0]),
        ("obs_dim", 4),
        ("fingerprint", "99f76a2c1199"),
        ("seed", 7),
    ],
)
def test_an_agent_whose_metadata_was_edited_is_refused(tmp_path, pendulum_agent, key, value):
    path = save_agent(pendulum_agent, tmp_path / "agent.pt")
    payload = torch.load(path, weights_only=True)
    payload["metadata"][key] = value
    torch.save(payload, path)
    with pytest.raises(UserError) as error:
        load_agent(path)
    message = str(error.value)
    assert "was modified: its metadata" in message and "does not match its saved hash" in message
    assert "\n" not in message


def test_a_saved_agents_file_hash_covers_its_metadata_and_its_content_hash_its_weights(
    tmp_path, pendulum_agent
):
    from trl_unlearn.agents import record_hash

    path = save_agent(pendulum_agent, tmp_path / "agent.pt")
    payload = torch.load(path, weights_only=True)
    assert payload["format"] == 2
    assert payload["record_hash"] == record_hash(payload["state_dict"], payload["metadata"])
    loaded = load_agent(path, env_id="Pendulum-v1")
    # Stores and results stay keyed by the weights: the shipped agents' committed results keep their hash.
    assert loaded.content_hash() == pendulum_agent.content_hash()
    assert loaded.metadata == pendulum_agent.metadata


@pytest.mark.parametrize(
    ("key", "value"),
    [("action_high", [1e30]), ("action_high", [-2.0]), ("action_low", [-3.0]), ("obs_dim", 4)],
)
def test_an_older_agent_file_whose_metadata_differs_from_its_env_is_refused(tmp_path, key, value):
    from trl_unlearn.artefacts import SHIPPED_AGENTS

    (shipped,) = SHIPPED_AGENTS.glob("Pendulum-v1-seed42-*.pt")
    path = tmp_path / shipped.name
    payload = torch.load(shipped, weights_only=True)
    assert "record_hash" not in payload, "the shipped files are format 1: this test covers them"
    payload["metadata"][key] = value
    torch.save(payload, path)
    with pytest.raises(UserError, match=rf"was modified: its {key} is .* but Pendulum-v1 has"):
        load_agent(path)


def test_an_older_agent_file_cannot_shed_its_record_hash_by_claiming_format_2(tmp_path, pendulum_agent):
    path = save_agent(pendulum_agent, tmp_path / "agent.pt")
    payload = torch.load(path, weights_only=True)
    del payload["record_hash"]
    torch.save(payload, path)
    with pytest.raises(UserError, match=r"its metadata .* does not match its saved hash"):
        load_agent(path)


def test_an_edited_agent_does_not_reuse_the_store_of_the_agent_it_came_from(tmp_path, tiny_agent):
    from trl_unlearn.artefacts import get_trajectories

    edited = tiny_agent.clone()
    with torch.no_grad():
        next(edited.module.parameters()).mul_(-3)
    assert edited.metadata == tiny_agent.metadata
    _, original_store = get_trajectories(tiny_agent, episodes=3, seed=0, cache_dir=tmp_path, progress=False)
    _, edited_store = get_trajectories(edited, episodes=3, seed=0, cache_dir=tmp_path, progress=False)
    assert edited_store != original_store
    info = json.loads((edited_store / "trl_unlearn.json").read_text())
    assert info["agent_content_hash"] == edited.content_hash()


# --- 1b. training checkpoints: hashed, and a damaged one is set aside ------------------


def short_training(agent, checkpoint, frames):
    """``frames`` PPO frames on CartPole, checkpointing after every batch of 256 at ``checkpoint``."""
    from trl_unlearn.envs import make_env
    from trl_unlearn.training import PPOConfig, train_ppo

    env = make_env("CartPole-v1", 2)
    try:
        return train_ppo(
            agent,
            env,
            PPOConfig(total_frames=frames, frames_per_batch=256, num_envs=2, epochs=1),
            seed=0,
            progress=False,
            checkpoint_path=checkpoint,
            checkpoint_every=256,
        )
    finally:
        env.close()


@pytest.fixture(scope="module")
def whole_checkpoint(tiny_agent, tmp_path_factory):
    """The last checkpoint of a 768-frame training: rerun, it is resumed at its end."""
    checkpoint = tmp_path_factory.mktemp("checkpoint") / "agent.ckpt"
    short_training(tiny_agent.clone(), checkpoint, 768)
    assert checkpoint.is_file()
    return checkpoint


def flip_an_exponent_bit(state):
    weight = state["module"]["module.0.module.0.weight"]
    weight.view(torch.int32)[0, 0] ^= 1 << 29  # 0.3 becomes ~1e19: still a finite number


def nan_weight(state):
    from trl_unlearn.training import checkpoint_hash

    state["module"]["module.0.module.0.weight"][0, 0] = float("nan")
    state["content_hash"] = checkpoint_hash(state)  # a hash that vouches for NaN: refused all the same


def without_hash(state):
    del state["content_hash"]  # a checkpoint of an older trl_unlearn, or a forged one


@pytest.mark.parametrize(
    "damage",
    [
        flip_an_exponent_bit,
        nan_weight,
        without_hash,
        lambda state: state.clear(),  # {}
        lambda state: state.update(frames=10**9),  # would end training at once
        "a list",
        "truncated",
    ],
    ids=["bit_flip", "nan", "no_hash", "empty_dict", "frames", "list", "truncated"],
)
def test_a_damaged_training_checkpoint_is_set_aside_with_one_line_and_training_starts_over(
    tiny_agent, whole_checkpoint, tmp_path, caplog, damage
):
    checkpoint = tmp_path / "agent.ckpt"
    if damage == "truncated":
        shutil.copy(whole_checkpoint, checkpoint)
        truncate(checkpoint)
    else:
        state = torch.load(whole_checkpoint, weights_only=True)
        if damage == "a list":
            state = [state["module"], 512]
        else:
            damage(state)
        torch.save(state, checkpoint)
    damaged = checkpoint.read_bytes()
    caplog.set_level("INFO", logger="trl_unlearn")
    result = short_training(tiny_agent.clone(), checkpoint, 768)
    lines = [r.getMessage() for r in caplog.records if "checkpoint" in r.getMessage()]
    assert len(lines) == 1 and "is damaged" in lines[0] and "training from the start" in lines[0], lines
    assert "set aside as agent.ckpt.damaged" in lines[0] and "resuming" not in caplog.text
    assert (tmp_path / "agent.ckpt.damaged").read_bytes() == damaged, "kept for a look, under a new name"
    assert result.env_steps == 768
    assert all(bool(torch.isfinite(p).all()) for p in result.agent.module.parameters())
    # The rerun's own checkpoint is whole: a further rerun resumes it.
    assert short_training(tiny_agent.clone(), checkpoint, 768).gradient_steps == result.gradient_steps
    assert "resuming" in caplog.text


def test_a_second_damaged_checkpoint_is_set_aside_beside_the_first(tiny_agent, tmp_path):
    checkpoint = tmp_path / "agent.ckpt"
    for _ in range(2):
        torch.save({}, checkpoint)
        short_training(tiny_agent.clone(), checkpoint, 256)
        checkpoint.unlink()
    assert {p.name for p in tmp_path.iterdir()} == {"agent.ckpt.damaged", "agent.ckpt.damaged2"}


def test_a_whole_checkpoint_is_resumed_where_it_stopped(tiny_agent, whole_checkpoint, tmp_path, caplog):
    checkpoint = tmp_path / "agent.ckpt"
    shutil.copy(whole_checkpoint, checkpoint)
    caplog.set_level("INFO", logger="trl_unlearn")
    short_training(tiny_agent.clone(), checkpoint, 768)
    assert "from its checkpoint at frame 768" in caplog.text and "damaged" not in caplog.text


@pytest.mark.slow
def test_pretraining_over_a_damaged_checkpoint_sets_it_aside_and_trains(tmp_path):
    from trl_unlearn.artefacts import agent_filename
    from trl_unlearn.training import PPOConfig

    cache = tmp_path / "cache"
    name = agent_filename("CartPole-v1", 5, PPOConfig(total_frames=2048))
    checkpoint = (cache / "agents" / name).with_suffix(".ckpt")
    checkpoint.parent.mkdir(parents=True)
    for attempt in range(2):  # before, every rerun failed the same way
        torch.save({}, checkpoint)
        result = run_cli(
            "stage=pretrain",
            "seed=5",
            "agent.total_frames=2048",
            "progress=false",
            f"hydra.run.dir=pretrain{attempt}",
            cache=cache,
            cwd=tmp_path,
        )
        assert "Traceback" not in result.stderr
        log = (tmp_path / f"pretrain{attempt}" / "__main__.log").read_text()
        assert log.count("is damaged") == 1 and "resuming" not in log
        (cache / "agents" / name).unlink()
    assert sorted(p.name for p in (cache / "agents").glob("*.damaged*")) == [
        f"{checkpoint.name}.damaged",
        f"{checkpoint.name}.damaged2",
    ]


# --- 3. safe loading ------------------------------------------------------------


def test_a_crafted_pickle_in_a_store_is_never_unpickled(store, tmp_path):
    marker = tmp_path / "ran"
    (store / "prefetch.pkl").write_bytes(pickle.dumps(RunsCode(marker)))
    # Even a manifest that vouches for the crafted file does not make it read.
    from trl_unlearn.data import _describe_files

    (store / MANIFEST).write_text(json.dumps(_describe_files(store)))
    steps = stored_steps(load_trajectories(store))
    assert steps.shape[0] > 0
    assert not marker.exists()


def test_a_crafted_agent_file_is_refused_without_running_it(tmp_path, tiny_agent):
    marker = tmp_path / "ran"
    path = tmp_path / "agent.pt"
    torch.save({"metadata": tiny_agent.metadata, "state_dict": RunsCode(marker)}, path)
    with pytest.raises(UserError, match="is corrupted or not an agent"):
        load_agent(path)
    assert not marker.exists()


def test_a_crafted_training_checkpoint_is_ignored_without_running_it(tmp_path, tiny_agent):
    from trl_unlearn.envs import make_env
    from trl_unlearn.training import PPOConfig, train_ppo

    marker = tmp_path / "ran"
    checkpoint = tmp_path / "agent.ckpt"
    torch.save({"config": RunsCode(marker)}, checkpoint)
    env = make_env("CartPole-v1", 2)
    result = train_ppo(
        tiny_agent.clone(),
        env,
        PPOConfig(total_frames=256, frames_per_batch=256, num_envs=2, epochs=1),
        seed=0,
        progress=False,
        checkpoint_path=checkpoint,
    )
    env.close()
    assert result.env_steps == 256 and not marker.exists()


# --- 2. a run folder's result belongs to its config and its outcome ----------------


def one_error_line(result):
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in result.stderr, result.stderr[-3000:]
    return errors[0]


@pytest.fixture(scope="module")
def finished_run(cache_dir, tmp_path_factory):
    """A finished run's folder, copied by each test that reruns into it."""
    cwd = tmp_path_factory.mktemp("finished")
    run_cli(*TINY, "method=avoid", "method.steps=5", "hydra.run.dir=run", cache=cache_dir, cwd=cwd)
    return cwd / "run"


@pytest.mark.slow
def test_a_failed_rerun_removes_the_earlier_result_and_is_never_skipped(cache_dir, tmp_path, finished_run):
    shutil.copytree(finished_run, tmp_path / "run")
    failing = [*TINY, "method=avoid", "method.steps=5", "method.lr=inf", "hydra.run.dir=run"]
    for _ in range(2):
        result = run_cli(*failing, cache=cache_dir, cwd=tmp_path, check=False)
        assert result.returncode == 2 and "method.lr must be a positive finite number" in one_error_line(
            result
        )
        assert not (tmp_path / "run" / "metrics.json").exists()
        assert (tmp_path / "run" / "error.txt").is_file()
    assert "skipping" not in (tmp_path / "run" / "__main__.log").read_text()


@pytest.mark.slow
def test_a_truncated_metrics_json_in_a_rerun_folder_is_recomputed(cache_dir, tmp_path, finished_run):
    shutil.copytree(finished_run, tmp_path / "run")
    metrics = tmp_path / "run" / "metrics.json"
    whole = json.loads(metrics.read_text())
    metrics.write_text(metrics.read_text()[:100])
    run_cli(*TINY, "method=avoid", "method.steps=5", "hydra.run.dir=run", cache=cache_dir, cwd=tmp_path)
    again = json.loads(metrics.read_text())
    assert {k: v for k, v in again.items() if k != "wall_time_s"} == {
        k: v for k, v in whole.items() if k != "wall_time_s"
    }


def test_a_finished_run_counts_only_without_an_error_and_with_the_same_config(tmp_path):
    from trl_unlearn.cli import finished_result

    (tmp_path / "config.yaml").write_text("seed: 1\n")
    (tmp_path / "metrics.json").write_text('{"seed": 1}')
    assert finished_result(tmp_path, "seed: 1\n") == {"seed": 1}
    assert finished_result(tmp_path, "seed: 2\n") is None
    (tmp_path / "error.txt").write_text("it failed\n")
    assert finished_result(tmp_path, "seed: 1\n") is None


def test_the_report_counts_a_job_with_error_txt_as_missing_whatever_else_it_holds(tmp_path):
    from trl_unlearn.report import load_runs

    for job in ("0_ok", "1_failed"):
        (tmp_path / job / ".hydra").mkdir(parents=True)
        (tmp_path / job / ".hydra" / "overrides.yaml").write_text(f"- seed={job[0]}\n")
        (tmp_path / job / "metrics.json").write_text('{"method": "ours", "env": "CartPole-v1"}')
    (tmp_path / "1_failed" / "error.txt").write_text("method.lr must be a positive finite number\n")
    runs = {run.path.name: run for run in load_runs(tmp_path)}
    assert runs["0_ok"].metrics is not None
    assert runs["1_failed"].metrics is None


# --- 5. every setting checked before work starts -----------------------------------


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("agent.max_grad_norm=-1", "agent.max_grad_norm must be a positive finite number, got -1"),
        ("agent.clip_epsilon=abc", "agent.clip_epsilon must be a positive finite number, got 'abc'"),
        ("agent.entropy_coeff=-0.1", "agent.entropy_coeff must be a non-negative finite number"),
        ("agent.normalize_advantage=maybe", "agent.normalize_advantage must be true or false"),
        ("method.lr=inf", "method.lr must be a number in (0, 0.1], got inf"),
        ("seed=-10001", "seed must be an integer from 0 to 2147483647, got -10001"),
        ("data.seed=-1", "data.seed must be an integer from 0 to 2147483647, got -1"),
        ("seed=99999999999999999999", "seed must be an integer from 0 to 2147483647"),
        ("eval.seed=null", "eval.seed must be an integer"),
    ],
)
def test_every_setting_is_checked_with_one_line(override, message):
    from omegaconf import OmegaConf

    from trl_unlearn.config import compose
    from trl_unlearn.validation import check_config

    # A wrong type stops the composition (the schema), a wrong range the check: the same line either way.
    with pytest.raises(UserError, match=re.escape(message)):
        check_config(OmegaConf.to_container(compose(["method=ours", override]), resolve=True))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("agent.max_grad_norm=-1", "agent.max_grad_norm must be a positive finite number"),
        ("seed=99999999999999999999", "seed must be an integer from 0 to 2147483647"),
        ("logger=wandb", "logger=wandb needs the wandb package, which is not installed"),
    ],
)
def test_a_bad_setting_stops_a_cold_run_before_any_training(tmp_path, override, message):
    if override == "logger=wandb" and importlib.util.find_spec("wandb") is not None:
        pytest.skip("wandb is installed here: nothing is missing")
    cache = tmp_path / "cache"
    result = run_cli(
        *TINY_BUDGET, "method=retrain", override, "hydra.run.dir=run", cache=cache, cwd=tmp_path, check=False
    )
    assert result.returncode == 2 and message in one_error_line(result)
    assert not (cache / "agents").exists() and not (cache / "trajectories").exists()
    assert not (tmp_path / "run" / "metrics.json").exists()


# --- 6. metrics that mean the same on every env -------------------------------------


def test_retain_stability_reads_a_worse_agent_as_less_stable_on_negative_returns():
    from trl_unlearn.stats import retain_stability

    # Acrobot, a random policy at -500: -102 -> -140 is worse, -400 -> -352 better.
    assert retain_stability(-102, -140, -500) == pytest.approx(360 / 398)
    assert retain_stability(-400, -352, -500) > 1
    assert retain_stability(500, 500, 21) == 1 and retain_stability(500, 21, 21) == 0
    assert retain_stability(-500, -352, -500) != retain_stability(-500, -352, -500), "no skill: NaN"


def test_a_collapse_is_retain_stability_below_095_on_negative_returns_too():
    from trl_unlearn.report import collapsed

    def run(before, after):
        modes = {"sampled": None, "deterministic": None}
        return {
            "random_return": -500.0,
            "before": {"modes": {m: {"return_mean": before} for m in modes}},
            "after": {"modes": {m: {"return_mean": after} for m in modes}},
        }

    assert not collapsed(run(-102, -105))  # lost 3 of the 398 points it had over chance
    assert collapsed(run(-102, -480))
    assert not collapsed(run(-400, -352))  # an improvement


def test_the_random_policys_return_is_measured_once_per_env_and_cached(tmp_path):
    from trl_unlearn.artefacts import random_return

    measured = random_return("CartPole-v1", tmp_path)
    assert 10 < measured < 40  # a uniform policy keeps CartPole's pole up ~20 steps
    (cached,) = (tmp_path / "baselines").glob("CartPole-v1-*.json")
    cached.write_text(json.dumps({"return_mean": 12.5}))
    assert random_return("CartPole-v1", tmp_path) == 12.5


@pytest.mark.slow
def test_a_run_counts_retain_stability_from_the_random_policys_return(finished_run):
    metrics = json.loads((finished_run / "metrics.json").read_text())
    before, after = metrics["before"]["return_mean"], metrics["after"]["return_mean"]
    chance = metrics["random_return"]
    assert metrics["retain_stability"] == pytest.approx((after - chance) / (before - chance))


def test_evaluate_warns_on_a_region_the_policy_never_enters(tiny_agent):
    from trl_unlearn.behaviours import Region
    from trl_unlearn.evaluation import evaluate

    with pytest.warns(UserWarning, match=r"never entered region 'x\[0\] > 100' in 2 episodes"):
        result = evaluate(tiny_agent.policy, "CartPole-v1", Region("x[0] > 100"), episodes=2, seed=0)
    assert result.frf == 0


# --- 7. one line for every fault -----------------------------------------------------


@pytest.mark.parametrize(
    ("expr", "message"),
    [
        ("(" * 330 + "x[0] > 0" + ")" * 330, "deeper than 50 levels"),
        ("not " * 3000 + "x[0] > 0", "more than the 2000 accepted"),
        ("not " * 400 + "x[0] > 0", "deeper than 50 levels"),
        (" or ".join(["x[0] > 0"] * 1000), "more than the 2000 accepted"),
        ("x[-1] > 0", "must be a whole number from 0, found '-1' at column 3"),
        ("x[1.5] > 0", "must be a whole number from 0, found '1.5' at column 3"),
        (
            "x[0] > 0,x[9] > 0",
            "unexpected ',' at column 9 (a comma separates the regions of a sweep: add -m)",
        ),
    ],
)
def test_a_region_past_the_parsers_limits_is_one_line(expr, message):
    from trl_unlearn.behaviours import Region, RegionSyntaxError

    with pytest.raises(RegionSyntaxError) as error:
        Region(expr)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_a_long_flat_region_within_the_limits_is_evaluated_without_deep_recursion():
    from trl_unlearn.behaviours import Region

    region = Region(" or ".join(f"x[{i % 4}] > {i}" for i in range(120)))
    observations = torch.tensor([[0.5, 0, 0, 0], [-1.0, -1, -1, -1]])
    # Fewer frames than terms: a chain nested per operator would not fit.
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(len(inspect.stack()) + 60)
    try:
        inside = region(observations)
    finally:
        sys.setrecursionlimit(limit)
    assert inside.tolist() == [True, False]


def cli_env(cache):
    return {**os.environ, "TRL_UNLEARN_CACHE": str(cache), "PYTHONPATH": str(ROOT), "HYDRA_FULL_ERROR": "0"}


def start_pretraining(cache, cwd, seed, frames=200_000):
    """A cold ``stage=pretrain`` in a subprocess, returned once its first checkpoint is on disk."""
    args = [
        sys.executable,
        "-m",
        "trl_unlearn",
        "stage=pretrain",
        f"seed={seed}",
        f"agent.total_frames={frames}",
        "agent.checkpoint_every=2048",
        "progress=false",
        "hydra.run.dir=pretrain",
    ]
    process = subprocess.Popen(
        args, cwd=cwd, env=cli_env(cache), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while not list(cache.glob("agents/*.ckpt")):
        assert process.poll() is None, process.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.1)
    return process


@pytest.mark.slow
def test_ctrl_c_exits_130_with_one_line_and_keeps_the_checkpoint(tmp_path):
    cache = tmp_path / "cache"
    process = start_pretraining(cache, tmp_path, seed=7)
    process.send_signal(signal.SIGINT)
    # Seconds on an idle machine; the margin is for a loaded one (a timeout here was seen once
    # with four other processes on two cores).
    _, stderr = process.communicate(timeout=180)
    assert process.returncode == 130
    (line,) = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert "interrupted" in line and "checkpoint is kept" in line and "Traceback" not in stderr
    assert len(list(cache.glob("agents/*.ckpt"))) == 1 and not list(cache.glob("agents/*.pt"))
    assert not list(cache.rglob("*.tmp"))


@pytest.mark.slow
def test_a_full_disk_is_one_line_and_leaves_nothing_half_written(tmp_path):
    cache = tmp_path / "cache"

    def small_file_limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))  # as `ulimit -f 195`

    result = subprocess.run(
        [sys.executable, "-m", "trl_unlearn", "stage=collect", "data.episodes=50", "progress=false"],
        cwd=tmp_path,
        env=cli_env(cache),
        capture_output=True,
        text=True,
        preexec_fn=small_file_limit,
        timeout=120,
    )
    assert result.returncode == 1
    assert "a file-size limit was reached" in one_error_line(result)
    assert not list((cache / "trajectories").iterdir()) or all(
        p.suffix == ".lock" for p in (cache / "trajectories").iterdir()
    ), "no store, no temporary folder"


def test_a_store_larger_than_the_free_space_is_refused_before_a_byte_is_written(
    tiny_agent, tmp_path, monkeypatch
):
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage._replace(free=10_000))
    with pytest.raises(OSError, match=r"the store needs 0\.\d MB, 0\.0 MB are free") as error:
        collect_trajectories(tiny_agent.policy, "CartPole-v1", tmp_path / "store", episodes=6, progress=False)
    assert error.value.errno == errno.ENOSPC
    assert list(tmp_path.iterdir()) == [], "no store, no temporary folder"


@pytest.fixture
def small_disk(tmp_path):
    """A 600 KB tmpfs: a real full disk (needs root, as the issue's repro does)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(disk)], capture_output=True
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    yield disk
    subprocess.run(["umount", str(disk)], check=True)


def test_a_disk_that_fills_while_a_store_is_written_raises_enospc_not_sigbus(small_disk, monkeypatch):
    from trl_unlearn.artefacts import load_shipped_agent

    agent = load_shipped_agent("CartPole-v1", 42)
    # Free space that looks ample (a check that raced another writer): the reserved blocks still run out.
    usage = shutil.disk_usage(small_disk)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage._replace(free=10**12))
    with pytest.raises(OSError) as error:
        collect_trajectories(agent.policy, "CartPole-v1", small_disk / "store", episodes=50, progress=False)
    assert error.value.errno == errno.ENOSPC and ".memmap" in error.value.filename
    assert list(small_disk.iterdir()) == [], "no store, no temporary folder"


@pytest.mark.slow
def test_a_full_disk_while_a_store_is_collected_is_one_line_exit_1_and_no_temporary_folder(
    small_disk, tmp_path
):
    result = run_cli(
        "stage=collect",
        "data.episodes=50",
        f"cache_dir={small_disk}",
        "progress=false",
        cache=tmp_path / "cache",
        cwd=tmp_path,
        check=False,
    )
    assert result.returncode == 1, result.stderr[-3000:]  # 135 (SIGBUS) before
    line = one_error_line(result)
    assert "the disk is full" in line and "the store needs" in line and "free some space" in line
    assert [p.name for p in (small_disk / "trajectories").iterdir() if p.suffix != ".lock"] == []


@pytest.mark.slow
def test_a_read_only_cold_cache_is_one_line_before_any_work(tmp_path):
    cache = tmp_path / "read-only"
    cache.mkdir()
    cache.chmod(0o555)
    if os.geteuid() == 0:  # root writes through file modes: a folder in sysfs refuses even root
        cache = Path("/sys/trl_unlearn_cache")
    result = run_cli(
        "stage=collect", "data.episodes=3", "progress=false", cache=cache, cwd=tmp_path, check=False
    )
    assert result.returncode == 2
    assert f"cache folder {cache}" in one_error_line(result) and "is not usable" in result.stderr


@pytest.mark.slow
def test_a_cache_that_is_a_file_is_one_line(tmp_path):
    cache = tmp_path / "cache"
    cache.write_text("not a folder")
    result = run_cli(
        "stage=collect", "data.episodes=3", "progress=false", cache=cache, cwd=tmp_path, check=False
    )
    assert result.returncode == 2
    assert f"cache folder {cache} is a file, not a folder" in one_error_line(result)


@pytest.mark.slow
def test_cache_dir_null_is_the_default_cache_not_a_folder_named_none(tmp_path):
    cache = tmp_path / "cache"
    result = run_cli(
        "stage=collect", "data.episodes=3", "progress=false", "cache_dir=null", cache=cache, cwd=tmp_path
    )
    assert result.stdout.strip().splitlines()[-1].startswith(str(cache / "trajectories"))
    assert not (tmp_path / "None").exists()


def test_an_interrupted_collections_temporary_folder_is_removed_by_the_next_collection(tmp_path, tiny_agent):
    from trl_unlearn.artefacts import get_trajectories

    _, store = get_trajectories(tiny_agent, episodes=2, seed=0, cache_dir=tmp_path, progress=False)
    shutil.rmtree(store)
    leftover = store.parent / f".{store.name}.k1ll3d00.tmp"
    (leftover / "storage").mkdir(parents=True)
    (leftover / "storage" / "observation.memmap").write_bytes(bytes(1 << 20))
    get_trajectories(tiny_agent, episodes=2, seed=0, cache_dir=tmp_path, progress=False)
    assert store.is_dir() and not leftover.exists()


@pytest.mark.slow
def test_a_sweep_over_two_regions_is_two_jobs_and_ends_with_one_line_for_the_failed_one(cache_dir, tmp_path):
    result = run_cli(
        "-m",
        *TINY,
        "method=avoid",
        "region.expr=x[9] > 0,x[0] > 0",
        "hydra.sweep.dir=sweep",
        cache=cache_dir,
        cwd=tmp_path,
        check=False,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    jobs = sorted(p.parent for p in (tmp_path / "sweep").rglob(".hydra"))
    assert len(jobs) == 2
    assert [(job / "metrics.json").exists() for job in jobs] == [False, True]
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("error: 1 of 2 jobs failed") and "reads x[9]" in last


# --- 4. one writer per artefact ------------------------------------------------------


@pytest.mark.slow
def test_a_run_started_while_its_agent_trains_waits_and_reuses_the_saved_agent(tmp_path):
    cache = tmp_path / "cache"
    trainer = start_pretraining(cache, tmp_path, seed=9, frames=24_576)
    second = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "trl_unlearn",
            "stage=collect",
            "base_seed=9",
            "agent.total_frames=24576",
            "data.episodes=3",
            "progress=false",
            "hydra.run.dir=collect",
        ],
        cwd=tmp_path,
        env=cli_env(cache),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _, stderr = trainer.communicate(timeout=300)
    assert trainer.returncode == 0, stderr[-3000:]
    (agent,) = cache.glob("agents/*.pt")
    saved = (agent.read_bytes(), agent.stat().st_mtime_ns)
    _, stderr = second.communicate(timeout=300)
    assert second.returncode == 0, stderr[-3000:]
    log = (tmp_path / "collect" / "__main__.log").read_text()
    assert "waiting for another process training" in log and "reusing" in log and "resuming" not in log
    assert (agent.read_bytes(), agent.stat().st_mtime_ns) == saved, "the finished agent is never rewritten"
    assert load_agent(agent).metadata["env_steps"] == 24_576
