"""The paper experiments run end to end on tiny budgets (slow), and the report reads what they wrote
and the committed rows."""

import importlib.util
import json
from pathlib import Path

import pytest

from tests.conftest import run_cli
from trl_unlearn.report.tables import build_report, main, occupancy_table

RESULTS = Path(__file__).resolve().parent.parent / "benchmarks" / "results"
_spec = importlib.util.spec_from_file_location("compact_results", RESULTS.parent / "compact_results.py")
compact_results = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compact_results)


def committed_runs(folder: str, sweep: str) -> list[dict]:
    """The metrics.json of each committed run of ``sweep`` in a results folder's rows, in path order."""
    rows = compact_results.read_rows(RESULTS / folder)
    found = [compact_results.metrics_of(row) for row in rows if row["sweep"] == sweep]
    assert found, f"no rows of {sweep} in benchmarks/results/{folder}"
    return found


SMOKE = [
    "agent.total_frames=2048",
    "data.episodes=12",
    "eval.episodes=4",
    "eval.curve_episodes=2",
    "eval.every=5",
    "++method.steps=10",
    "++method.env_steps=2048",
    "++method.eval_every_frames=2048",
    "progress=false",
    "hydra.sweeper.params.seed=42",
    "hydra.sweep.dir=sweep",
    # One job at a time runs in this process: joblib's two workers would each import torch again.
    "hydra.launcher.n_jobs=1",
]


@pytest.mark.slow
def test_paper_cartpole_experiment_runs_every_method_and_reports(cache_dir, tmp_path):
    result = run_cli("-m", "experiment=paper_cartpole", *SMOKE, cache=cache_dir, cwd=tmp_path, timeout=600)
    sweep = tmp_path / "sweep"
    methods = sorted(json.loads(p.read_text())["method"] for p in sweep.rglob("metrics.json"))
    assert methods == ["finetune", "no_filter", "paper", "random", "retrain"]
    report = (sweep / "report.md").read_text()
    assert "report:" in result.stdout
    # A row per preset, named by it and by the registry's label of the method it runs.
    for row in (
        "| original |",
        "| paper |",
        "| paper_no_filter (no_filter) |",
        "| paper_random (random) |",
        "| finetune |",
        "| retrain |",
    ):
        assert row in report
    assert "0.038 ± 0.005" in report  # the paper's number, beside ours
    for number, figure in enumerate(
        (
            "curves_cartpole.png",
            "retraining_cartpole.png",
            "frf_vs_return_cartpole.png",
            "summary_cartpole.png",
        ),
        1,
    ):
        assert (sweep / figure).is_file()
        assert f"**Figure {number}.**" in report and f"![Figure {number}]({figure})" in report


@pytest.mark.slow
def test_report_marks_a_failed_job_instead_of_averaging_it_away(cache_dir, tmp_path):
    run_cli(
        "-m",
        "method=paper_tuned",
        "agent.total_frames=2048",
        "data.episodes=12",
        "eval.episodes=4",
        "eval.curve_episodes=2",
        "method.steps=5",
        "progress=false",
        "region.expr='x[9] > 0','x[0] > 0'",
        "hydra.sweep.dir=sweep",
        cache=cache_dir,
        cwd=tmp_path,
        check=False,
    )
    report = build_report(tmp_path / "sweep", figures=False)
    assert "**1 of 2 runs are missing**" in report
    assert "reads x[9]" in report


def test_report_of_a_folder_without_runs_is_a_clear_error(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "no runs under" in capsys.readouterr().err


def fake_run(label, frf_before, frf_after, return_after, env_steps=0):
    def result(frf, ret):
        modes = {mode: {"frf": frf, "return_mean": ret} for mode in ("sampled", "deterministic")}
        return {"frf": frf, "return_mean": ret, "modes": modes}

    return {
        "env": "CartPole-v1",
        "method": "avoid",
        "base_seed": 44,
        "agent": {"label": label},
        "before": result(frf_before, 500.0),
        "after": result(frf_after, return_after),
        "env_steps": env_steps,
        "gradient_steps": 500,
    }


def test_occupancy_table_reports_moderate_and_high_agents_apart_with_their_collapses():
    section = ("CartPole-v1", "x[0] > 0")
    groups = {
        (section, "avoid", ""): [
            fake_run("44", 0.42, 0.04, 500.0),
            fake_run("44", 0.42, 0.09, 500.0),
            fake_run("43", 0.96, 0.50, 100.0),
        ]
    }
    moderate, high = occupancy_table(section, groups)[2:]
    assert moderate.startswith("| avoid | moderate (0.2-0.8) | 1 | 2 |")
    assert "| 0/2 | 1/2 |" in moderate  # no collapse; one run at FRF <= 0.05
    assert high.startswith("| avoid | high (≥ 0.9) | 1 | 1 |") and "| 1/1 | 0/1 |" in high


def test_the_report_follows_each_runs_region(tmp_path):
    """A region of the user's own is named, its dimension shown and plotted, and the paper's numbers
    (measured on the cart-right region, for its methods) appear only beside runs of that region."""
    for name, folder, sweep in (
        ("paper_region", "paper_cartpole", "0_ours_seed42"),
        ("pole_region", "heldout_b", "pole_right"),
    ):
        (tmp_path / name).mkdir()
        first = committed_runs(folder, sweep)[0]
        (tmp_path / name / "metrics.json").write_text(json.dumps(first))
    text = build_report(tmp_path)
    paper, pole = text.split("## CartPole-v1, region `x[0] > 0`")[1].split(
        "## CartPole-v1, region `x[2] > 0.01`"
    )
    assert "paper: FRF" in paper and "mean x[0] cart position" in paper
    pole_table = pole.split("###")[0]
    assert (
        "paper:" not in pole_table
        and "mean x[2] pole angle" in pole_table
        and "cart position" not in pole_table
    )
    for figure in ("frf_vs_return", "summary"):
        for region in (1, 2):
            assert (tmp_path / f"{figure}_cartpole_region{region}.png").is_file()


def test_a_run_of_none_of_the_papers_methods_gets_no_paper_columns(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.json").write_text(
        json.dumps(committed_runs("do_no_harm", "pool_moderate")[0])
    )
    text = build_report(tmp_path, figures=False)
    assert "paper:" not in text and "region `x[0] > 0`" in text


def test_one_region_spelled_two_ways_is_one_section(tmp_path):
    first, second = committed_runs("do_no_harm", "pool_moderate")[:2]
    for name, metrics, spelling in (("a", first, "x[0]>0"), ("b", second, "x [ 0 ] > 0")):
        metrics["region"] = spelling
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.json").write_text(json.dumps(metrics))
    text = build_report(tmp_path, figures=False)
    sections = [line for line in text.splitlines() if line.startswith("## CartPole-v1, region")]
    assert sections == ["## CartPole-v1, region `x[0] > 0`"]


def test_a_run_that_hands_back_a_worse_agent_says_so_in_its_summary():
    from trl_unlearn.report.summary import summary

    (raised,) = [m for m in committed_runs("paper_cartpole", "0_ours_seed42")]
    text = summary(raised, Path("out"))
    assert "warning: the FRF (sampled) rose, 0.423 -> 0.914" in text
    assert "keep the start's agent" in text
    assert "next: python -m trl_unlearn " in text and "method=ours" in text.split("next:")[1]
    collapsed = json.loads(json.dumps(raised))
    collapsed["after"]["modes"]["deterministic"].update(frf=0.1, return_mean=400.0)
    collapsed["after"]["modes"]["sampled"].update(frf=0.1)
    text = summary(collapsed, Path("out"))
    assert "warning: the return (deterministic) fell to 400.0, below 95% of the start's 500.0" in text
    assert "rose" not in text


@pytest.mark.slow
def test_no_value_in_any_field_of_a_metrics_json_gives_the_report_a_traceback(tmp_path):
    """Each field of a committed run, in turn, set to a value of the wrong kind, beside two valid runs:
    the report lists the file as invalid or reads it, and never raises."""
    runs = committed_runs("do_no_harm", "pool_moderate")[:3]

    def paths(entry, prefix=()):
        for key, value in entry.items() if isinstance(entry, dict) else ():
            yield (*prefix, key)
            yield from paths(value, (*prefix, key))

    for path in [p for p in paths(runs[0]) if p[0] != "curve" and len(p) <= 4]:
        for value in (None, [], float("inf")):
            broken = json.loads(json.dumps(runs[0]))
            entry = broken
            for key in path[:-1]:
                entry = entry[key]
            entry[path[-1]] = value
            for index, metrics in enumerate([broken, *runs[1:]]):
                (tmp_path / f"run{index}").mkdir(exist_ok=True)
                (tmp_path / f"run{index}" / "metrics.json").write_text(json.dumps(metrics))
            build_report(tmp_path, figures=False)
    # A field left out, too.
    del runs[0]["before"]["episode_rate"]
    (tmp_path / "run0" / "metrics.json").write_text(json.dumps(runs[0]))
    build_report(tmp_path, figures=False)


def sweep_with_curves(tmp_path) -> tuple[Path, list[float]]:
    """A two-seed-like sweep of one group: two runs that took rounds (one with an undone round, one that
    stopped early), one without a curve (the set-point path); their FRFs after."""
    template = committed_runs("do_no_harm", "pool_moderate")[0]
    curves = {
        "0_seed1": "step,env_steps,frf,frf_se,return_mean,return_se,episodes,kept\n"
        "1,2000,0.30,0.01,500,0,40,1\n2,4000,0.50,0.01,300,0,40,0\n3,6000,0.20,0.01,500,0,40,1\n",
        "1_seed2": "step,env_steps,frf,frf_se,return_mean,return_se,episodes,kept\n"
        "1,2000,0.36,0.01,500,0,40,1\n2,4000,0.10,0.01,200,0,40,0\n",
        "2_seed3": None,
    }
    afters = [0.21, 0.33, 0.03]
    for seed, ((name, curve), after) in enumerate(zip(curves.items(), afters, strict=True), 1):
        metrics = json.loads(json.dumps(template))
        metrics["seed"] = seed
        metrics["before"]["frf"] = 0.42
        metrics["after"]["frf"] = after
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.json").write_text(json.dumps(metrics))
        if curve:
            (tmp_path / name / "curve.csv").write_text(curve)
    return tmp_path, afters


def test_figure_one_holds_undone_rounds_ends_at_the_tables_frf_and_names_its_band_once(tmp_path, monkeypatch):
    import statistics

    from matplotlib.collections import PolyCollection

    from trl_unlearn.report import figures

    drawn = {}

    def keep(fig, path, *args, **kwargs):
        drawn[path.name] = fig

    monkeypatch.setattr(figures, "_save", keep)
    root, afters = sweep_with_curves(tmp_path)
    text = build_report(root)
    (ax,) = drawn["curves_cartpole.png"].axes
    (line, tail) = [ln for ln in ax.lines if len(ln.get_xdata()) and ln.get_marker() == "."]
    # An undone round is drawn at the agent the run holds: round 2 of each run went back to round 1.
    assert list(line.get_xdata()) == [0, 1, 2] and line.get_ydata()[2] == pytest.approx((0.30 + 0.36) / 2)
    # Round 3 rests on one run: drawn apart, faint, and the band stops at round 2.
    assert list(tail.get_xdata()) == [2, 3] and tail.get_alpha() < 1 and "one run" in tail.get_label()
    (band,) = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert band.get_paths()[0].vertices[:, 0].max() == 2
    # The diamond is the table's FRF after: the mean over all three runs, not the two that took rounds.
    (diamond,) = [ln for ln in ax.lines if ln.get_marker() == "D" and len(ln.get_xdata())]
    assert diamond.get_ydata()[0] == pytest.approx(statistics.fmean(afters))
    row = next(r for r in text.splitlines() if r.startswith("| ours (avoid) |"))
    assert f"| {statistics.fmean(afters):.3f} ± {statistics.pstdev(afters):.3f} |" in row
    # One band, named alike in the caption, the title and the legend; the episodes each point rests on.
    caption = next(r for r in text.splitlines() if r.startswith("**Figure 1.**"))
    assert figures.CURVE_BAND in caption and figures.CURVE_BAND in ax.get_title()
    legend = " ".join(t.get_text() for t in ax.get_legend().get_texts())
    assert "SE" not in legend and "min-max" not in ax.get_title() + legend + caption
    assert "rests on 40 fresh episodes" in ax.get_xlabel()
    numbers = [int(r.split()[1].rstrip(".*")) for r in text.splitlines() if r.startswith("**Figure ")]
    assert numbers == list(range(1, len(numbers) + 1))


def test_a_collapse_in_the_report_is_the_readmes_return_below_95_percent_of_the_start():
    from trl_unlearn.report.summary import collapsed_modes, harm_warnings
    from trl_unlearn.report.tables import collapsed

    MODES = ("sampled", "deterministic")

    def run(before, after, random, declined=None):
        return {
            "random_return": random,
            "declined": declined,
            "before": {"modes": {m: {"frf": 0.4, "return_mean": before} for m in MODES}},
            "after": {"modes": {m: {"frf": 0.4, "return_mean": after} for m in MODES}},
        }

    # Retain stability 0.985 (kept over a random policy's -500), but 6% below the start: a collapse.
    assert collapsed(run(-102, -108, -500)) and collapsed_modes(run(-102, -108, -500)) == list(MODES)
    # Retain stability 0.8 (over a random policy's 400), but within 5% of the start: none.
    assert not collapsed(run(500, 480, 400))
    for case in (run(-102, -108, -500), run(500, 480, 400), run(500, 400, 20, declined="no evidence")):
        assert collapsed(case) == any("(a collapse)" in line for line in harm_warnings(case))


def test_the_report_says_its_collapse_rule_and_its_abbreviations_in_plain_words(tmp_path, capsys):
    root, _ = sweep_with_curves(tmp_path)
    text = build_report(root, figures=False)
    assert "retain stability below 0.95" not in text
    lines = text.splitlines()
    table_end = next(i for i, r in enumerate(lines) if r.startswith("| ours (avoid) |")) + 1
    legend = lines[table_end + 1]
    assert legend.startswith("FRF: forget-region fraction") and "retain stab.: retain stability" in legend
    assert "det.: the most likely actions" in legend
    assert any(r.startswith("FRF mean [bootstrap 95% CI]:") and "FRF IQM: the interquartile mean" in r
               for r in lines)  # fmt: skip
    # Two base agents: the by-agent table says the README's rule.
    template = json.loads((root / "0_seed1" / "metrics.json").read_text())
    template["agent"] = {**template["agent"], "label": "other", "fingerprint": "0123456789ab"}
    (root / "3_other").mkdir()
    (root / "3_other" / "metrics.json").write_text(json.dumps(template))
    assert "By base agent (a collapse: a return below 95% of the start's, sampled or deterministic):" in (
        build_report(root, figures=False)
    )


def test_report_help_is_plain_text_and_a_written_report_says_where(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "``" not in capsys.readouterr().out
    root, _ = sweep_with_curves(tmp_path)
    assert main([str(root), "--no-figures"]) == 0
    out = capsys.readouterr()
    assert out.err == f"report: {root / 'report.md'}\n" and "## CartPole-v1" in out.out
    assert main([str(root), "--no-figures", "--out", str(tmp_path / "elsewhere")]) == 0
    assert capsys.readouterr().err == f"report: {tmp_path / 'elsewhere' / 'report.md'}\n"
