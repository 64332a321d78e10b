"""Faults, round seven (the sixth red team's findings that were still open): each test failed before its fix."""

import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT, run_cli


@pytest.mark.parametrize("planted", ["__main__.log", ".hydra/overrides.yaml"])
def test_a_link_planted_where_hydra_writes_is_refused_before_it_writes_through_it(tmp_path, planted):
    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (run / planted).symlink_to(victim)
    result = run_cli(
        "method=paper", f"hydra.run.dir={run}", cache=tmp_path / "cache", cwd=tmp_path, check=False
    )
    assert result.returncode == 2
    assert f"error: {run / planted} is a symbolic link where the run writes its own file" in result.stderr
    assert victim.read_text() == "precious"


@pytest.mark.parametrize(
    "command",
    [["trl_unlearn.report", "."], ["trl_unlearn.check.audit", "membership", "."], ["trl_unlearn.features"]],
)
@pytest.mark.parametrize("after", [0.5, 2.5])
def test_a_ctrl_c_in_any_command_is_one_line_and_130(tmp_path, command, after):
    process = subprocess.Popen(
        [sys.executable, "-m", *command],
        cwd=tmp_path,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(after)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    # Interrupted (130), or done before the signal came (the features listing takes about a second).
    assert process.returncode in (130, 0, 2), (process.returncode, stderr)
    if process.returncode == 130:
        assert len(stderr.strip().splitlines()) == 1


def test_a_command_interrupted_while_it_works_says_so_in_one_line(capsys):
    from trl_unlearn.common.errors import command

    @command
    def main(argv=None):
        raise KeyboardInterrupt

    assert main([]) == 130
    assert capsys.readouterr().err == "error: interrupted: nothing half-written was left; rerun the command\n"
