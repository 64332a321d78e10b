"""benchmarks/regenerate.py and compact_results.py: every headline has a rerun and a canary, a moved
number is reported, and the committed rows give back the committed tables and reports."""

import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS = ROOT / "benchmarks"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


compact_results = load("compact_results")
regenerate = load("regenerate")


def metrics(frf_after: float, declined: str | None = None, env_steps: int = 20000) -> dict:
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
        "env_steps": env_steps,
        "gradient_steps": 500,
    }


def test_a_number_that_moves_at_the_shown_precision_is_reported():
    committed = {regenerate.run_key(metrics(0.05)): regenerate.numbers(metrics(0.05))}
    same = {regenerate.run_key(metrics(0.0501)): regenerate.numbers(metrics(0.0501))}
    moved = {
        regenerate.run_key(metrics(0.06, "no evidence")): regenerate.numbers(
            metrics(0.06, "no evidence", env_steps=0)
        )
    }
    assert regenerate.moves(committed, same) == []
    lines = regenerate.moves(committed, moved)
    assert any("after FRF sampled 0.050 -> 0.060" in line for line in lines)
    assert any("declined False -> True" in line for line in lines)
    assert any("env steps 20000 -> 0" in line for line in lines)
    assert regenerate.moves(committed, {}) == [f"  {next(iter(committed))}: missing from the rerun"]


def write_run(folder: Path, frf_after: float = 0.05, *, failed: bool = False, curve: bool = True) -> None:
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text(json.dumps(metrics(frf_after)))
    (folder / ".hydra").mkdir()
    # As Hydra writes it: a value with ": " in it is quoted.
    (folder / ".hydra" / "overrides.yaml").write_text(
        "- method=avoid\n- 'region.expr=''for 2 steps: x[0] > 0'''\n"
    )
    if curve:
        (folder / "curve.csv").write_text(
            "step,frf,return_mean,loss_distill\n0,0.4,500.0,\n25,0.1,500.0,0.43\n"
        )
    (folder / "curve.png").write_bytes(b"a run's own picture")
    if failed:
        (folder / "error.txt").write_text("boom\n")


def test_runs_reads_every_finished_job_of_run_folders_or_of_rows_and_skips_failed_ones(tmp_path):
    write_run(tmp_path / "sweep" / "0_avoid_seed42")
    write_run(tmp_path / "sweep" / "1_avoid_seed43", failed=True)
    assert len(regenerate.runs(tmp_path)) == 1
    compact_results.compact(tmp_path, curve=True)
    assert (tmp_path / "runs.jsonl").is_file() and not (tmp_path / "sweep").exists()
    assert len(regenerate.runs(tmp_path)) == 1
    rows = compact_results.read_rows(tmp_path, failed=True)
    assert [row["run"] for row in rows] == ["sweep/0_avoid_seed42", "sweep/1_avoid_seed43"]
    assert rows[1]["error"] == "boom\n"


def test_a_row_is_its_runs_metrics_overrides_and_curve_and_expands_back_to_the_same_run(tmp_path):
    write_run(tmp_path / "results" / "cart_right" / "0_avoid_seed42")
    row = compact_results.make_row(
        tmp_path / "results" / "cart_right" / "0_avoid_seed42", tmp_path / "results"
    )
    assert row["run"] == "cart_right/0_avoid_seed42" and row["sweep"] == "cart_right"
    assert row["overrides"] == ["method=avoid", "region.expr='for 2 steps: x[0] > 0'"]
    assert row["curve"] == {
        "step": [0, 25],
        "frf": [0.4, 0.1],
        "return_mean": [500.0, 500.0],
        "loss_distill": [None, 0.43],
    }
    assert compact_results.metrics_of(row) == metrics(0.05)
    compact_results.expand([row], tmp_path / "back")
    back = tmp_path / "back" / "cart_right" / "0_avoid_seed42"
    assert (back / ".hydra" / "overrides.yaml").read_text() == (
        tmp_path / "results" / "cart_right" / "0_avoid_seed42" / ".hydra" / "overrides.yaml"
    ).read_text()
    assert compact_results.make_row(back, tmp_path / "back") == row


def test_compacting_replaces_a_rerun_sweeps_rows_and_keeps_the_others_and_the_ignored_run_folders(tmp_path):
    write_run(tmp_path / "a" / "0_avoid_seed42")
    write_run(tmp_path / "b" / "0_avoid_seed42")
    (tmp_path / "a" / "multirun.yaml").write_text("hydra: {}\n")
    compact_results.compact(tmp_path, curve=False, packed=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.jsonl.gz"]
    # A rerun of sweep a, its run folders kept in runs/ (ignored by git): a's row is the rerun's.
    write_run(tmp_path / "runs" / "a" / "0_avoid_seed42", frf_after=0.01)
    rows = compact_results.compact(tmp_path)
    assert [(row["run"], row["after"]["modes"]["sampled"]["frf"]) for row in rows] == [
        ("a/0_avoid_seed42", 0.01),
        ("b/0_avoid_seed42", 0.05),
    ]
    assert (tmp_path / "runs" / "a" / "0_avoid_seed42" / "metrics.json").is_file()
    # The packed form stays; the old row was written without its curve, the rerun's keeps it.
    assert (tmp_path / "runs.jsonl.gz").is_file() and "curve" in rows[0] and "curve" not in rows[1]


def test_every_headline_of_the_results_has_a_rerun_a_measured_commit_and_rows():
    results = (ROOT / "docs" / "results.md").read_text()
    for name, headline in regenerate.HEADLINES.items():
        assert f"benchmarks/results/{name}" in results, name
        assert regenerate.measured(name) is not None, name
        assert (regenerate.RESULTS / name / (headline.canary.rows or "runs.jsonl")).is_file(), name


def _settings(overrides) -> set[str]:
    """Overrides as settings: Hydra's own left out, Python's False spelled as the CLI's false."""
    return {re.sub(r"=False$", "=false", o) for o in overrides if not o.startswith("hydra.")}


def test_every_canary_is_a_committed_run_rerun_with_that_runs_settings():
    """A canary reruns one committed job: the same settings, but the method's name (presets were
    renamed in 0.3.0: the held-out sets' ``ours`` is today's ``avoid``) and where the agent is read."""
    for name, headline in regenerate.HEADLINES.items():
        row = regenerate.canary_row(name)
        assert "error" not in row, name
        canary = _settings(regenerate.canary_overrides(name, Path("/cache/pool")))
        committed = _settings(row.get("overrides", []))
        moved = {o.split("=", 1)[0] for o in ("method=", "agent.path=")}
        assert {o for o in canary if o.split("=", 1)[0] not in moved} == {
            o for o in committed if o.split("=", 1)[0] not in moved
        }, name
        agents = [o.split("=", 1)[1] for o in canary if o.startswith("agent.path=")]
        if agents:
            assert Path(agents[0]).name == Path(row["agent"]["path"]).name, name
        assert 0 < headline.canary.minutes <= 2, name
    # What --check runs: every headline that is not historical, in under 10 minutes here.
    assert sum(h.canary.minutes for h in regenerate.HEADLINES.values() if not h.historical) <= 10


def test_check_says_current_or_what_moved_and_fails_when_one_moved(tmp_path, monkeypatch, capsys):
    outcomes = {
        "default_run": ("current", "", 1.0),
        "paper_cartpole": ("moved", "after FRF sampled 0.053 -> 0.061", 0.4),
    }
    monkeypatch.setattr(regenerate, "run_canary", lambda name, clone, scratch, pool: outcomes[name])
    assert regenerate.check(list(outcomes), tmp_path, jobs=2) == 1
    out = capsys.readouterr().out
    assert "default_run: current (1.0 min" in out
    assert "paper_cartpole: moved: after FRF sampled 0.053 -> 0.061" in out
    assert (tmp_path / "clone" / "trl_unlearn").is_dir()  # the canaries run from a clean clone
    outcomes["paper_cartpole"] = ("current", "", 0.4)
    assert regenerate.check(list(outcomes), tmp_path, jobs=1) == 0


def test_stale_runs_the_check(monkeypatch):
    seen = []
    monkeypatch.setattr(regenerate, "check", lambda names, scratch, jobs: seen.append(names) or 0)
    monkeypatch.setattr(sys, "argv", ["regenerate.py", "--stale", "heldout_c"])
    assert regenerate.main() == 0 and seen == [["heldout_c"]]


def test_a_canary_whose_agent_is_not_in_the_cache_is_not_run(tmp_path):
    state, what, minutes = regenerate.run_canary("heldout_c", tmp_path, tmp_path, tmp_path / "no_pool")
    assert state == "not run" and "CartPole-v1-seed113-501k.pt" in what and minutes == 0


def test_the_committed_rows_give_back_the_committed_tables():
    for name in ("heldout_d", "behaviours"):
        table = regenerate.HEADLINES[name].table.format(rows=f"benchmarks/results/{name}/runs.jsonl")
        text = subprocess.run(table, shell=True, cwd=ROOT, check=True, capture_output=True, text=True).stdout
        assert text == (regenerate.RESULTS / name / "table.md").read_text(), name


@pytest.mark.slow
def test_the_committed_rows_give_back_the_committed_report(tmp_path):
    """The default run's report and figures, drawn again from its row: the same but for the
    folder it names and the commit of the report."""
    regenerate.report_from_rows(regenerate.RESULTS / "default_run", tmp_path)

    def body(text: str) -> list[str]:
        return [
            line
            for line in text.splitlines()
            if not line.startswith(("# trl_unlearn report:", "- git commit"))
        ]

    committed = regenerate.RESULTS / "default_run"
    assert body((tmp_path / "report.md").read_text()) == body((committed / "report.md").read_text())
    assert sorted(p.name for p in tmp_path.glob("*.png")) == sorted(p.name for p in committed.glob("*.png"))


def test_write_keeps_a_reruns_rows_report_figures_and_table_not_its_run_folders(tmp_path, monkeypatch):
    results, out = tmp_path / "results", tmp_path / "out"
    (results / "heldout_b").mkdir(parents=True)
    for name in ("README.md", "seed106.json", "figure9_gone.png", "runs.jsonl"):
        (results / "heldout_b" / name).write_text("committed\n")
    # What heldout.sh leaves in OUT: run folders in runs/, their rows, the table; the report after it.
    write_run(out / "runs" / "cart_right" / "0_avoid_seed42")
    compact_results.compact(out, order=["cart_right"])
    (out / "table.md").write_text("table\n")
    (out / "report.md").write_text("report\n")
    from PIL import Image

    Image.new("RGBA", (8, 8), "white").save(out / "figure1_cartpole.png")
    monkeypatch.setattr(regenerate, "RESULTS", results)
    regenerate.write("heldout_b", out, regenerate.HEADLINES["heldout_b"], "abc1234", 1.5)
    target = results / "heldout_b"
    assert sorted(p.name for p in target.iterdir()) == [
        "README.md",
        "figure1_cartpole.png",
        "measured.json",
        "report.md",
        "runs.jsonl",
        "seed106.json",
        "table.md",
    ]
    assert [row["run"] for row in compact_results.read_rows(target)] == ["cart_right/0_avoid_seed42"]
    assert json.loads((target / "measured.json").read_text())["commit"] == "abc1234"
    assert Image.open(target / "figure1_cartpole.png").mode == "P"  # quantised
