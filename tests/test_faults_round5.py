"""Faults, round five (the red team's F1-F15): each test failed before the fix it names."""

import json

import numpy as np
import pytest
import torch

from tests.test_faults import rehashed, short_training
from trl_unlearn.agents.agent import load_agent, save_agent, unsound
from trl_unlearn.common.errors import UserError


@pytest.fixture(scope="module")
def checkpoint_768(tiny_agent, tmp_path_factory):
    """The last checkpoint of a 768-frame training: rerun, it is resumed at its end."""
    checkpoint = tmp_path_factory.mktemp("checkpoint") / "agent.ckpt"
    short_training(tiny_agent.clone(), checkpoint, 768)
    return checkpoint


# --- F5, F6: a checkpoint that is finite but sends training (or the critic) to inf ------------------


def huge_first_moment(state):
    moments = state["optimizer"]["state"][0]
    moments["exp_avg"][0, 0], moments["exp_avg_sq"][0, 0] = 3e38, 0.0


def huge_value_head(state):
    state["module"]["module.2.module.weight"][0, 0] = 3e38


def huge_value_moment(state):
    state["optimizer"]["state"][max(state["optimizer"]["state"])]["exp_avg"].view(-1)[0] = 3e38


@pytest.mark.parametrize("change", [huge_first_moment, huge_value_head, huge_value_moment])
def test_a_rehashed_checkpoint_with_a_huge_moment_or_critic_weight_is_set_aside(
    tiny_agent, checkpoint_768, tmp_path, caplog, change
):
    checkpoint = tmp_path / "agent.ckpt"
    state = torch.load(checkpoint_768, weights_only=True)
    rehashed(change)(state)
    torch.save(state, checkpoint)
    caplog.set_level("INFO", logger="trl_unlearn")
    result = short_training(tiny_agent.clone(), checkpoint, 768)
    assert "is damaged" in caplog.text and "resuming" not in caplog.text
    assert (tmp_path / "agent.ckpt.damaged").is_file()
    assert unsound(result.agent) is None


def test_pretraining_never_saves_an_unusable_agent_and_sets_its_checkpoint_aside(tmp_path, monkeypatch):
    from trl_unlearn.agents.training import PPOConfig, TrainingResult
    from trl_unlearn.store import artefacts

    checkpoint = tmp_path / "agent.ckpt"

    def diverging(agent, env, config, **kwargs):
        checkpoint.write_bytes(b"the checkpoint this training wrote")
        with torch.no_grad():
            next(agent.module.parameters()).view(-1)[0] = float("inf")
        return TrainingResult(agent, config.total_frames, 1, 0.0)

    monkeypatch.setattr(artefacts, "train_ppo", diverging)
    target = tmp_path / "agent.pt"
    with pytest.raises(UserError, match=r"ended with an unusable agent .* nothing was saved.*set aside"):
        artefacts.pretrain(
            "CartPole-v1", PPOConfig(total_frames=256), 0, target, progress=False, checkpoint_path=checkpoint
        )
    assert not target.exists() and not checkpoint.exists()
    assert (tmp_path / "agent.ckpt.damaged").is_file()


# --- F6, F7: the probe checks the critic, every weight's size, and varied observations ------------


def test_an_agent_whose_huge_weights_cancel_on_a_plus_minus_one_probe_is_refused(
    tiny_agent, tmp_path, monkeypatch
):
    import trl_unlearn.agents.agent as agents

    agent = tiny_agent.clone()
    state = agent.module.state_dict()
    with torch.no_grad():
        for tensor in state.values():
            tensor.zero_()
        for name in ("module.0.module.0.weight", "module.0.module.2.weight"):
            state[name][0, 0] = state[name][1, 1] = 1e3
        state["module.1.module.0.module.weight"][0, 0] = 3e38
        state["module.1.module.0.module.weight"][0, 1] = -3e38
    agent.module.load_state_dict(state)
    save_agent(agent, tmp_path / "agent.pt")
    with pytest.raises(UserError, match="is not a usable agent"):
        load_agent(tmp_path / "agent.pt", env_id="CartPole-v1")
    # The weight bound aside, the varied probe alone sees the overflow (an all-±1 probe did not).
    monkeypatch.setattr(agents, "WEIGHT_BOUND", 1e39)
    assert "policy's outputs overflow" in unsound(agent)


def test_an_agent_whose_critic_overflows_is_refused(tiny_agent, tmp_path, monkeypatch):
    import trl_unlearn.agents.agent as agents

    agent = tiny_agent.clone()
    with torch.no_grad():
        parameters = dict(agent.module.named_parameters())
        # Every hidden unit weighed 3e38: the value overflows wherever the hidden units' sum is past
        # 1.2 (two entries of ±3e38 overflowed only on some agents: the test depended on test order).
        parameters["module.2.module.weight"][0, :] = 3e38
    assert unsound(agent.clone()) is not None
    save_agent(agent, tmp_path / "agent.pt")
    with pytest.raises(UserError, match=r"module.2.module.weight holds a weight of 3e\+38"):
        load_agent(tmp_path / "agent.pt", env_id="CartPole-v1")
    # The weight bound aside, the critic's own probe sees it (the policy alone was probed before).
    monkeypatch.setattr(agents, "WEIGHT_BOUND", 1e39)
    assert "critic's values overflow" in unsound(agent)


def test_the_shipped_agents_and_a_trained_one_are_sound(tiny_agent):
    from trl_unlearn.store.artefacts import SHIPPED_AGENTS

    assert unsound(tiny_agent) is None
    for path in sorted(SHIPPED_AGENTS.glob("*.pt")):
        load_agent(path)


# --- F2, F3, F4: a store's content, all of it, within sane bounds -----------------------------------


def forge(store, file, dtype, change):
    """Edit a memmap of ``store`` and make its manifest again: the manifest vouches for the forgery."""
    from trl_unlearn.store.trajectories import MANIFEST_FILE, _describe_files

    values = np.memmap(store / "storage" / file, dtype=dtype, mode="r+")
    change(values)
    values.flush()
    del values
    (store / MANIFEST_FILE).write_text(json.dumps(_describe_files(store), indent=2))


def test_actions_are_checked_in_every_chunk_of_a_store_not_only_its_last(store, monkeypatch):
    from trl_unlearn.store import trajectories as data

    monkeypatch.setattr(
        data, "_READ_CHUNK", 16
    )  # the store's first steps lie in an earlier chunk than its last
    forge(store, "action.memmap", np.int64, lambda a: a.__setitem__(slice(0, 3), 7))
    with pytest.raises(UserError, match="holds actions that are not 0 to 1"):
        data.load_trajectories(store, env_id="CartPole-v1")


@pytest.mark.parametrize("reward", [3e38, 1e8])
def test_a_store_with_huge_finite_rewards_is_refused(store, reward):
    from trl_unlearn.store.trajectories import load_trajectories

    forge(store, "next/reward.memmap", np.float32, lambda r: r.__setitem__(slice(5, 10), reward))
    with pytest.raises(UserError, match=r"holds rewards past ±1e\+05"):
        load_trajectories(store, env_id="CartPole-v1")


def test_a_store_whose_episode_ids_are_in_order_but_huge_is_refused(store):
    from trl_unlearn.store.trajectories import load_trajectories

    def last_episode_huge(episode):
        episode[episode == episode[-1]] = 2**40

    forge(store, "episode.memmap", np.int64, last_episode_huge)
    with pytest.raises(UserError, match=r"holds episode numbers of 1099511627776, past its \d+ steps"):
        load_trajectories(store, env_id="CartPole-v1")


# --- F14: JSON nested past Python's recursion limit is a damaged file, not a traceback -----------

DEEP = "[" * 100_000 + "]" * 100_000


@pytest.mark.parametrize("name", ["manifest.json", "trl_unlearn.json"])
def test_a_store_file_nested_past_the_recursion_limit_is_one_line(store, name):
    from trl_unlearn.store.trajectories import MANIFEST_FILE, _describe_files, load_trajectories

    (store / name).write_text(DEEP)
    if name != MANIFEST_FILE:
        (store / MANIFEST_FILE).write_text(json.dumps(_describe_files(store), indent=2))
    with pytest.raises(UserError, match="corrupted"):
        load_trajectories(store, env_id="CartPole-v1")


def test_an_agent_whose_metadata_is_nested_past_the_recursion_limit_is_one_line(tiny_agent, tmp_path):
    import sys

    agent = tiny_agent.clone()
    notes: dict = {}
    for _ in range(5_000):
        notes = {"n": notes}
    agent.metadata["notes"] = notes
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(50_000)
    try:
        torch.save({"format": 2, "metadata": agent.metadata, "state_dict": agent.module.state_dict(),
                    "content_hash": agent.content_hash(), "record_hash": "0" * 64}, tmp_path / "deep.pt")  # fmt: skip
    finally:
        sys.setrecursionlimit(limit)
    with pytest.raises(UserError, match="is not an agent file saved by trl_unlearn, or is damaged"):
        load_agent(tmp_path / "deep.pt", env_id="CartPole-v1")


def test_a_rerun_folder_whose_metrics_json_is_nested_past_the_limit_or_a_stub_is_no_finished_run(tmp_path):
    from trl_unlearn.app.cli import finished_result

    (tmp_path / "config.yaml").write_text("config")
    for text in (DEEP, json.dumps({"agent": {"content_hash": "h"}, "data": None})):
        (tmp_path / "metrics.json").write_text(text)
        assert finished_result(tmp_path, "config", "h") is None


# --- F1: the cached random-policy return is checked, or measured again ---------------------------


@pytest.mark.parametrize(
    "text",
    [
        DEEP,
        '{"return_mean": NaN}',
        '{"env_id": "CartPole-v1", "episodes": 100, "seed": 0, "return_mean": NaN}',
        '{"env_id": "CartPole-v1", "episodes": 100, "seed": 0, "return_mean": "1e400"}',
        '{"env_id": "CartPole-v1", "episodes": 100, "seed": 0, "return_mean": 1e308}',
        '{"env_id": "Acrobot-v1", "episodes": 100, "seed": 0, "return_mean": 20.0}',
    ],
    ids=["deep", "bare_nan", "nan", "string", "huge", "another_env"],
)
def test_a_cached_random_return_that_is_not_its_record_or_not_plausible_is_measured_again(
    tmp_path, text, unshipped_random_returns
):
    import math

    from trl_unlearn.store.artefacts import random_return

    measured = random_return("CartPole-v1", tmp_path)
    path = next((tmp_path / "baselines").iterdir())
    path.write_text(text)
    again = random_return("CartPole-v1", tmp_path)
    assert math.isfinite(again) and again == measured
    assert json.loads(path.read_text())["return_mean"] == measured  # the file is whole again


# --- F8: metadata sizes are checked against the weights before a network is built ----------------


def test_an_agent_whose_metadata_claims_a_huge_hidden_size_is_refused_at_once(tiny_agent, tmp_path):
    import time

    agent = tiny_agent.clone()
    agent.metadata["hidden"] = 60_000  # building it would take hours and 14 GB
    save_agent(agent, tmp_path / "agent.pt")
    start = time.perf_counter()
    with pytest.raises(UserError, match=r"says hidden=60000, which does not fit its \d+ weights"):
        load_agent(tmp_path / "agent.pt", env_id="CartPole-v1")
    assert time.perf_counter() - start < 5


# --- F13, F9: error.txt is never written through a planted link, nor left empty --------------------


def test_error_txt_replaces_a_planted_symlink_instead_of_writing_through_it(tmp_path, capsys):
    from trl_unlearn.__main__ import _fail

    victim = tmp_path / "victim"
    victim.write_text("precious\n")
    run = tmp_path / "run"
    run.mkdir()
    (run / "error.txt").symlink_to(victim)
    _fail(run, "it failed", 2, multirun=True)
    assert victim.read_text() == "precious\n"
    assert not (run / "error.txt").is_symlink() and (run / "error.txt").read_text() == "it failed\n"
    assert [p.name for p in run.iterdir()] == ["error.txt"]


def test_error_txt_on_a_full_disk_is_not_left_empty(tmp_path, monkeypatch, capsys):
    import errno
    import os

    from trl_unlearn import __main__ as entry

    class Full:
        def __init__(self, handle, mode):
            os.close(handle)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(entry.os, "fdopen", Full)
    entry._fail(tmp_path, "it failed", 1, multirun=True)
    assert list(tmp_path.iterdir()) == []
    assert "error: it failed" in capsys.readouterr().err


def test_a_write_that_fills_the_disk_names_its_file(tmp_path, monkeypatch):
    import errno
    from pathlib import Path

    from trl_unlearn.store.artefacts import write_json

    def full(self, text, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_text", full)
    with pytest.raises(OSError) as caught:
        write_json({"a": 1}, tmp_path / "metrics.json")
    assert caught.value.filename == str(tmp_path / "metrics.json") and caught.value.errno == errno.ENOSPC
    assert list(tmp_path.iterdir()) == []


# --- F12, F10: the CLI's start-up ------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("where", ["a_file", "under_a_file"])
def test_a_run_folder_hydra_cannot_make_is_one_line_and_2(tmp_path, where):
    from tests.conftest import run_cli

    (tmp_path / "f").write_text("x\n")
    folder = {"a_file": tmp_path / "f", "under_a_file": tmp_path / "f" / "sub"}[where]
    result = run_cli(
        "progress=false", f"hydra.run.dir={folder}", cache=tmp_path / "cache", cwd=tmp_path, check=False
    )
    assert result.returncode == 2, result.stderr[-3000:]
    assert result.stderr.strip().splitlines() == [
        f"error: run folder {folder} cannot be made or written "
        f"({'File exists' if where == 'a_file' else 'Not a directory'}); point hydra.run.dir "
        "(hydra.sweep.dir for a sweep) at a writable folder"
    ]
    assert (tmp_path / "f").read_text() == "x\n"


@pytest.mark.slow
def test_sigterm_while_the_cli_imports_torch_is_one_line_and_130(tmp_path):
    import signal
    import time
    from pathlib import Path

    from tests.test_faults import cli_process, torch_is_loading

    if not Path("/proc/self/maps").is_file():
        pytest.skip("needs /proc to see what the process is doing")
    process = cli_process("progress=false", "hydra.run.dir=run", cache=tmp_path / "cache", cwd=tmp_path)
    deadline = time.monotonic() + 120
    while not torch_is_loading(process.pid):
        assert process.poll() is None, process.communicate()[1][-3000:]
        assert time.monotonic() < deadline
        time.sleep(0.005)
    process.send_signal(signal.SIGTERM)  # before: killed by the default action, 143 and no line
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr[-3000:]
    (line,) = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert "interrupted while starting" in line and "Traceback" not in stderr


def test_the_report_and_the_audit_read_json_nested_past_the_recursion_limit_as_damaged(tmp_path):
    from trl_unlearn.check.audit import _read_json
    from trl_unlearn.report.tables import _read_metrics

    deep = "[" * 100_000 + "]" * 100_000
    (tmp_path / "metrics.json").write_text(deep)
    metrics, why = _read_metrics(tmp_path, None)
    assert metrics is None and "RecursionError" in why
    with pytest.raises(UserError, match="cannot be read as JSON"):
        _read_json(tmp_path / "metrics.json")


def test_a_report_md_planted_as_a_link_is_replaced_and_its_target_untouched(tmp_path):
    import os

    from tests.test_faults import valid_metrics
    from trl_unlearn.report.tables import build_report

    run = tmp_path / "sweep" / "0_avoid_seed0"
    run.mkdir(parents=True)
    (run / "metrics.json").write_text(json.dumps(valid_metrics()))
    victim = tmp_path / "victim.md"
    victim.write_text("mine")
    os.symlink(victim, tmp_path / "sweep" / "report.md")
    build_report(tmp_path / "sweep", figures=False)
    assert victim.read_text() == "mine" and not (tmp_path / "sweep" / "report.md").is_symlink()


def test_a_folder_without_its_agent_or_with_a_fifo_for_metrics_is_no_finished_run(tmp_path):
    import os

    from tests.test_faults import valid_metrics
    from trl_unlearn.app.cli import finished_result
    from trl_unlearn.store.artefacts import record_hash

    metrics = valid_metrics()
    metrics["agent"]["content_hash"] = "a" * 64
    (tmp_path / "config.yaml").write_text("seed: 1\n")
    (tmp_path / "metrics.json").write_text(json.dumps(metrics))
    assert finished_result(tmp_path, "seed: 1\n", "a" * 64) is None  # no agent.pt handed back
    (tmp_path / "agent.pt").write_bytes(b"x")
    assert finished_result(tmp_path, "seed: 1\n", "a" * 64) is None  # no record hash: an older run's
    metrics["record_hash"] = record_hash(metrics)
    (tmp_path / "metrics.json").write_text(json.dumps(metrics))
    assert finished_result(tmp_path, "seed: 1\n", "a" * 64) is not None
    (tmp_path / "metrics.json").unlink()
    os.mkfifo(tmp_path / "metrics.json")  # reading it would block for ever
    assert finished_result(tmp_path, "seed: 1\n", "a" * 64) is None


def test_an_agent_of_another_env_is_refused_in_one_line():
    from trl_unlearn import evaluate, load_shipped_agent

    agent = load_shipped_agent("CartPole-v1", 44)
    with pytest.raises(UserError, match="trained on another env"):
        evaluate(agent, "MountainCar-v0", "x[0] > 0", episodes=2)
