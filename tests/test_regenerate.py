"""benchmarks/regenerate.py: every headline has a rerun, and a moved number is reported."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("regenerate", ROOT / "benchmarks" / "regenerate.py")
regenerate = importlib.util.module_from_spec(spec)
sys.modules["regenerate"] = regenerate  # dataclasses look their module up there
spec.loader.exec_module(regenerate)


def metrics(frf_after: float, declined: str | None = None) -> dict:
    mode = {"frf": 0.4, "return_mean": 500.0}
    return {
        "method": "avoid",
        "method_config": {"preset": "ours"},
        "seed": 42,
        "agent": {"label": "44"},
        "region": "x[0] > 0",
        "before": {"modes": {"sampled": mode, "deterministic": mode}},
        "after": {"modes": {"sampled": {**mode, "frf": frf_after}, "deterministic": mode}},
        "declined": declined,
    }


def test_a_number_that_moves_at_the_shown_precision_is_reported(tmp_path):
    committed = {regenerate.run_key(metrics(0.05)): regenerate.numbers(metrics(0.05))}
    same = {regenerate.run_key(metrics(0.0501)): regenerate.numbers(metrics(0.0501))}
    moved = {
        regenerate.run_key(metrics(0.06, "no evidence")): regenerate.numbers(metrics(0.06, "no evidence"))
    }
    assert regenerate.moves(committed, same) == []
    lines = regenerate.moves(committed, moved)
    assert any("after FRF sampled 0.050 -> 0.060" in line for line in lines)
    assert any("declined False -> True" in line for line in lines)
    assert regenerate.moves(committed, {}) == [f"  {next(iter(committed))}: missing from the rerun"]


def test_runs_reads_every_finished_job_and_skips_failed_ones(tmp_path):
    for name, failed in (("0_job", False), ("1_job", True)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.json").write_text(json.dumps(metrics(0.05)))
        if failed:
            (tmp_path / name / "error.txt").write_text("boom\n")
    assert len(regenerate.runs(tmp_path)) == 1


def test_every_headline_of_the_results_has_a_rerun_and_a_measured_commit():
    results = (ROOT / "docs" / "results.md").read_text()
    for name in regenerate.HEADLINES:
        assert f"benchmarks/results/{name}" in results, name
        assert regenerate.measured(name) is not None, name


def test_stale_lists_every_headline():
    result = subprocess.run(
        [sys.executable, "benchmarks/regenerate.py", "--stale"], cwd=ROOT, capture_output=True, text=True
    )
    assert result.returncode in (0, 1), result.stderr
    for name in regenerate.HEADLINES:
        assert result.stdout.count(f"{name}: ") == 1, result.stdout


def test_the_code_of_a_run_is_what_it_can_import_less_what_only_draws_it():
    code = regenerate.run_code()
    for loaded in ("trl_unlearn/methods/avoid.py", "trl_unlearn/behaviours.py", "trl_unlearn/__main__.py"):
        assert loaded in code
    for drawing in regenerate.DRAWING:
        assert drawing not in code
    # The old-name shims are imported by nothing a run loads.
    assert "trl_unlearn/avoidance.py" not in code


def test_a_run_from_before_agent_labels_is_keyed_by_its_training_seed():
    old = metrics(0.05)
    old["agent"] = {"fingerprint": "047e372d25a7"}
    old["base_seed"] = 44
    assert regenerate.run_key(old) == regenerate.run_key(metrics(0.05))


def test_changing_a_module_a_run_imports_makes_every_headline_stale_and_changing_the_report_does_not(
    tmp_path,
):
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    measured_at = regenerate.measured("default_run")["commit"]
    if subprocess.run(["git", "cat-file", "-e", f"{measured_at}^{{commit}}"], cwd=clone).returncode:
        pytest.skip("a shallow clone: the commit the results were measured at is not in its history")

    def stale() -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "benchmarks/regenerate.py", "--stale"], cwd=clone, capture_output=True, text=True
        )

    # What the committed results are (current, or stale since a later commit) is what --stale
    # reports; this checks what each kind of change adds to it.
    committed = stale().stdout
    with (clone / "trl_unlearn" / "report.py").open("a") as handle:
        handle.write("\n# drawing only\n")
    # A config's comment is not a value: it cannot move a number either.
    with (clone / "conf" / "method" / "avoid.yaml").open("a") as handle:
        handle.write("\n# a comment only\n")
    assert stale().stdout == committed
    with (clone / "trl_unlearn" / "behaviours.py").open("a") as handle:
        handle.write("\n# a change a run loads\n")
    # The headlines that were current name the one file that changed (a stale line lists five).
    current = [line.split(":")[0] for line in committed.splitlines() if line.endswith("; current")]
    result = stale()
    assert result.returncode == 1
    assert result.stdout.count("stale: ") == len(regenerate.HEADLINES)
    lines = dict(line.split(":", 1) for line in result.stdout.splitlines())
    assert all("trl_unlearn/behaviours.py" in lines[name] for name in current)
    # ... and a config's value is.
    subprocess.run(["git", "checkout", "--", "trl_unlearn/behaviours.py"], cwd=clone, check=True)
    with (clone / "conf" / "method" / "avoid.yaml").open("a") as handle:
        handle.write("kl_budget: 0.2\n")
    result = stale()
    lines = dict(line.split(":", 1) for line in result.stdout.splitlines())
    assert result.returncode == 1 and all("conf/method/avoid.yaml" in lines[name] for name in current)
