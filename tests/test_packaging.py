"""The wheel carries the configs and the shipped agents: it runs from any folder."""

import subprocess
import sys
import zipfile

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.slow


def test_wheel_runs_from_another_folder(tmp_path):
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
    )
    wheel = next((tmp_path / "dist").glob("trl_unlearn-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "trl_unlearn/conf/config.yaml" in names
    assert "trl_unlearn/conf/method/avoid.yaml" in names
    # Every subpackage ships: a wheel once left out trl_unlearn.methods, which only a
    # non-editable install showed.
    assert "trl_unlearn/methods/avoid.py" in names and "trl_unlearn/methods/__init__.py" in names
    assert any(n.startswith("trl_unlearn/pretrained/CartPole-v1-seed44-") for n in names)
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    result = subprocess.run(
        [sys.executable, "-m", "trl_unlearn", "env=lunarlander", "--cfg", "job"],
        cwd=elsewhere,
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "LunarLander-v3" in result.stdout and "|x[4]| > 0.2" in result.stdout
    probe = subprocess.run(
        [sys.executable, "-c", "import trl_unlearn, pathlib; print(trl_unlearn.__file__)"],
        cwd=elsewhere,
        env={"PYTHONPATH": str(target)},
        capture_output=True,
        text=True,
    )
    assert str(target) in probe.stdout
