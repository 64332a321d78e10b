"""The README's speed table is what benchmarks/RESULTS.md's latest entries say, never typed by hand."""

import importlib.util
import sys

from tests.conftest import ROOT

spec = importlib.util.spec_from_file_location("speed_table", ROOT / "benchmarks" / "speed_table.py")
speed_table = sys.modules["speed_table"] = importlib.util.module_from_spec(spec)
spec.loader.exec_module(speed_table)

ENTRY = """
### A run against plain PPO for 102,400 frames (whole processes, medians)

`python benchmarks/bench_default_run.py --pairs {pairs}`
x86_64, 2 cores, python 3.11.7, torch 2.13.0+cpu, 1 torch thread(s), commit {commit}, 2026-12-24 20:00

| run, s | plain PPO, s | ratio | pairs |
|---|---|---|---|
| {run} | 30.0 | {ratio} | {pairs} |
"""


def test_the_readme_speed_table_is_built_from_the_committed_results():
    readme = (ROOT / "README.md").read_text()
    assert speed_table.with_table(readme, speed_table.RESULTS.read_text()) == readme, (
        "run python benchmarks/speed_table.py"
    )


def test_a_row_takes_the_latest_entry_of_its_benchmark_and_names_its_command_and_commit():
    results = (
        ENTRY.format(pairs=3, commit="aaaaaaa", run="18.0", ratio="0.60")
        + ENTRY.format(pairs=1, commit="bbbbbbb", run="15.0", ratio="0.50")
        + ENTRY.replace("--pairs", "--args env=lunarlander --pairs").format(
            pairs=1, commit="ccccccc", run="150.0", ratio="5.00"
        )
    )
    found = speed_table.sections(results)
    default, lunarlander = (speed_table.latest(found, row) for row in speed_table.ROWS[:2])
    assert default.stamp == "commit bbbbbbb" and default.rows[-1]["ratio"] == "0.50"
    assert lunarlander.stamp == "commit ccccccc" and lunarlander.rows[-1]["run, s"] == "150.0"
    assert speed_table.latest(found, speed_table.ROWS[2]) is None  # no pre-training entry here
