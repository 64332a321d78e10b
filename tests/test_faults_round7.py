"""Faults, round seven (the sixth red team's findings that were still open): each test failed before its fix."""

import signal
import subprocess
import sys
import time

import pytest
import torch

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
        # As a terminal starts it: from a backgrounded shell SIGINT comes ignored, and stays so.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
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


def test_a_checkpoint_that_sends_training_past_the_weight_bound_stops_it_at_the_next_checkpoint(
    tiny_agent, tmp_path
):
    """A finite, rehashed checkpoint whose first moments are 1e5: resumed, its next batch sends a weight
    past 1e6; training stops there with one line (it used to run the whole budget, checkpointing nothing) and the
    checkpoint is set aside."""
    from tests.test_faults import rehashed, short_training
    from trl_unlearn.common.errors import UserError

    checkpoint = tmp_path / "agent.ckpt"
    # Killed after its first checkpoint (at 256 frames) of 2,048.
    short_training(tiny_agent.clone(), checkpoint, 2048, on_batch=lambda frames, agent: frames >= 512)
    state = torch.load(checkpoint, weights_only=True)

    def huge_moments(state):
        for moments in state["optimizer"]["state"].values():
            moments["exp_avg"].fill_(1e5)

    rehashed(huge_moments)(state)
    torch.save(state, checkpoint)
    with pytest.raises(UserError, match=r"training made the agent unusable by frame \d+ .*lower agent.lr"):
        short_training(tiny_agent.clone(), checkpoint, 2048)
    assert not checkpoint.exists() and (tmp_path / "agent.ckpt.damaged").is_file()


def test_a_metrics_json_edited_after_its_run_is_listed_as_invalid_and_a_report_of_none_fails(tmp_path):
    import json

    from tests.test_faults import valid_metrics
    from trl_unlearn.common.errors import UserError
    from trl_unlearn.report.tables import build_report
    from trl_unlearn.store.artefacts import record_hash

    for name, stability in (("kept", 0.98), ("edited", 0.98)):
        metrics = valid_metrics()
        metrics["retain_stability"] = stability
        metrics["record_hash"] = record_hash(metrics)
        if name == "edited":
            metrics["retain_stability"] = 0.123456  # schema-valid, after the hash was made
        (tmp_path / "sweep" / name).mkdir(parents=True)
        (tmp_path / "sweep" / name / "metrics.json").write_text(json.dumps(metrics))
    report = build_report(tmp_path / "sweep", figures=False)
    assert "edited/metrics.json was edited after its run (its record_hash does not match); rerun it" in report
    assert "0.123" not in report
    (tmp_path / "sweep" / "kept" / "metrics.json").unlink()
    with pytest.raises(UserError, match=r"the one run under .* could not be read as a run's"):
        build_report(tmp_path / "sweep", figures=False)


@pytest.mark.parametrize("where", ["agent.pt", "logs/store"])
def test_an_input_inside_what_the_run_clears_is_refused_and_kept(tmp_path, where):
    run = tmp_path / "run"
    (run / where).parent.mkdir(parents=True, exist_ok=True)
    (run / where).write_bytes(b"the user's own file")
    setting = "agent.path" if where == "agent.pt" else "data.path"
    result = run_cli(
        "method=paper",
        f"{setting}={run / where}",
        f"hydra.run.dir={run}",
        cache=tmp_path / "c",
        cwd=tmp_path,
        check=False,
    )
    assert result.returncode == 2 and f"{setting}={run / where} lies where this run writes" in result.stderr
    assert (run / where).read_bytes() == b"the user's own file"


def test_a_logs_folder_holding_the_users_files_is_refused_not_emptied(tmp_path):
    run = tmp_path / "run"
    (run / "logs").mkdir(parents=True)
    (run / "logs" / "keep").write_text("mine")
    result = run_cli("method=paper", f"hydra.run.dir={run}", cache=tmp_path / "c", cwd=tmp_path, check=False)
    assert result.returncode == 2 and "holds files this run's logger did not write" in result.stderr
    assert (run / "logs" / "keep").read_text() == "mine"


@pytest.mark.parametrize("added", ["+method.stepz=5", "+agent.bogus=1", "+whatever=3"])
def test_a_key_added_with_plus_that_no_setting_reads_is_refused(added):
    from omegaconf import OmegaConf

    from trl_unlearn.app.config import check_config, compose
    from trl_unlearn.common.errors import UserError

    with pytest.raises(UserError, match=r"is not a setting \(added with \+\?\)"):
        check_config(OmegaConf.to_container(compose(["method=paper", added]), resolve=True))
    check_config(OmegaConf.to_container(compose(["method=paper", "+env.features={speed: 1}"]), resolve=True))
    # `++` (add or override) on a sweep over methods of different settings is read by those that have it.
    forced = OmegaConf.to_container(compose(["method=paper", "++method.env_steps=2048"]), resolve=True)
    check_config(forced, frozenset({"method.env_steps"}))


def test_a_report_says_how_many_runs_no_record_hash_vouches_for(tmp_path):
    import json

    from tests.test_faults import valid_metrics
    from trl_unlearn.report.tables import build_report
    from trl_unlearn.store.artefacts import record_hash

    hashed = valid_metrics()
    hashed["record_hash"] = record_hash(hashed)
    for name, metrics in (("hashed", hashed), ("bare", valid_metrics())):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.json").write_text(json.dumps(metrics))
    assert "1 of 2 runs carry no record hash" in build_report(tmp_path, figures=False)
