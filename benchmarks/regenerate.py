"""Rerun the README's headline results, say which numbers moved, and which results are stale.

    python benchmarks/regenerate.py --stale             # no rerun: whose code changed since it was measured
    python benchmarks/regenerate.py                     # rerun every headline into a scratch folder, list moves
    python benchmarks/regenerate.py default heldout_c   # some of them
    python benchmarks/regenerate.py --write             # rerun, then replace the committed results

A headline is a folder of ``benchmarks/results/`` and the command that fills it, with a
``report.md`` and figures drawn from its runs (``python -m trl_unlearn.report``); its
``measured.json`` records the commit, machine, date and minutes of the run that made it.
A rerun compares every run's FRF (3 decimals) and return (1 decimal) before and after in
both action modes, and whether it declined or stopped, with the committed ``metrics.json``
of the same method, seed and agent, and prints each number that moved. ``--stale`` says,
per headline, whether the code it runs (every ``trl_unlearn`` module a run can import but the
report, figures and paper.py; ``conf/``; the pins; its scripts) differs from the commit it was
measured at. ``--write``
needs a clean tree, so that the commit it records is the code that ran; run it from a clean
clone (``README.md``, "Results"), then copy the folders back.
"""

from __future__ import annotations

import argparse
import ast
import datetime
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from omegaconf import OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine_line

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
# The report and figures only draw a run's numbers (paper.py: the paper's numbers and the
# observation names they show); the rest of what a run loads, its configs and pins make them.
DRAWING = ("trl_unlearn/report.py", "trl_unlearn/figures.py", "trl_unlearn/paper.py")
SETTINGS = ("conf", "pyproject.toml", "constraints.txt", "trl_unlearn/pretrained")
HELDOUT = ("benchmarks/heldout.sh", "benchmarks/heldout_table.py", "benchmarks/make_pool.py")
# Per-run copies no result needs (the .gitignore rules of benchmarks/results, and the per-run pictures).
NOT_KEPT = shutil.ignore_patterns(
    "agent.pt", "config.yaml", "hydra.yaml", "logs", "*.log", "curve.png", "occupancy.png"
)


@dataclass(frozen=True)
class Headline:
    command: str
    """shell command, run at the repository root; ``{out}`` is the folder it writes"""
    scripts: tuple[str, ...]
    """files besides the code a run loads whose change makes the result stale"""
    minutes: int
    """about how long it takes on the machine of the README (2 cores)"""


HEADLINES = {
    "default_run": Headline("python -m trl_unlearn hydra.run.dir={out} progress=false", (), 2),
    "heldout_b": Headline(
        'SEEDS="106 107 108 109" POLE_SEEDS=42 OUT={out} bash benchmarks/heldout.sh', HELDOUT, 25
    ),
    "heldout_c": Headline(
        'SEEDS="110 111 112 113" POLE_SEEDS=42 OUT={out} bash benchmarks/heldout.sh', HELDOUT, 25
    ),
    "heldout_d": Headline(
        'SEEDS="114 115 116 117" POLE_SEEDS=42 OUT={out} bash benchmarks/heldout.sh', HELDOUT, 15
    ),
    "heldout_d_offline": Headline(
        'METHOD=avoid_offline SEEDS="114 115 116 117" POLE_SEEDS=42 OUT={out} bash benchmarks/heldout.sh',
        HELDOUT,
        15,
    ),
    "do_no_harm": Headline(
        "OUT={out} bash benchmarks/do_no_harm.sh",
        ("benchmarks/do_no_harm.sh", "benchmarks/heldout_table.py", "benchmarks/results/pool/agents"),
        25,
    ),
    "behaviours": Headline(
        "OUT={out} bash benchmarks/behaviours.sh",
        ("benchmarks/behaviours.sh", "benchmarks/heldout_table.py"),
        20,
    ),
    "behaviours_heldout": Headline(
        "OUT={out} bash benchmarks/behaviours_heldout.sh",
        ("benchmarks/behaviours_heldout.sh", "benchmarks/heldout_table.py", "benchmarks/make_pool.py"),
        15,
    ),
    "paper_cartpole": Headline(
        "python -m trl_unlearn -m experiment=paper_cartpole progress=false hydra.sweep.dir={out}", (), 9
    ),
}
MODES = ("sampled", "deterministic")


def git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)


def measured(name: str) -> dict | None:
    path = RESULTS / name / "measured.json"
    return json.loads(path.read_text()) if path.is_file() else None


def _module_file(name: str) -> Path | None:
    path = ROOT / Path(*name.split("."))
    for candidate in (path / "__init__.py", path.with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None


def run_code() -> list[str]:
    """The package's files a run can load: every ``trl_unlearn`` import, at any depth of any
    function, reached from ``python -m trl_unlearn`` and from the configs' ``_target_``s.

    A module nothing in a run imports (a new one, say) cannot change its numbers."""
    targets = re.findall(
        r"_target_:\s*(trl_unlearn[\w.]*)", " ".join(p.read_text() for p in ROOT.glob("conf/**/*.yaml"))
    )
    pending = ["trl_unlearn.__main__", *(t.rsplit(".", 1)[0] for t in targets)]
    seen: dict[str, Path] = {}
    while pending:
        name = pending.pop()
        parts = name.split(".")
        # Importing a.b.c runs a/__init__ and a/b/__init__ first.
        for depth in range(1, len(parts) + 1):
            module = ".".join(parts[:depth])
            path = _module_file(module)
            if path is None or module in seen:
                continue
            seen[module] = path
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    pending += [a.name for a in node.names if a.name.startswith("trl_unlearn")]
                elif (
                    isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("trl_unlearn")
                ):
                    pending += [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
    files = {str(path.relative_to(ROOT)) for path in seen.values()}
    return sorted(files - set(DRAWING))


def changed_since(commit: str, headline: Headline) -> list[str]:
    """The files of the code a headline runs that differ between ``commit`` and the working tree.

    A config whose values and Hydra package line are the same (its other comments changed)
    has not changed: a comment cannot move a number."""
    diff = git("diff", "--name-only", commit, "--", *run_code(), *SETTINGS, *headline.scripts)
    if diff.returncode != 0:
        return [f"(commit {commit} is not in this clone's history)"]
    return [path for path in diff.stdout.split() if not _same_config(commit, path)]


def _same_config(commit: str, path: str) -> bool:
    if not path.endswith(".yaml") or not (ROOT / path).is_file():
        return False
    before = git("show", f"{commit}:{path}")
    if before.returncode != 0:
        return False
    return _config_meaning(before.stdout) == _config_meaning((ROOT / path).read_text())


def _config_meaning(text: str) -> tuple:
    package = [line for line in text.splitlines() if line.startswith("# @package")]
    return package, OmegaConf.to_container(OmegaConf.create(text))


def run_key(metrics: dict) -> str:
    preset = metrics.get("method_config", {}).get("preset") or metrics["method"]
    # Runs from before agents had labels name their agent by its training seed.
    agent = metrics["agent"].get("label", metrics.get("base_seed"))
    return f"{preset}, seed {metrics['seed']}, agent {agent}, region {metrics['region']!r}"


def numbers(metrics: dict) -> dict[str, str]:
    shown = {}
    for when in ("before", "after"):
        for mode in MODES:
            values = metrics[when]["modes"][mode]
            shown[f"{when} FRF {mode}"] = f"{values['frf']:.3f}"
            shown[f"{when} return {mode}"] = f"{values['return_mean']:.1f}"
    # Agents trained into the cache by older code would otherwise go unnoticed.
    shown["agent fingerprint"] = str(metrics["agent"].get("fingerprint"))
    shown["declined"] = str(bool(metrics.get("declined")))
    shown["stopped"] = str(bool(metrics.get("stopped")))
    return shown


def runs(folder: Path) -> dict[str, dict[str, str]]:
    found = {}
    for path in sorted(folder.rglob("metrics.json")):
        if not (path.parent / "error.txt").exists():
            metrics = json.loads(path.read_text())
            key = run_key(metrics)
            if key in found:
                raise SystemExit(
                    f"error: two runs under {folder} are both {key}; the comparison needs one each"
                )
            found[key] = numbers(metrics)
    return found


def moves(committed: dict, rerun: dict) -> list[str]:
    lines = []
    for key in sorted(committed.keys() | rerun.keys()):
        if key not in rerun:
            lines.append(f"  {key}: missing from the rerun")
        elif key not in committed:
            lines.append(f"  {key}: new (not in the committed results)")
        else:
            lines += [
                f"  {key}: {field} {committed[key][field]} -> {value}"
                for field, value in rerun[key].items()
                if committed[key].get(field) != value
            ]
    return lines


def write(name: str, out: Path, headline: Headline, commit: str, minutes: float) -> None:
    target = RESULTS / name
    target.mkdir(parents=True, exist_ok=True)
    # The run folders are replaced whole (a renamed job leaves no old copy); files the rerun
    # does not write (the folder's README, measured agents) stay.
    for entry in target.iterdir():
        if entry.is_dir():
            shutil.rmtree(entry)
    for entry in out.iterdir():
        destination = target / entry.name
        if entry.is_dir():
            shutil.copytree(entry, destination, ignore=NOT_KEPT)
        elif not NOT_KEPT(str(out), [entry.name]):
            shutil.copy2(entry, destination)
    record = {
        "commit": commit,
        "command": headline.command.format(out=f"benchmarks/results/{name}"),
        "machine": machine_line(),
        "date": datetime.date.today().isoformat(),
        "minutes": round(minutes, 1),
    }
    (target / "measured.json").write_text(json.dumps(record, indent=2) + "\n")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"headlines (default: all of {', '.join(HEADLINES)})")
    parser.add_argument("--stale", action="store_true", help="only say which headlines are stale")
    parser.add_argument("--write", action="store_true", help="replace the committed results with the rerun")
    parser.add_argument("--scratch", type=Path, help="where reruns go (default: a new temporary folder)")
    parser.add_argument("--force", action="store_true", help="--write even when committed runs are missing")
    args = parser.parse_args()
    names = args.names or list(HEADLINES)
    unknown = [name for name in names if name not in HEADLINES]
    if unknown:
        print(f"error: no headline named {', '.join(unknown)}; choose from {', '.join(HEADLINES)}")
        return 2
    stale = 0
    for name in names:
        record = measured(name)
        changed = changed_since(record["commit"], HEADLINES[name]) if record else ["(never measured)"]
        stale += bool(changed)
        where = f"measured at {record['commit']} on {record['date']}" if record else "not measured"
        state = (
            f"stale: {', '.join(changed[:5])}{' ...' if len(changed) > 5 else ''}" if changed else "current"
        )
        print(f"{name}: {where}; {state}")
    if args.stale:
        return 1 if stale else 0
    dirty = git(
        "status", "--porcelain", "--untracked-files=no", "--", "trl_unlearn", *SETTINGS, "benchmarks"
    ).stdout.strip()
    if args.write and dirty:
        print(
            "error: --write records the commit as the code that ran; commit first, or run from a clean clone"
        )
        return 2
    commit = git("rev-parse", "--short", "HEAD").stdout.strip()
    scratch = args.scratch or Path(tempfile.mkdtemp(prefix="regenerate-"))
    moved_total = 0
    for name in names:
        headline = HEADLINES[name]
        out = (scratch / name).resolve()
        if out.exists():
            shutil.rmtree(out)
        print(f"\n== {name} (about {headline.minutes} min): {headline.command.format(out=out)}", flush=True)
        start = time.perf_counter()
        subprocess.run(headline.command.format(out=out), shell=True, cwd=ROOT, check=True)
        minutes = (time.perf_counter() - start) / 60
        # Every headline folder gets a report and figures drawn from its runs.
        subprocess.run([sys.executable, "-m", "trl_unlearn.report", str(out)], cwd=ROOT, check=True)
        rerun = runs(out)
        moved = moves(runs(RESULTS / name), rerun)
        moved_total += len(moved)
        print(f"{name}: {len(rerun)} runs in {minutes:.1f} min; {len(moved)} numbers moved")
        print("\n".join(moved))
        lost = [line for line in moved if line.endswith("missing from the rerun")]
        if args.write and not rerun:
            raise SystemExit(f"error: the rerun of {name} in {out} holds no finished run; nothing written")
        if args.write and lost and not args.force:
            print(
                f"error: {len(lost)} committed runs of {name} are missing from the rerun; not written (--force writes)"
            )
            return 2
        if args.write:
            write(name, out, headline, commit, minutes)
            print(f"{name}: written to benchmarks/results/{name} (commit {commit})")
    print(
        f"\n{moved_total} numbers moved in all, at commit {commit}{' (uncommitted changes)' if dirty else ''}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
