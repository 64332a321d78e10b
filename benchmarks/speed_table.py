"""The README's speed table, built from the latest entries of benchmarks/RESULTS.md.

    python benchmarks/speed_table.py            # rewrite the table in README.md
    python benchmarks/speed_table.py --check    # exit 1 if README.md's table is not what RESULTS.md gives

Each row is one benchmark's latest section: our figure beside its reference, measured in the
same invocation, as a ratio, with the goal, the command and the commit. Nothing here
is typed by hand: a new measurement is a new section appended by its script
(``bench_default_run.py``, ``bench_pretrain.py``), then this. ``regenerate.py --report`` runs it too.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "RESULTS.md"
README = ROOT / "README.md"
BEGIN, END = "<!-- speed table: benchmarks/speed_table.py -->", "<!-- end of speed table -->"


@dataclass
class Section:
    title: str
    command: str
    stamp: str  # "commit abc1234"
    rows: list[dict[str, str]]


def sections(text: str) -> list[Section]:
    found = []
    for block in re.split(r"^### ", text, flags=re.MULTILINE)[1:]:
        lines = block.splitlines()
        command = re.search(r"`([^`]+)`", block)
        stamp = re.search(r"(commit [^,\s]+)", block)
        table = [line for line in lines if line.startswith("|")]
        if not (command and stamp and len(table) >= 3):
            continue
        header = [cell.strip() for cell in table[0].strip("|").split("|")]
        rows = [
            dict(zip(header, (cell.strip().strip("*") for cell in line.strip("|").split("|")), strict=False))
            for line in table[2:]
        ]
        found.append(Section(lines[0].strip(), command.group(1), stamp.group(1), rows))
    return found


@dataclass
class Row:
    what: str
    title: str
    command_has: str
    figures: Callable[[dict[str, str]], tuple[str, str, str]]  # ours, reference, ratio
    goal: str
    command_lacks: str | None = None


def _pretrain(row: dict[str, str]) -> tuple[str, str, str]:
    return (
        f"{row['ours frames/s']} frames/s (compiled {row['ours compiled frames/s']})",
        f"{row['reference frames/s']} frames/s",
        f"{row['ratio']} ({row['ratio compiled']})",
    )


def _whole_run(row: dict[str, str]) -> tuple[str, str, str]:
    return f"{row['run, s']} s", f"{row['plain PPO, s']} s", row["ratio"]


ROWS = [
    Row(
        "the default run (store cached) / plain PPO training 102,400 CartPole frames",
        "A run against plain PPO for 102,400 frames (whole processes, medians)",
        "bench_default_run.py",
        _whole_run,
        "≤ 0.67",
        command_lacks="--args",
    ),
    Row(
        "`method=ours env=lunarlander` / the same",
        "A run against plain PPO for 102,400 frames (whole processes, medians)",
        "bench_default_run.py --args env=lunarlander",
        _whole_run,
        "under 180 s",
    ),
    Row(
        "pre-training, eager (`agent.compile=true`, cache warm) / plain-PyTorch PPO, CartPole, 102,400 frames",
        "Pre-training throughput (ours, eager and compiled / plain-PyTorch reference)",
        "--env CartPole-v1 --frames 102400",
        _pretrain,
        "≥ 1.0 (≥ 1.3)",
    ),
]


def latest(found: list[Section], row: Row) -> Section | None:
    matching = [
        s
        for s in found
        if s.title == row.title
        and row.command_has in s.command
        and not (row.command_lacks and row.command_lacks in s.command)
    ]
    return matching[-1] if matching else None


def table(results: str) -> str:
    found = sections(results)
    lines = [
        "| ours / reference | ours | reference | ratio | goal | command, commit |",
        "|---|---|---|---|---|---|",
    ]
    for row in ROWS:
        section = latest(found, row)
        if section is None:
            raise SystemExit(
                f"error: benchmarks/RESULTS.md has no section for {row.what!r}; run its benchmark"
            )
        ours, reference, ratio = row.figures(section.rows[-1])
        lines.append(
            f"| {row.what} | {ours} | {reference} | **{ratio}** | {row.goal} | `{section.command}`, {section.stamp} |"
        )
    return "\n".join(lines)


def with_table(readme: str, results: str) -> str:
    if BEGIN not in readme or END not in readme:
        raise SystemExit(f"error: README.md has no speed table markers ({BEGIN} ... {END})")
    head, rest = readme.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{table(results)}\n{END}{tail}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 if README.md differs")
    args = parser.parse_args()
    readme, results = README.read_text(), RESULTS.read_text()
    built = with_table(readme, results)
    if args.check:
        if built != readme:
            print(
                "README.md's speed table is not what benchmarks/RESULTS.md gives: run python benchmarks/speed_table.py"
            )
            return 1
        print("README.md's speed table is current")
        return 0
    README.write_text(built)
    print(table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
