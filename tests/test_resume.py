"""Killed runs resume from their checkpoint; a rerun sweep skips the jobs that finished."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT, TINY, run_cli
from trl_unlearn.agents.agent import load_agent

pytestmark = pytest.mark.slow


def test_pretraining_killed_with_sigkill_resumes_from_its_checkpoint(tmp_path):
    cache = tmp_path / "cache"
    args = [
        sys.executable,
        "-m",
        "trl_unlearn",
        "stage=pretrain",
        "seed=3",
        "agent.total_frames=20480",
        "agent.checkpoint_every=4096",
        "progress=false",
        "hydra.run.dir=run",
    ]
    env = {**os.environ, "TRL_UNLEARN_CACHE": str(cache), "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(args, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not list((cache / "agents").glob("*.ckpt")) if (cache / "agents").exists() else True:
        assert time.monotonic() < deadline, "no checkpoint appeared"
        assert process.poll() is None, process.stderr.read().decode()
        time.sleep(0.2)
    time.sleep(0.5)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert not list((cache / "agents").glob("*.pt")), "the killed run must not leave a finished agent"
    result = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    log = (tmp_path / "run" / "__main__.log").read_text()
    assert "resuming" in log and "from its checkpoint at frame" in log
    agents = list((cache / "agents").glob("*.pt"))
    assert len(agents) == 1 and result.stdout.strip().endswith(agents[0].name)
    agent = load_agent(agents[0], env_id="CartPole-v1")
    assert agent.metadata["env_steps"] == 20480
    assert not list((cache / "agents").glob("*.ckpt")), "the checkpoint is removed once the agent is saved"


def test_a_rerun_sweep_skips_finished_jobs(cache_dir, tmp_path):
    args = ["-m", *TINY, "method=paper_tuned", "seed=1,2", "hydra.sweep.dir=sweep"]
    run_cli(*args, cache=cache_dir, cwd=tmp_path)
    first = {p: p.stat().st_mtime_ns for p in (tmp_path / "sweep").rglob("metrics.json")}
    run_cli(*args, cache=cache_dir, cwd=tmp_path)
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "sweep").rglob("metrics.json")} == first
    logs = "".join(p.read_text() for p in (tmp_path / "sweep").rglob("__main__.log"))
    assert logs.count("skipping") == 2
    assert all(json.loads(p.read_text())["method"] == "paper" for p in first)


def test_retraining_killed_with_sigkill_resumes_in_its_run_folder(cache_dir, tmp_path):
    args = [
        sys.executable,
        "-m",
        "trl_unlearn",
        *TINY[:-1],
        "method=retrain",
        "method.env_steps=20480",
        "method.checkpoint_every=4096",
        "method.eval_every_frames=8192",
        "hydra.run.dir=run",
    ]
    env = {**os.environ, "TRL_UNLEARN_CACHE": str(cache_dir), "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(args, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    checkpoint = tmp_path / "run" / "training.ckpt"
    deadline = time.monotonic() + 180
    while not checkpoint.exists():
        assert time.monotonic() < deadline, "no checkpoint appeared"
        assert process.poll() is None, process.stderr.read().decode()
        time.sleep(0.2)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert not (tmp_path / "run" / "metrics.json").exists()
    result = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "resuming retrain from its checkpoint" in (tmp_path / "run" / "__main__.log").read_text()
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["env_steps"] == 20480
    assert not checkpoint.exists()
