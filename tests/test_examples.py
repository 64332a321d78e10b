"""The composition examples run as a user runs them."""

import subprocess
import sys

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.slow


def run_example(name, *args):
    result = subprocess.run(
        [sys.executable, str(ROOT / "examples" / name), *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "TRL_UNLEARN_PROGRESS": "0"},
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


def test_unlearning_beside_online_ppo(tmp_path):
    out = run_example("unlearn_while_training.py", "--frames", "2048", "--episodes", "10")
    assert "FRF" in out and "->" in out


def test_own_actor_and_env_leaves_the_region_once_the_user_accepts_the_estimated_cost():
    out = run_example("own_actor_and_env.py")
    # The stored data never shows the left wall paying: by default the edit is declined ...
    assert "by default: the stored data does not support" in out
    # ... and with return_tolerance raised it goes through.
    before, after = (float(v) for v in out.split("FRF ")[1].split(",")[0].split(" -> "))
    assert after < before / 2


def test_unlearning_inside_a_torchrl_trainer():
    out = run_example("unlearn_with_trainer.py", "--frames", "2048", "--episodes", "10")
    assert "FRF" in out and "->" in out
