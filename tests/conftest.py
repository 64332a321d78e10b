import contextlib
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("TRL_UNLEARN_PROGRESS", "0")
torch.set_num_threads(1)

# Budgets small enough for a test, large enough to exercise every stage.
TINY_BUDGET = [
    "agent.total_frames=2048",
    "data.episodes=12",
    "eval.episodes=4",
    "eval.curve_episodes=2",
    "eval.every=5",
    "progress=false",
]
TINY = [*TINY_BUDGET, "method.steps=10"]
# The default method (method=ours, which runs online) at the least budget its check allows on CartPole.
ONLINE_TINY = [
    *TINY_BUDGET,
    "method.env_steps=7000",
    "method.round_steps=1000",
    "method.check_steps=4000",
    "method.deterministic_steps=1000",
    "method.stored_steps=2000",
]
# Twelve stored episodes of a barely trained agent are too little evidence for an avoid edit;
# with its checks off a run goes through every stage (tests/test_do_no_harm.py and
# tests/test_env_check.py test the checks).
AVOID_CHECKS_OFF = [
    "method=avoid",
    "method.env_steps=0",
    "method.critic_steps=50",
    "method.evaluation_steps=20",
    "method.min_evidence=0",
    "method.confidence=0",
    "method.return_tolerance=1e9",
]


class _WarmPython:
    """This worker's :mod:`tests.warm_python` server, started at its first CLI run."""

    def __init__(self) -> None:
        self.server: subprocess.Popen | None = None
        self.lock = threading.Lock()  # one request at a time on the server's pipes

    def run(self, request: dict, timeout: float) -> int:
        with self.lock:
            return self._run(request, timeout)

    def _run(self, request: dict, timeout: float) -> int:
        if self.server is None or self.server.poll() is not None:
            self.server = subprocess.Popen(
                [sys.executable, str(ROOT / "tests" / "warm_python.py")],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                env={**os.environ, "PYTHONPATH": str(ROOT)},
                text=True,
            )
        self.server.stdin.write(json.dumps(request) + "\n")
        self.server.stdin.flush()
        pid = json.loads(self.server.stdout.readline())["pid"]
        ready, _, _ = select.select([self.server.stdout], [], [], timeout)
        if not ready:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)
            self.server.stdout.readline()
            raise subprocess.TimeoutExpired(request["argv"], timeout)
        return json.loads(self.server.stdout.readline())["returncode"]


_WARM = _WarmPython()


def run_cli(
    *overrides: str,
    cache: Path,
    cwd: Path,
    check: bool = True,
    module: str = "trl_unlearn",
    script: Path | None = None,
    timeout: int = 300,
    warm: bool = True,
) -> subprocess.CompletedProcess:
    """Run ``python -m trl_unlearn`` (or ``python <script>``) in a fresh process, as a user would.

    ``warm``: the process is forked from a Python that has torch and torchrl imported
    (:mod:`tests.warm_python`), 4 s sooner; ``warm=False`` starts the interpreter itself.
    """
    env = {**os.environ, "TRL_UNLEARN_CACHE": str(cache), "PYTHONPATH": str(ROOT), "HYDRA_FULL_ERROR": "0"}
    command = [str(script)] if script is not None else ["-m", module]
    if warm:
        with tempfile.TemporaryDirectory() as streams:
            request = {"argv": list(overrides), "env": env, "cwd": str(cwd)}
            request.update({"script": str(script)} if script is not None else {"module": module})
            request.update(stdout=f"{streams}/stdout", stderr=f"{streams}/stderr")
            returncode = _WARM.run(request, timeout)
            result = subprocess.CompletedProcess(
                [sys.executable, *command, *overrides],
                returncode,
                Path(request["stdout"]).read_text(),
                Path(request["stderr"]).read_text(errors="backslashreplace"),
            )
    else:
        result = subprocess.run(
            [sys.executable, *command, *overrides],
            cwd=cwd,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    if check and result.returncode != 0:
        raise AssertionError(f"exit {result.returncode}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr}")
    return result


@pytest.fixture
def unshipped_random_returns(monkeypatch, tmp_path):
    """No shipped random-policy returns: each is measured and cached, as for an env without one."""
    from trl_unlearn.store import artefacts

    monkeypatch.setattr(artefacts, "SHIPPED_RANDOM_RETURNS", tmp_path / "none.json")


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    """One cache shared by the session's CLI tests, so the tiny agent is trained once."""
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="session")
def tiny_agent():
    """A CartPole agent after one PPO batch: cheap, and not a uniform policy."""
    from trl_unlearn.agents.agent import make_agent
    from trl_unlearn.agents.training import PPOConfig, train_ppo
    from trl_unlearn.envs.vector import make_env

    torch.manual_seed(0)  # the same agent whichever test a worker ran first
    agent = make_agent("CartPole-v1", 4, 2)
    env = make_env("CartPole-v1", 4)
    train_ppo(agent, env, PPOConfig(total_frames=2048, epochs=2), seed=0, progress=False)
    env.close()
    agent.metadata.update(seed=0, fingerprint="tiny")
    return agent


@pytest.fixture(scope="module")
def pristine_store(tiny_agent, tmp_path_factory):
    """Six stored episodes of the tiny agent, once per test module; tests edit a copy (``store``)."""
    from trl_unlearn.store.trajectories import collect_trajectories

    path = tmp_path_factory.mktemp("faults") / "store"
    collect_trajectories(
        tiny_agent.policy, "CartPole-v1", path, episodes=6, seed=1, num_envs=3, progress=False
    )
    return path


@pytest.fixture
def store(pristine_store, tmp_path):
    """A copy of ``pristine_store`` for a test to damage."""
    copy = tmp_path / "store"
    shutil.copytree(pristine_store, copy)
    return copy
