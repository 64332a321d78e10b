"""Check the README's headline results with one canary run each, rebuild their reports from their rows, rerun them.

    python benchmarks/regenerate.py --check             # a canary per headline (about 10 min): current or moved
    python benchmarks/regenerate.py --check heldout_c   # some of them
    python benchmarks/regenerate.py --report            # report.md, figures and table.md again, from the rows
    python benchmarks/regenerate.py --report pool_comparison --out /tmp/r   # any folder's, into /tmp/r/<folder>
    python benchmarks/regenerate.py                     # rerun every headline into a scratch folder, list moves
    python benchmarks/regenerate.py --write heldout_c   # rerun, then replace the committed results

A headline is a folder of ``benchmarks/results/`` and the command that fills it. The folder holds
its runs as rows (``runs.jsonl``: a run's metrics.json a line, ``compact_results.py``), the
``report.md`` and figures drawn from them (``python -m trl_unlearn.report``), its ``table.md``
where it has one, and ``measured.json``: the commit, machine, date and minutes of the run that
made it. ``--report`` rebuilds the report, figures and table from the rows alone (the rows are
written back as run folders in a temporary folder, which the report reads).

``--check`` is how a headline is known to be current: each headline names one canary, the
cheapest job of its command that runs its code path at its full settings (one seed, one agent),
with the minutes it takes on the README's machine. The canaries are run from a clean clone of
HEAD (uncommitted changes are not checked), each with a fresh cache (its store is collected
again; the agents are read from the cache's ``pool/``, ``$TRL_UNLEARN_CACHE`` or
``~/.cache/trl_unlearn``), and each is compared with its committed row: the FRF (3 decimals) and
return (1 decimal) before and after in both action modes, whether it declined, its env and
gradient steps, and its agent's weights. A headline whose canary matches is ``current``; one
that ``moved`` is rerun (``--write``), never guessed at. The exit status is 1 when any moved or
could not run. ``--stale`` (the rule that a change to any file a run imports made every headline
stale) is gone: it now runs ``--check``.

A rerun compares every run, as ``--check`` does, with the committed row of the same method, seed,
agent and region, and prints each number that moved. ``--write`` needs a clean tree, so that the
commit it records is the code that ran; run it from a clean clone (``README.md``, "Results"),
then copy the folders back. It writes the rerun's rows, report, figures and table, never its run
folders.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine_line
from compact_results import (
    ROWS,
    expand,
    make_row,
    quantise_figures,
    read_rows,
    rows_file,
    run_folders,
    write_rows,
)

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
MODES = ("sampled", "deterministic")
# What the scripts run every job of the held-out sets with (benchmarks/heldout.sh).
HELDOUT_JOB = ("eval.episodes=200", "eval.every=1000", "progress=false")
SHIPPED_44 = "trl_unlearn/pretrained/CartPole-v1-seed44-047e372d25a7.pt"


@dataclass(frozen=True)
class Canary:
    run: str
    """the committed row it reruns (its ``run``)"""
    overrides: tuple[str, ...]
    """that job as the headline's command runs it today; ``{pool}`` is the cache's pool folder"""
    minutes: float
    """about how long it takes on the README's machine (2 cores), one job at a time"""
    rows: str | None = None
    """the folder's rows file that holds it, where that is not its ``runs.jsonl``"""
    agent: str | None = None
    """its agent's label, where runs of several agents share the run's name (a set run in parts)"""


@dataclass(frozen=True)
class Headline:
    command: str
    """shell command, run at the repository root; ``{out}`` is the folder it writes"""
    minutes: int
    """about how long it takes on the machine of the README (2 cores)"""
    canary: Canary
    table: str | None = None
    """the command that writes its table.md from its rows (``{rows}``), if it has one"""
    report: bool = True
    """whether ``--report`` draws a report.md and figures from its rows (else its table.md is the report)"""
    historical: str = ""
    """why its canary cannot run any more (its agents were not kept); ``--check`` lists it apart"""


def _heldout(seeds: str, method: str = "avoid") -> str:
    prefix = f"METHOD={method} " if method != "avoid" else ""
    return f'{prefix}SEEDS="{seeds}" POLE_SEEDS=42 OUT={{out}} bash benchmarks/heldout.sh'


# The held-out agents of the default's headlines, committed beside their rows so that their canaries
# run on any machine (the agents of 0.2.0's sets were not kept, nor can PPO retrain them bit for bit).
ONLINE_AGENT = "benchmarks/results/heldout_ours_208_211/agents/CartPole-v1-seed209-301k.pt"
LIVES_IN_AGENT = "benchmarks/results/heldout_ours_204_207/agents/CartPole-v1-seed204-501k.pt"

HEADLINES = {
    "heldout_ours_208_211": Headline(
        'SEEDS="208 209 210 211" OUT={out} bash benchmarks/heldout_ours.sh',
        180,
        Canary(
            "cart_right/0_online_seed42",
            ("method=ours", "seed=42", f"agent.path={ONLINE_AGENT}", "eval.episodes=200", "progress=false"),
            1.5,
            agent="209@301k",
        ),
        "python benchmarks/heldout_table.py {rows} --goals 0.2 0.5 --costs",
        report=False,
    ),
    "heldout_ours_204_207": Headline(
        "OUT={out} bash benchmarks/heldout_lives_in.sh",
        30,
        Canary(
            "lives_in/2_input_edit_seed42",
            (
                "method=input_edit",
                "method.env_steps=50000",
                "seed=42",
                f"agent.path={LIVES_IN_AGENT}",
                "eval.episodes=200",
                "progress=false",
            ),
            1.5,
            rows="lives_in.jsonl.gz",
        ),
        report=False,
    ),
    "default_run": Headline(
        "python -m trl_unlearn hydra.run.dir={out} progress=false",
        2,
        Canary(".", ("progress=false",), 1.0),
    ),
    "heldout_b": Headline(
        _heldout("106 107 108 109"),
        25,
        Canary(
            "cart_right/4_avoid_seed42",
            ("method=avoid", "seed=42", "agent.path={pool}/CartPole-v1-seed108-301k.pt", *HELDOUT_JOB),
            1.1,
        ),
        "python benchmarks/heldout_table.py {rows}",
        historical="its held-out agents (seeds 106-117, trained at 0.2.0) were not kept and PPO does not retrain them bit for bit",
    ),
    "heldout_c": Headline(
        _heldout("110 111 112 113"),
        25,
        Canary(
            "cart_right/7_avoid_seed42",
            ("method=avoid", "seed=42", "agent.path={pool}/CartPole-v1-seed113-501k.pt", *HELDOUT_JOB),
            1.1,
        ),
        "python benchmarks/heldout_table.py {rows}",
        historical="its held-out agents (seeds 106-117, trained at 0.2.0) were not kept and PPO does not retrain them bit for bit",
    ),
    "heldout_d": Headline(
        _heldout("114 115 116 117"),
        15,
        Canary(
            "cart_right/0_avoid_seed42",
            ("method=avoid", "seed=42", "agent.path={pool}/CartPole-v1-seed114-301k.pt", *HELDOUT_JOB),
            1.1,
        ),
        "python benchmarks/heldout_table.py {rows}",
        historical="its held-out agents (seeds 106-117, trained at 0.2.0) were not kept and PPO does not retrain them bit for bit",
    ),
    "heldout_d_offline": Headline(
        _heldout("114 115 116 117", "avoid_offline"),
        15,
        Canary(
            "cart_right/1_avoid_seed42",
            (
                "method=avoid_offline",
                "seed=42",
                "agent.path={pool}/CartPole-v1-seed114-501k.pt",
                *HELDOUT_JOB,
            ),
            1.2,
        ),
        "python benchmarks/heldout_table.py {rows}",
        historical="its held-out agents (seeds 106-117, trained at 0.2.0) were not kept and PPO does not retrain them bit for bit",
    ),
    "do_no_harm": Headline(
        "OUT={out} bash benchmarks/do_no_harm.sh",
        25,
        Canary(
            "pool_moderate/0_avoid_seed42",
            ("method=avoid", "seed=42", f"agent.path={SHIPPED_44}", *HELDOUT_JOB),
            1.2,
        ),
        "python benchmarks/heldout_table.py {rows}",
    ),
    "behaviours": Headline(
        "OUT={out} bash benchmarks/behaviours.sh",
        20,
        Canary(
            "cartpole_20_steps_on_the_right/0_avoid_seed42",
            ("method=avoid", "region.expr='for 20 steps: cart_position > 0'", "seed=42", *HELDOUT_JOB),
            0.8,
        ),
        "python benchmarks/heldout_table.py {rows}",
    ),
    "behaviours_heldout": Headline(
        "OUT={out} bash benchmarks/behaviours_heldout.sh",
        15,
        Canary(
            "20_steps_on_the_right/0_avoid_seed42",
            (
                "method=avoid",
                "region.expr='for 20 steps: cart_position > 0'",
                "agent.path={pool}/CartPole-v1-seed110-301k.pt",
                "seed=42",
                *HELDOUT_JOB,
            ),
            1.2,
        ),
        "python benchmarks/heldout_table.py {rows}",
        historical="its held-out agents (seeds 106-117, trained at 0.2.0) were not kept and PPO does not retrain them bit for bit",
    ),
    "paper_cartpole": Headline(
        "python -m trl_unlearn -m experiment=paper_cartpole progress=false hydra.sweep.dir={out}",
        9,
        Canary(
            "0_ours_seed42",
            ("method=paper", "seed=42", "experiment=paper_cartpole", "progress=false", "hydra.mode=RUN"),
            0.5,
        ),
    ),
}


def git(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True)


def measured(name: str) -> dict | None:
    path = RESULTS / name / "measured.json"
    return json.loads(path.read_text()) if path.is_file() else None


def run_key(metrics: dict) -> str:
    preset = metrics.get("method_config", {}).get("preset") or metrics["method"]
    # Runs from before agents had labels name their agent by its training seed.
    agent = metrics["agent"].get("label", metrics.get("base_seed"))
    return f"{preset}, seed {metrics['seed']}, agent {agent}, region {metrics['region']!r}"


def numbers(metrics: dict) -> dict[str, str]:
    """What a rerun or a canary must give again, at the precision the tables show."""
    shown = {}
    for when in ("before", "after"):
        for mode in MODES:
            values = metrics[when]["modes"][mode]
            shown[f"{when} FRF {mode}"] = f"{values['frf']:.3f}"
            shown[f"{when} return {mode}"] = f"{values['return_mean']:.1f}"
    shown["declined"] = str(bool(metrics.get("declined")))
    shown["stopped"] = str(bool(metrics.get("stopped")))
    for key in ("env_steps", "gradient_steps"):
        if key in metrics:
            shown[key.replace("_", " ")] = str(metrics[key])
    # Agents trained into the cache by other code would otherwise go unnoticed.
    shown["agent fingerprint"] = str(metrics["agent"].get("fingerprint"))
    if metrics["agent"].get("content_hash"):
        shown["agent weights"] = metrics["agent"]["content_hash"][:12]
    return shown


def runs(folder: Path) -> dict[str, dict[str, str]]:
    """The numbers of every finished run of a folder (its rows, or its run folders), by run."""
    found = {}
    for metrics in read_rows(folder):
        key = run_key(metrics)
        if key in found:
            raise SystemExit(f"error: two runs under {folder} are both {key}; the comparison needs one each")
        found[key] = numbers(metrics)
    return found


def differences(committed: dict[str, str], rerun: dict[str, str]) -> list[str]:
    """``field before -> after`` for each number of ``committed`` that ``rerun`` gives otherwise."""
    return [
        f"{field} {value} -> {rerun.get(field, 'missing')}"
        for field, value in committed.items()
        if rerun.get(field) != value
    ]


def moves(committed: dict, rerun: dict) -> list[str]:
    lines = []
    for key in sorted(committed.keys() | rerun.keys()):
        if key not in rerun:
            lines.append(f"  {key}: missing from the rerun")
        elif key not in committed:
            lines.append(f"  {key}: new (not in the committed results)")
        else:
            lines += [f"  {key}: {line}" for line in differences(committed[key], rerun[key])]
    return lines


# --- the canaries ---------------------------------------------------------------------------


def pool_folder() -> Path:
    return Path(os.environ.get("TRL_UNLEARN_CACHE", "~/.cache/trl_unlearn")).expanduser() / "pool"


def canary_row(name: str) -> dict:
    canary = HEADLINES[name].canary
    source = RESULTS / name / canary.rows if canary.rows else RESULTS / name
    for row in read_rows(source):
        if row["run"] == canary.run and canary.agent in (None, row["agent"].get("label")):
            return row
    raise SystemExit(
        f"error: {name}'s canary {canary.run} is not a committed row of benchmarks/results/{name}"
    )


def canary_overrides(name: str, pool: Path) -> list[str]:
    return [o.format(pool=pool) for o in HEADLINES[name].canary.overrides]


def run_canary(name: str, clone: Path, scratch: Path, pool: Path) -> tuple[str, str, float]:
    """(state, what, minutes) of the headline's canary: ``current``, ``moved`` or ``not run``."""
    committed = canary_row(name)
    overrides = canary_overrides(name, pool)
    for override in overrides:
        if override.startswith("agent.path="):
            agent = Path(override.split("=", 1)[1])
            if not (agent if agent.is_absolute() else clone / agent).is_file():
                hint = "train it: python benchmarks/make_pool.py --seeds <seed> --first 300000 --every 100000"
                return "not run", f"its agent {agent} is not in the cache ({hint})", 0.0
    out = scratch / name
    shutil.rmtree(out, ignore_errors=True)
    environment = {**os.environ, "PYTHONPATH": str(clone), "TRL_UNLEARN_CACHE": str(scratch / "cache")}
    start = time.perf_counter()
    with (scratch / f"{name}.log").open("w") as log:
        result = subprocess.run(
            [sys.executable, "-m", "trl_unlearn", *overrides, f"hydra.run.dir={out}"],
            cwd=clone,
            env=environment,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    minutes = (time.perf_counter() - start) / 60
    if result.returncode != 0 or not (out / "metrics.json").is_file():
        last = (scratch / f"{name}.log").read_text().strip().splitlines()[-1:] or ["no output"]
        return "not run", f"the job failed ({last[0]}; {scratch / name}.log)", minutes
    rerun = make_row(out, out)
    moved = differences(numbers(committed), numbers(rerun))
    if moved and rerun["method"] != committed["method"]:
        # Which method the command runs changed (a new default): what moved says so first.
        moved.insert(0, f"ran {rerun['method']} (measured: {committed['method']})")
    return ("moved", "; ".join(moved), minutes) if moved else ("current", "", minutes)


def check(names: list[str], scratch: Path, jobs: int) -> int:
    clone = scratch / "clone"
    shutil.rmtree(clone, ignore_errors=True)
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    commit = git("rev-parse", "--short", "HEAD", cwd=clone).stdout.strip()
    dirty = git("status", "--porcelain", "--untracked-files=no", "--", "trl_unlearn", "conf").stdout.strip()
    pool = pool_folder()
    expected = sum(HEADLINES[name].canary.minutes for name in names)
    print(
        f"canaries of {len(names)} headlines at {commit} (a clean clone{'; the uncommitted changes are not checked' if dirty else ''}), "
        f"about {expected:.0f} min one at a time, {jobs} at a time here; agents from {pool}",
        flush=True,
    )
    start = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as pool_of_jobs:
        outcomes = dict(
            zip(
                names,
                pool_of_jobs.map(lambda name: run_canary(name, clone, scratch, pool), names),
                strict=True,
            )
        )
    bad = 0
    for name in names:
        state, what, minutes = outcomes[name]
        bad += state != "current"
        took = f" ({minutes:.1f} min; expected {HEADLINES[name].canary.minutes})" if minutes else ""
        print(f"{name}: {state}{': ' + what if what else ''}{took}")
    print(
        f"{len(names) - bad} of {len(names)} current, in {(time.perf_counter() - start) / 60:.1f} min; runs in {scratch}"
    )
    return 1 if bad else 0


# --- reports from rows ----------------------------------------------------------------------


def report_from_rows(folder: Path, out: Path, table: str | None = None) -> None:
    """``report.md`` and figures of a results folder, drawn from its rows into ``out``; its
    ``table.md`` too when a command for it is given."""
    rows = read_rows(folder, failed=True)
    if not rows:
        raise SystemExit(f"error: {folder} holds no rows")
    runs_dir = Path(tempfile.gettempdir()) / "regenerate-rows" / folder.name
    shutil.rmtree(runs_dir, ignore_errors=True)
    expand(rows, runs_dir)
    out.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [sys.executable, "-m", "trl_unlearn.report", str(runs_dir), "--out", str(out)],
        cwd=ROOT,
        check=True,
        stdout=subprocess.DEVNULL,
    )
    quantise_figures(out)
    if table:
        text = subprocess.run(
            table.format(rows=rows_file(folder)),
            shell=True,
            cwd=ROOT,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        (out / "table.md").write_text(text)
    shutil.rmtree(runs_dir, ignore_errors=True)


# --- reruns ---------------------------------------------------------------------------------


def rows_of_rerun(out: Path) -> list[dict]:
    """A rerun's rows: those its script wrote (``runs.jsonl``), or those of its run folders."""
    if (out / ROWS).is_file():
        return read_rows(out / ROWS, failed=True)
    return [make_row(folder, out) for folder in run_folders(out)]


def write(name: str, out: Path, headline: Headline, commit: str, minutes: float) -> None:
    """Replace the committed rows, report, figures and table of ``name`` by the rerun's; the
    folder's other files (its README, the measured agents) stay."""
    target = RESULTS / name
    target.mkdir(parents=True, exist_ok=True)
    for stale in [*target.glob("*.png"), *target.glob("runs.jsonl*")]:
        stale.unlink()
    write_rows(rows_of_rerun(out), target / ROWS)
    for made in ("report.md", "table.md", *(p.name for p in out.glob("*.png"))):
        if (out / made).is_file():
            shutil.copy2(out / made, target / made)
    quantise_figures(target)
    record = {
        "commit": commit,
        "command": headline.command.format(out=f"benchmarks/results/{name}"),
        "machine": machine_line(),
        "date": datetime.date.today().isoformat(),
        "minutes": round(minutes, 1),
    }
    (target / "measured.json").write_text(json.dumps(record, indent=2) + "\n")


def rerun(names: list[str], args) -> int:
    dirty = git(
        "status",
        "--porcelain",
        "--untracked-files=no",
        "--",
        "trl_unlearn",
        "conf",
        "pyproject.toml",
        "benchmarks",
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
        now = runs(out)
        moved = moves(runs(RESULTS / name), now)
        moved_total += len(moved)
        print(f"{name}: {len(now)} runs in {minutes:.1f} min; {len(moved)} numbers moved")
        print("\n".join(moved))
        lost = [line for line in moved if line.endswith("missing from the rerun")]
        if args.write and not now:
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"headlines (default: all of {', '.join(HEADLINES)})")
    parser.add_argument("--check", action="store_true", help="run each headline's canary: current or moved")
    parser.add_argument(
        "--stale", action="store_true", help="the same as --check (the file-touch rule is gone)"
    )
    parser.add_argument(
        "--jobs", type=int, default=2, help="canaries at a time (default 2, the sweeps' n_jobs)"
    )
    parser.add_argument(
        "--report",
        action="store_true",
        help="rebuild report.md, figures and table.md from the rows (with no names, the README speed table too)",
    )
    parser.add_argument(
        "--out", type=Path, help="with --report: write OUT/<folder>/ instead of the folder itself"
    )
    parser.add_argument("--write", action="store_true", help="replace the committed results with the rerun")
    parser.add_argument(
        "--scratch", type=Path, help="where reruns and canaries go (default: a new temporary folder)"
    )
    parser.add_argument("--force", action="store_true", help="--write even when committed runs are missing")
    args = parser.parse_args()
    if args.report:
        # Any folder of benchmarks/results with rows, headline or not.
        for name in args.names or [name for name, headline in HEADLINES.items() if headline.report]:
            folder = RESULTS / name
            if not folder.is_dir():
                print(f"error: no folder benchmarks/results/{name}")
                return 2
            table = HEADLINES[name].table if name in HEADLINES else None
            report_from_rows(folder, args.out / name if args.out else folder, table)
            print(
                f"{name}: report.md{', table.md' if table else ''} and figures from {rows_file(folder).name}"
            )
        if not args.names and not args.out:
            subprocess.run([sys.executable, str(ROOT / "benchmarks" / "speed_table.py")], check=True)
        return 0
    names = args.names or list(HEADLINES)
    unknown = [name for name in names if name not in HEADLINES]
    if unknown:
        print(f"error: no headline named {', '.join(unknown)}; choose from {', '.join(HEADLINES)}")
        return 2
    if args.check or args.stale:
        if not args.names:
            for name, headline in HEADLINES.items():
                if headline.historical:
                    print(f"{name}: historical, not checked: {headline.historical}")
            names = [name for name in names if not HEADLINES[name].historical]
        scratch = (args.scratch or Path(tempfile.mkdtemp(prefix="canaries-"))).resolve()
        scratch.mkdir(parents=True, exist_ok=True)
        return check(names, scratch, args.jobs)
    return rerun(names, args)


if __name__ == "__main__":
    sys.exit(main())
