"""Real faults on real files (issues 16 and 38): each is refused with one line, and nothing on disk is lost.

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

import numpy as np
import pytest
import torch

from tests.conftest import ROOT, TINY, TINY_BUDGET, run_cli
from trl_unlearn.agents.agent import load_agent, make_continuous_agent, save_agent
from trl_unlearn.common.errors import UserError
from trl_unlearn.store.trajectories import collect_trajectories, load_trajectories, stored_steps

MANIFEST = "manifest.json"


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
    with pytest.raises(
        UserError, match=r"agent\.pt was modified: its weights do not match .*delete the file and rerun"
    ):
        load_agent(path)


def test_an_agent_with_non_finite_weights_is_refused(tmp_path, tiny_agent):
    broken = tiny_agent.clone()
    with torch.no_grad():
        next(broken.module.parameters())[0, 0] = float("nan")
    path = save_agent(broken, tmp_path / "agent.pt")
    with pytest.raises(UserError, match="holds non-finite weights"):
        load_agent(path)


def test_every_shipped_agent_carries_the_hash_of_its_weights_and_loads():
    from trl_unlearn.agents.agent import weights_hash
    from trl_unlearn.store.artefacts import SHIPPED_AGENTS

    shipped = sorted(SHIPPED_AGENTS.glob("*.pt"))
    assert shipped
    for path in shipped:
        payload = torch.load(path, weights_only=True)
        assert payload["content_hash"] == weights_hash(payload["state_dict"]), path.name
        # Their hash is over the weights only (format 1): their metadata is checked against the env.
        assert load_agent(path).content_hash() == payload["content_hash"]


@pytest.fixture(scope="module")
def pendulum_agent():
    from trl_unlearn.store.artefacts import load_shipped_agent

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
    from trl_unlearn.agents.agent import record_hash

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
    from trl_unlearn.store.artefacts import SHIPPED_AGENTS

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
    from trl_unlearn.store.artefacts import get_trajectories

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


def short_training(agent, checkpoint, frames, **kwargs):
    """``frames`` PPO frames on CartPole, checkpointing after every batch of 256 at ``checkpoint``
    (``kwargs``: more of ``train_ppo``'s, such as ``on_batch``)."""
    from trl_unlearn.agents.training import PPOConfig, train_ppo
    from trl_unlearn.envs.vector import make_env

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
            **kwargs,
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
    from trl_unlearn.agents.training import checkpoint_hash

    state["module"]["module.0.module.0.weight"][0, 0] = float("nan")
    state["content_hash"] = checkpoint_hash(state)  # a hash that vouches for NaN: refused all the same


def without_hash(state):
    del state["content_hash"]  # a checkpoint of an older trl_unlearn, or a forged one


def rehashed(change):
    """A damage written in before the hash was made again: the hash vouches for it, the values do not."""

    def damage(state):
        from trl_unlearn.agents.training import checkpoint_hash

        change(state)
        state["content_hash"] = checkpoint_hash(state)

    return damage


def nan_moments(state):
    for moments in state["optimizer"]["state"].values():
        moments["exp_avg"].fill_(float("nan"))


def huge_step_size(state):
    state["optimizer"]["param_groups"][0]["lr"] = 1e308


def negative_second_moments(state):
    for moments in state["optimizer"]["state"].values():
        moments["exp_avg_sq"].fill_(-1.0)


def fractional_steps(state):
    for moments in state["optimizer"]["state"].values():
        moments["step"].fill_(2240.5)


def another_eps(state):
    state["optimizer"]["param_groups"][0]["eps"] = -1.0


def overflowing_weights(state):
    for tensor in state["module"].values():
        if tensor.dim() == 2:
            tensor.fill_(3e38)


@pytest.mark.parametrize(
    "damage",
    [
        flip_an_exponent_bit,
        nan_weight,
        without_hash,
        lambda state: state.clear(),  # {}
        lambda state: state.update(frames=10**9),  # would end training at once
        rehashed(nan_moments),
        rehashed(huge_step_size),
        rehashed(lambda state: state.update(frames=-(10**6))),
        rehashed(negative_second_moments),
        rehashed(another_eps),
        rehashed(overflowing_weights),
        rehashed(fractional_steps),
        "a list",
        "truncated",
    ],
    ids=[
        "bit_flip",
        "nan",
        "no_hash",
        "empty_dict",
        "frames",
        "nan_moments",
        "lr",
        "negative_frames",
        "negative_squares",
        "eps",
        "overflow",
        "fractional_steps",
        "list",
        "truncated",
    ],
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
    from trl_unlearn.agents.training import PPOConfig
    from trl_unlearn.store.artefacts import agent_filename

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
    from trl_unlearn.store.trajectories import _describe_files

    (store / MANIFEST).write_text(json.dumps(_describe_files(store)))
    steps = stored_steps(load_trajectories(store))
    assert steps.shape[0] > 0
    assert not marker.exists()


def test_a_crafted_agent_file_is_refused_without_running_it(tmp_path, tiny_agent):
    marker = tmp_path / "ran"
    path = tmp_path / "agent.pt"
    torch.save({"metadata": tiny_agent.metadata, "state_dict": RunsCode(marker)}, path)
    with pytest.raises(UserError, match="is not an agent file saved by trl_unlearn, or is damaged"):
        load_agent(path)
    assert not marker.exists()


def test_a_crafted_training_checkpoint_is_ignored_without_running_it(tmp_path, tiny_agent):
    from trl_unlearn.agents.training import PPOConfig, train_ppo
    from trl_unlearn.envs.vector import make_env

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
    run_cli(*TINY, "method=paper", "hydra.run.dir=run", cache=cache_dir, cwd=cwd)
    return cwd / "run"


@pytest.mark.slow
def test_a_failed_rerun_removes_the_earlier_result_and_is_never_skipped(cache_dir, tmp_path, finished_run):
    shutil.copytree(finished_run, tmp_path / "run")
    from trl_unlearn.app.pipeline import RUN_OUTPUTS

    left = {name for name in RUN_OUTPUTS if (tmp_path / "run" / name).exists()}
    assert {"metrics.json", "agent.pt", "curve.csv", "curve.png"} <= left
    failing = [*TINY, "method=paper", "method.lr=inf", "hydra.run.dir=run"]
    for _ in range(2):
        result = run_cli(*failing, cache=cache_dir, cwd=tmp_path, check=False)
        assert result.returncode == 2 and "method.lr must be a positive finite number" in one_error_line(
            result
        )
        # Not metrics.json alone: the earlier run's agent, curve and figures are gone too.
        assert [name for name in RUN_OUTPUTS if (tmp_path / "run" / name).exists()] == []
        assert (tmp_path / "run" / "error.txt").is_file()
    assert "skipping" not in (tmp_path / "run" / "__main__.log").read_text()


@pytest.mark.slow
def test_a_truncated_metrics_json_in_a_rerun_folder_is_recomputed(cache_dir, tmp_path, finished_run):
    shutil.copytree(finished_run, tmp_path / "run")
    metrics = tmp_path / "run" / "metrics.json"
    whole = json.loads(metrics.read_text())
    metrics.write_text(metrics.read_text()[:100])
    run_cli(*TINY, "method=paper", "hydra.run.dir=run", cache=cache_dir, cwd=tmp_path)
    again = json.loads(metrics.read_text())
    timing = ("wall_time_s", "record_hash")  # the hash covers the wall time too
    assert {k: v for k, v in again.items() if k not in timing} == {
        k: v for k, v in whole.items() if k not in timing
    }


def test_a_finished_run_counts_only_with_the_same_config_agent_and_store_and_no_error(tmp_path, store):
    from trl_unlearn.app.cli import finished_result
    from trl_unlearn.store.artefacts import record_hash
    from trl_unlearn.store.trajectories import store_hash

    run, agent = tmp_path / "run", "a" * 64
    run.mkdir()
    metrics = valid_metrics()  # what the summary and the report read: a stub is no finished run
    metrics |= {"seed": 1, "agent": {**metrics["agent"], "content_hash": agent}, "data": {"path": str(store)}}
    metrics["data"]["content_hash"] = store_hash(store)
    metrics["record_hash"] = record_hash(metrics)
    (run / "config.yaml").write_text("seed: 1\n")
    (run / "metrics.json").write_text(json.dumps(metrics))
    (run / "agent.pt").write_bytes(b"the agent handed back")
    assert finished_result(run, "seed: 1\n", agent) == metrics
    # A number edited by hand: the record's hash no longer holds, so the run is run again.
    edited = metrics | {"after": {**metrics["after"], "frf": 0.001}}
    (run / "metrics.json").write_text(json.dumps(edited))
    assert finished_result(run, "seed: 1\n", agent) is None
    (run / "metrics.json").write_text(json.dumps(metrics))
    assert finished_result(run, "seed: 2\n", agent) is None
    # Another file behind agent.path, or no agent yet: not this run.
    assert finished_result(run, "seed: 1\n", "b" * 64) is None
    assert finished_result(run, "seed: 1\n", None) is None
    # Another store behind data.path (a valid one), or the same one damaged.
    (store / "storage" / "action.memmap").write_bytes(
        bytes((store / "storage" / "action.memmap").stat().st_size)
    )
    assert finished_result(run, "seed: 1\n", agent) is None
    from trl_unlearn.store.trajectories import _describe_files

    (store / MANIFEST).write_text(json.dumps(_describe_files(store)))
    assert finished_result(run, "seed: 1\n", agent) is None
    rehashed_store = metrics | {"data": {**metrics["data"], "content_hash": store_hash(store)}}
    (run / "metrics.json").write_text(
        json.dumps(rehashed_store | {"record_hash": record_hash(rehashed_store)})
    )
    assert finished_result(run, "seed: 1\n", agent) is not None
    (run / "error.txt").write_text("it failed\n")
    assert finished_result(run, "seed: 1\n", agent) is None


def test_a_run_clears_every_output_it_writes_before_it_starts_and_another_configs_checkpoint(tmp_path):
    from trl_unlearn.app.cli import forget_result
    from trl_unlearn.app.pipeline import RUN_OUTPUTS

    def earlier_run():
        for name in RUN_OUTPUTS:
            (tmp_path / name).mkdir() if name == "logs" else (tmp_path / name).write_text("old")
        for name in ("error.txt", "config.yaml", "training.ckpt", ".agent.pt.x1y2.tmp", "job_overrides.json"):
            (tmp_path / name).write_text("seed: 1\n")
        (tmp_path / ".hydra").mkdir(exist_ok=True)

    earlier_run()
    forget_result(tmp_path, "seed: 1\n")  # a rerun of the same config: its checkpoint is resumed
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hydra", "config.yaml", "training.ckpt"]
    earlier_run()
    forget_result(tmp_path, "seed: 2\n")
    assert [p.name for p in tmp_path.iterdir()] == [".hydra"]


def interactive():
    """A child as a terminal starts it: Ctrl-C not ignored (a shell's `cmd &` or a CI runner may pass
    SIGINT down ignored, and a process started that way keeps ignoring it, by design)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def cli_process(*overrides, cache, cwd):
    return subprocess.Popen(
        [sys.executable, "-m", "trl_unlearn", *overrides],
        cwd=cwd,
        env=cli_env(cache),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=interactive,
    )


@pytest.mark.slow
def test_a_second_run_into_a_busy_run_folder_waits_for_the_first_and_keeps_only_its_own_result(
    cache_dir, tmp_path, finished_run
):
    from filelock import FileLock

    from trl_unlearn.store.artefacts import RUN_FOLDER_LOCK

    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    first = (run / "metrics.json").read_bytes()
    holder = FileLock(run / RUN_FOLDER_LOCK)
    holder.acquire()  # as the first run holds it for its whole length
    try:
        second = cli_process(
            *TINY,
            "method=paper",
            "seed=3",
            "hydra.run.dir=run",
            cache=cache_dir,
            cwd=tmp_path,
        )
        deadline = time.monotonic() + 120
        while "waiting for another run writing into" not in (run / "__main__.log").read_text():
            assert second.poll() is None, second.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "the second run did not wait"
            time.sleep(0.2)
        time.sleep(1)
        assert (run / "metrics.json").read_bytes() == first, "nothing touched while the folder is held"
        assert second.poll() is None
    finally:
        holder.release()
    _, stderr = second.communicate(timeout=300)
    assert second.returncode == 0, stderr[-3000:]
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["seed"] == 3 and "seed: 3" in (run / "config.yaml").read_text()
    assert "seed=3" in json.loads((run / "job_overrides.json").read_text())["overrides"]


@pytest.mark.slow
def test_a_rerun_with_another_agent_behind_agent_path_is_run_again_not_skipped(
    cache_dir, tmp_path, finished_run
):
    # The tiny agent the finished run read (the session's cache may hold others by now).
    cached = Path(json.loads((finished_run / "metrics.json").read_text())["agent"]["path"])
    given = tmp_path / "given.pt"
    shutil.copy(cached, given)
    args = [*TINY, "method=paper", f"agent.path={given}", "hydra.run.dir=run"]
    run_cli(*args, cache=cache_dir, cwd=tmp_path)
    first = json.loads((tmp_path / "run" / "metrics.json").read_text())
    edited = load_agent(given)
    with torch.no_grad():
        next(edited.module.parameters()).mul_(-1)
    save_agent(edited, given)
    run_cli(*args, cache=cache_dir, cwd=tmp_path)
    again = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert "skipping" not in (tmp_path / "run" / "__main__.log").read_text()
    assert again["agent"]["content_hash"] == edited.content_hash() != first["agent"]["content_hash"]
    run_cli(*args, cache=cache_dir, cwd=tmp_path)  # nothing changed now: skipped
    assert "skipping" in (tmp_path / "run" / "__main__.log").read_text()


def valid_metrics():
    """The least a run's metrics.json holds that the report reads."""
    result = {"frf": 0.5, "return_mean": 100.0, "obs_mean": [0.1, 0.0, 0.0, 0.0]}
    result["modes"] = {mode: dict(result) for mode in ("sampled", "deterministic")}
    return {
        "env": "CartPole-v1",
        "region": "x[0] > 0",
        "method": "avoid",
        "seed": 0,
        "base_seed": 42,
        "gradient_steps": 10,
        "env_steps": 0,
        "wall_time_s": 1.0,
        "retain_stability": 1.0,
        "agent": {"fingerprint": "99f76a2c1199", "label": "42"},
        "before": result,
        "after": json.loads(json.dumps(result)),
    }


def without_modes(metrics):
    del metrics["before"]["modes"]
    return metrics


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ("[]", "it holds list [], not an object"),
        ("{}", "env is not a string"),
        ('{"env": 1}', "env is not a string (got 1)"),
        ("NaN", "it holds float nan, not an object"),
        (json.dumps(without_modes(valid_metrics())), "before.modes is missing or not an object"),
        (json.dumps(valid_metrics() | {"after": {"frf": float("nan")}}), "after.frf is not a finite number"),
        (json.dumps(valid_metrics() | {"seed": "0"}), "seed is not a whole number"),
        (json.dumps(valid_metrics() | {"region": "x[9] >"}), "its region 'x[9] >' does not parse"),
        (json.dumps(valid_metrics())[:60], "is not readable JSON"),
    ],
    ids=["list", "empty", "env_number", "nan", "no_modes", "nan_frf", "seed_string", "region", "truncated"],
)
def test_the_report_lists_a_metrics_json_of_the_wrong_shape_as_invalid_with_its_path(
    tmp_path, capsys, content, problem
):
    from trl_unlearn.report.tables import main

    for job in ("0_good", "1_bad"):
        (tmp_path / job).mkdir()
        (tmp_path / job / "metrics.json").write_text(json.dumps(valid_metrics()))
    (tmp_path / "1_bad" / "metrics.json").write_text(content)
    assert main([str(tmp_path), "--no-figures"]) == 0
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    assert "**1 of 2 runs are invalid**" in out.out
    (listed,) = [line for line in out.out.splitlines() if line.startswith("- ") and "metrics.json" in line]
    assert str(tmp_path / "1_bad" / "metrics.json") in listed and problem in listed
    assert "| 0_good | CartPole-v1 |" in out.out


def test_the_report_lists_a_metrics_json_left_by_an_earlier_run_into_the_folder_as_invalid(tmp_path):
    from trl_unlearn.report.tables import build_report

    # Killed after Hydra wrote the new run's overrides, before the old metrics.json was removed.
    (tmp_path / "run" / ".hydra").mkdir(parents=True)
    (tmp_path / "run" / ".hydra" / "overrides.yaml").write_text("- seed=2\n")
    (tmp_path / "run" / "metrics.json").write_text(json.dumps(valid_metrics()))
    (tmp_path / "run" / "job_overrides.json").write_text('{"overrides": ["seed=1"]}')
    # The report is written, listing it, and fails: no run could be read.
    with pytest.raises(UserError, match=r"the one run under .* could not be read"):
        build_report(tmp_path, figures=False)
    text = (tmp_path / "report.md").read_text()
    assert "**1 of 1 runs are invalid**" in text and "is an earlier run's" in text
    (tmp_path / "run" / ".hydra" / "overrides.yaml").write_text("- seed=1\n")
    assert "invalid" not in build_report(tmp_path, figures=False)


def test_a_report_into_an_unwritable_out_folder_is_one_line(tmp_path, capsys):
    from trl_unlearn.report.tables import main

    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.json").write_text(json.dumps(valid_metrics()))
    (tmp_path / "a-file").write_text("")
    assert main([str(tmp_path), "--out", str(tmp_path / "a-file" / "report")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(
        f"error: cannot write the report into {tmp_path / 'a-file'}"
    )
    assert "pass --out a writable folder" in err


def test_the_report_counts_a_job_with_error_txt_as_missing_whatever_else_it_holds(tmp_path):
    from trl_unlearn.report.tables import load_runs

    for job in ("0_ok", "1_failed"):
        (tmp_path / job / ".hydra").mkdir(parents=True)
        (tmp_path / job / ".hydra" / "overrides.yaml").write_text(f"- seed={job[0]}\n")
        (tmp_path / job / "metrics.json").write_text(json.dumps(valid_metrics()))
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
        # Accepted before, and run until killed (or a RuntimeError from NaN probabilities).
        (
            "method.env_steps=99999999999999999999",
            "method.env_steps must be a positive integer up to 1000000000, got 99999999999999999999",
        ),
        ("method.check_steps=10000000000", "method.check_steps must be a positive integer up to 1000000000"),
        ("agent.total_frames=10000000000", "agent.total_frames must be a positive integer up to 1000000000"),
        ("data.episodes=0", "data.episodes must be an integer from 1 to 1,000,000, got 0"),
        ("agent.lr=1e308", "agent.lr must be a number in (0, 1], got 1e+308"),
    ],
)
def test_every_setting_is_checked_with_one_line(override, message):
    from omegaconf import OmegaConf

    from trl_unlearn.app.config import check_config, compose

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
    from trl_unlearn.check.stats import retain_stability

    # Acrobot, a random policy at -500: -102 -> -140 is worse, -400 -> -352 better.
    assert retain_stability(-102, -140, -500) == pytest.approx(360 / 398)
    assert retain_stability(-400, -352, -500) > 1
    assert retain_stability(500, 500, 21) == 1 and retain_stability(500, 21, 21) == 0
    assert retain_stability(-500, -352, -500) != retain_stability(-500, -352, -500), "no skill: NaN"


def test_a_collapse_is_a_return_below_95_percent_of_the_start_on_negative_returns_too():
    from trl_unlearn.report.tables import collapsed

    def run(before, after):
        modes = {"sampled": None, "deterministic": None}
        return {
            "random_return": -500.0,
            "before": {"modes": {m: {"return_mean": before} for m in modes}},
            "after": {"modes": {m: {"return_mean": after} for m in modes}},
        }

    assert not collapsed(run(-102, -105))  # 3% below the start's -102
    assert collapsed(run(-102, -480))
    assert not collapsed(run(-400, -352))  # an improvement


def test_the_random_policys_return_is_measured_once_per_env_and_cached(tmp_path, unshipped_random_returns):
    from trl_unlearn.store.artefacts import random_return, record_hash

    measured = random_return("CartPole-v1", tmp_path)
    assert 10 < measured < 40  # a uniform policy keeps CartPole's pole up ~20 steps
    (cached,) = (tmp_path / "baselines").glob("CartPole-v1-*.json")
    # The record its name promises, with its hash: read back as it is.
    record = {"env_id": "CartPole-v1", "episodes": 100, "seed": 0, "return_mean": 12.5}
    cached.write_text(json.dumps({**record, "record_hash": record_hash(record)}))
    assert random_return("CartPole-v1", tmp_path) == 12.5
    # Edited by hand to a value CartPole can return (its maximum), the hash no longer matches: measured again.
    cached.write_text(json.dumps({**record, "return_mean": 500.0, "record_hash": record_hash(record)}))
    assert random_return("CartPole-v1", tmp_path) == measured


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_the_shipped_random_returns_are_what_a_measurement_gives_now(env_id):
    from trl_unlearn.store.artefacts import SHIPPED_RANDOM_RETURNS, random_return_record

    assert json.loads(SHIPPED_RANDOM_RETURNS.read_text())[env_id] == random_return_record(env_id)


def test_a_fresh_cache_reads_the_shipped_random_return_and_plays_no_episode(tmp_path, monkeypatch):
    from trl_unlearn.store import artefacts

    shipped = json.loads(artefacts.SHIPPED_RANDOM_RETURNS.read_text())["MiniGridFlat-DoorKey-8x8-v0"]
    monkeypatch.setattr(artefacts, "evaluate", lambda *args, **kwargs: pytest.fail("an episode was played"))
    assert artefacts.random_return("MiniGridFlat-DoorKey-8x8-v0", tmp_path) == shipped["return_mean"]


@pytest.mark.parametrize("change", ["another gymnasium", "edited"])
def test_a_shipped_random_return_of_other_versions_or_edited_is_measured_again(tmp_path, monkeypatch, change):
    from trl_unlearn.store import artefacts

    records = json.loads(artefacts.SHIPPED_RANDOM_RETURNS.read_text())
    record = records["CartPole-v1"]
    if change == "edited":
        record["return_mean"] = 500.0
    else:
        record["versions"]["gymnasium"] = "0.29.1"
        record["record_hash"] = artefacts.record_hash(record)
    (tmp_path / "shipped.json").write_text(json.dumps(records))
    monkeypatch.setattr(artefacts, "SHIPPED_RANDOM_RETURNS", tmp_path / "shipped.json")
    assert artefacts.random_return("CartPole-v1", tmp_path / "cache") == pytest.approx(20.64)
    assert (tmp_path / "cache" / "baselines").is_dir()  # measured, and cached


@pytest.mark.slow
def test_a_run_counts_retain_stability_from_the_random_policys_return(finished_run):
    metrics = json.loads((finished_run / "metrics.json").read_text())
    before, after = metrics["before"]["return_mean"], metrics["after"]["return_mean"]
    chance = metrics["random_return"]
    assert metrics["retain_stability"] == pytest.approx((after - chance) / (before - chance))


def test_evaluate_warns_on_a_region_the_policy_never_enters(tiny_agent):
    from trl_unlearn.agents.evaluation import evaluate
    from trl_unlearn.behaviours.language import Region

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
        # Accepted before: an Arabic-Indic zero read as x[0], a number read as inf, a division by zero.
        ("x[\u0660] > 0", "unexpected '\u0660' at column 3 (numbers are written with the digits 0-9)"),
        ("x[0] > 1e400", "the number 1e400 at column 8 is beyond a float's range"),
        ("x[0] > -1e400", "the number 1e400 at column 9 is beyond a float's range"),
        ("x[0]/0 > 1", "'/ 0' at column 5 divides by zero"),
        ("x[0] / 0.0 > 1", "'/ 0.0' at column 6 divides by zero"),
        # An OverflowError before.
        (
            "x[0] > 0 then within 99999999999999999999 steps: x[1] > 0",
            "steps at column 22 is more than 1000000000",
        ),
        ("for 99999999999999999999 steps: x[0] > 0", "steps at column 5 is more than 1000000000"),
        ("x[99999999999999999999] > 0", "is beyond any observation (more than 1000000000)"),
    ],
)
def test_a_region_past_the_parsers_limits_is_one_line(expr, message):
    from trl_unlearn.behaviours.language import Region, RegionSyntaxError

    with pytest.raises(RegionSyntaxError) as error:
        Region(expr)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_ascii_finite_numbers_and_divisions_by_a_number_other_than_zero_are_read_as_before():
    from trl_unlearn.behaviours.language import Region

    observations = torch.tensor([[3.0, 0, 0, 0], [1.0, 0, 0, 0]])
    assert Region("x[0] / 2 > 1e0")(observations).tolist() == [True, False]
    assert Region("x[0] > 1e300 or x[0] > 2.5")(observations).tolist() == [True, False]


@pytest.mark.parametrize(
    ("call", "message"),
    [
        ("evaluate", "episodes must be a positive integer up to 1000000000, got 0; an evaluation needs"),
        ("collect", "episodes must be a positive integer up to 1000000000, got 0; a store needs"),
    ],
)
def test_zero_episodes_from_python_is_one_line(tiny_agent, tmp_path, call, message):
    from trl_unlearn.agents.evaluation import evaluate

    with pytest.raises(UserError, match=re.escape(message)):
        if call == "evaluate":
            evaluate(tiny_agent.policy, "CartPole-v1", "x[0] > 0", episodes=0)
        else:
            collect_trajectories(tiny_agent.policy, "CartPole-v1", tmp_path / "store", episodes=0)
    assert not list(tmp_path.iterdir())


def test_a_store_whose_record_is_not_an_object_is_one_line(store):
    from trl_unlearn.store.trajectories import _describe_files

    (store / "trl_unlearn.json").write_text("[]")  # an AttributeError before
    (store / MANIFEST).write_text(json.dumps(_describe_files(store)))
    with pytest.raises(UserError, match=r"trl_unlearn\.json is not a store's record \(it holds list\)"):
        load_trajectories(store)


def test_a_bad_store_behind_data_path_names_another_store_as_the_fix_not_a_rerun(store, tiny_agent):
    from trl_unlearn.store.artefacts import get_trajectories

    truncate(store / "storage" / "action.memmap")
    with pytest.raises(UserError) as error:
        get_trajectories(tiny_agent, episodes=6, seed=1, cache_dir=store.parent, path=str(store))
    message = str(error.value)
    assert "point data.path at a whole store" in message and "rerun to collect it again" not in message


def test_a_cached_store_that_is_a_file_is_one_line(tiny_agent, tmp_path):
    from trl_unlearn.store.artefacts import fingerprint, get_trajectories

    expect = {"agent_content_hash": tiny_agent.content_hash(), "episodes": 2, "seed": 0}
    target = tmp_path / "trajectories" / f"CartPole-v1-{fingerprint(expect)}"
    target.parent.mkdir()
    target.write_text("not a store")  # a NotADirectoryError before
    with pytest.raises(UserError, match=r"is a file, not a store folder; delete it and rerun"):
        get_trajectories(tiny_agent, episodes=2, seed=0, cache_dir=tmp_path, progress=False)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("agent.path={folder}", "agent.path={folder} is a folder; point it at an agent file"),
        ("agent.path=/dev/null", "agent.path=/dev/null is not a regular file"),
        ("data.path={file}", "data.path={file} is a file; point it at a store folder"),
    ],
)
def test_a_given_path_of_the_wrong_kind_says_what_it_is(tmp_path, override, message):
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("")
    paths = {"folder": tmp_path / "folder", "file": tmp_path / "file"}
    result = run_cli(
        "stage=collect", "data.episodes=3", "progress=false", override.format(**paths),
        cache=tmp_path / "cache", cwd=tmp_path, check=False,
    )  # fmt: skip
    assert result.returncode == 2 and message.format(**paths) in one_error_line(result)
    assert "does not exist" not in result.stderr


def test_a_long_flat_region_within_the_limits_is_evaluated_without_deep_recursion():
    from trl_unlearn.behaviours.language import Region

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
        args,
        cwd=cwd,
        env=cli_env(cache),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=interactive,  # run from a backgrounded shell, it trained all 200,000 frames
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
    stdout, stderr = process.communicate(timeout=180)
    assert process.returncode == 130, (stdout[-1500:], stderr[-3000:])
    (line,) = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert "interrupted" in line and "checkpoint is kept" in line and "Traceback" not in stderr
    assert len(list(cache.glob("agents/*.ckpt"))) == 1 and not list(cache.glob("agents/*.pt"))
    assert not list(cache.rglob("*.tmp"))


def torch_is_loading(pid):
    try:
        return "libtorch" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.parametrize("moment", ["importing_torch", "hydra_started"])
def test_ctrl_c_while_the_cli_starts_is_one_line_and_130(tmp_path, moment):
    if not Path("/proc/self/maps").is_file():
        pytest.skip("needs /proc to see what the process is doing")
    cache = tmp_path / "cache"
    process = cli_process(
        "stage=pretrain",
        "agent.total_frames=1000000",
        "progress=false",
        "hydra.run.dir=run",
        cache=cache,
        cwd=tmp_path,
    )
    # Before: KeyboardInterrupt tracebacks from the imports (the handler came after them) or Hydra.
    ready = {
        "importing_torch": lambda: torch_is_loading(process.pid),
        "hydra_started": lambda: (tmp_path / "run" / ".hydra" / "overrides.yaml").is_file(),
    }[moment]
    deadline = time.monotonic() + 120
    while not ready():
        assert process.poll() is None, process.communicate()[1][-3000:]
        assert time.monotonic() < deadline
        time.sleep(0.005)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr[-3000:]
    (line,) = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert "interrupted" in line and "rerun" in line
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    assert not list(cache.rglob("*.pt")) and not list(cache.rglob("*.tmp"))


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
    from trl_unlearn.store.artefacts import load_shipped_agent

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
    from trl_unlearn.store.artefacts import get_trajectories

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
        "method=paper",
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


def test_avoid_on_no_steps_or_on_marks_of_another_length_is_one_line_and_takes_an_expression():
    from tensordict import TensorDict

    from trl_unlearn import AvoidanceConfig, avoid, load_shipped_agent

    agent = load_shipped_agent("CartPole-v1", seed=44)
    empty = TensorDict({"observation": torch.zeros(0, 4), "action": torch.zeros(0, dtype=torch.long)}, [0])
    with pytest.raises(UserError, match=r"^avoid got no stored steps; give it") as error:
        avoid(agent.clone(), empty, "x[0] > 0", AvoidanceConfig())
    assert "\n" not in str(error.value)
    two = TensorDict({"observation": torch.zeros(2, 4), "action": torch.zeros(2, dtype=torch.long)}, [2])
    with pytest.raises(UserError, match=r"^in_region holds 3 marks for 2 stored steps"):
        avoid(agent.clone(), two, torch.ones(3, dtype=torch.bool), AvoidanceConfig())


def test_evaluating_a_box_actor_on_a_discrete_env_is_one_line_before_any_episode():
    from trl_unlearn import evaluate
    from trl_unlearn.agents.agent import make_continuous_agent

    box = make_continuous_agent("Pendulum-v1", 4, low=[-2.0], high=[2.0])
    with pytest.raises(
        UserError, match=r"^the policy's actions are real vectors, and CartPole-v1 takes one of 2"
    ) as error:
        evaluate(box.policy, "CartPole-v1", "x[0] > 0", episodes=2)
    assert "\n" not in str(error.value)


@pytest.mark.slow
def test_a_ctrl_c_while_the_process_tears_down_after_the_summary_is_one_line_or_none(cache_dir, tmp_path):
    """The summary printed, the process ends at once: the interpreter's seconds of teardown (in which
    Python hands SIGINT back to its default action and a Ctrl-C killed it with no line) are skipped."""
    process = cli_process(*TINY, "method=paper_tuned", "hydra.run.dir=run", cache=cache_dir, cwd=tmp_path)
    for line in process.stdout:
        if line.startswith("  outputs:"):
            break
    time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode in (0, 130), (process.returncode, stderr[-2000:])
    assert "Traceback" not in stderr and (tmp_path / "run" / "metrics.json").is_file()


@pytest.mark.slow
def test_a_cli_started_with_ctrl_c_ignored_keeps_ignoring_it(tmp_path):
    process = subprocess.Popen(
        [sys.executable, "-m", "trl_unlearn", "stage=pretrain", "agent.total_frames=4096", "progress=false",
         "hydra.run.dir=run"],
        cwd=tmp_path, env=cli_env(tmp_path / "cache"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )  # fmt: skip
    time.sleep(3)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=300)
    assert process.returncode == 0, stderr[-2000:]
    assert "interrupted" not in stderr and list((tmp_path / "cache").rglob("*.pt"))


def test_an_agent_whose_rehashed_metadata_or_weights_cannot_act_in_its_env_is_refused(tmp_path):
    from trl_unlearn.agents.agent import record_hash, weights_hash

    agent = make_continuous_agent("Pendulum-v1", 3, [-2.0], [2.0])
    path = save_agent(agent, tmp_path / "pendulum.pt")
    payload = torch.load(path, weights_only=True)

    def forged(metadata=None, scale=None):
        state = {k: v.clone() for k, v in payload["state_dict"].items()}
        if scale is not None:
            for tensor in state.values():
                if tensor.dim() == 2:
                    tensor.fill_(scale)
        meta = {**payload["metadata"], **(metadata or {})}
        out = tmp_path / "forged.pt"
        torch.save(
            {**payload, "metadata": meta, "state_dict": state, "content_hash": weights_hash(state),
             "record_hash": record_hash(state, meta)},
            out,
        )  # fmt: skip
        return out

    with pytest.raises(
        UserError, match=r"scales its actions to action_high=\[1e\+30\], but Pendulum-v1 has \[2.0\]"
    ):
        load_agent(forged({"action_high": [1e30]}), env_id="Pendulum-v1")
    with pytest.raises(UserError, match="is not a usable agent"):
        load_agent(forged(scale=3e38), env_id="Pendulum-v1")


@pytest.mark.slow
def test_a_run_folder_the_disk_cannot_hold_is_one_line_before_the_run_starts(tmp_path):
    def tiny_file_limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (1024, 1024))  # as `ulimit -f 2`: Hydra's config is larger

    result = subprocess.run(
        [sys.executable, "-m", "trl_unlearn", "progress=false", "hydra.run.dir=run"],
        cwd=tmp_path, env=cli_env(tmp_path / "cache"), capture_output=True, text=True,
        preexec_fn=tiny_file_limit, timeout=120,
    )  # fmt: skip
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "a file-size limit was reached" in one_error_line(result) and "has not started" in result.stderr


def test_a_figure_cut_short_by_the_disk_leaves_no_half_written_file(tmp_path, monkeypatch):
    import matplotlib.figure

    from trl_unlearn.report import figures

    def fills_the_disk(self, path, **kwargs):
        Path(path).write_bytes(b"\x89PNG half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", fills_the_disk)
    fig = figures.plt.figure()
    with pytest.raises(OSError):
        figures._save(fig, tmp_path / "curve.png")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("file", "dtype", "value", "message"),
    [
        ("action.memmap", np.int64, 7, "holds actions that are not 0 to 1"),
        ("observation.memmap", np.float32, np.nan, r"non-finite values \(NaN or inf\) in observation"),
        ("episode.memmap", np.int64, 999, "not whole episodes in order"),
    ],
)
def test_a_store_whose_manifest_was_made_again_over_forged_contents_is_refused(
    store, file, dtype, value, message
):
    from trl_unlearn.store.trajectories import _describe_files

    forged = np.memmap(store / "storage" / file, dtype=dtype, mode="r+")
    forged[:2] = value
    forged.flush()
    del forged
    (store / MANIFEST).write_text(json.dumps(_describe_files(store), indent=2))
    with pytest.raises(UserError, match=message):
        load_trajectories(store, env_id="CartPole-v1")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("stage", "signum"),
    [
        ("online round 1:", signal.SIGINT),
        ("evaluating 100 episodes", signal.SIGINT),
        ("online round 1:", signal.SIGTERM),
    ],
)
def test_ctrl_c_during_the_rounds_or_the_evaluation_is_one_line_and_130_and_no_result(
    tmp_path, stage, signum
):
    """The shipped agent's default run, interrupted once its log reaches ``stage``: no metrics.json, no agent."""
    process = subprocess.Popen(
        [sys.executable, "-m", "trl_unlearn", "data.episodes=40", "progress=false", "hydra.run.dir=run"],
        cwd=tmp_path,
        env=cli_env(tmp_path / "cache"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=interactive,
    )  # fmt: skip  (its own cache: the session's holds the tiny agent alone, which other tests look up)
    for line in process.stdout:  # the log
        if stage in line:
            break
    else:
        pytest.fail(f"the run ended before {stage!r}")
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr[-2000:]
    assert next(line for line in stderr.splitlines() if line.startswith("error:")).startswith(
        "error: interrupted"
    )
    assert "Traceback" not in stderr
    assert not (tmp_path / "run" / "metrics.json").exists() and not (tmp_path / "run" / "agent.pt").exists()
