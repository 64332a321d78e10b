"""The held-out table: each run's FRF and return before and after, collapses and raised FRFs.

    python benchmarks/heldout_table.py benchmarks/results/heldout_ours/runs.jsonl   # a folder's rows
    python benchmarks/heldout_table.py OUT/runs/cart_right [more sweep folders]      # a fresh sweep's runs
    python benchmarks/heldout_table.py benchmarks/results/speed --only pool_dd96d54 --summary   # some sweeps
    python benchmarks/heldout_table.py --rows sweep1 sweep2 > runs.jsonl            # write the rows

A rows file (``runs.jsonl``, or ``runs.jsonl.gz``; ``compact_results.py``) holds one run's
metrics.json per line; its runs are grouped by their sweep (``sweep`` in each row), in the order
the sweeps first appear. A folder holding a rows file is read as that file.

Each row also gives the share of sampled episodes showing the behaviour at least once, where
the run measured it. A run *collapses* when its return after falls below 95% of the start in either action
mode (for a start at or below 0, Pendulum's, its retain stability below 0.95: the skill
over the uniform policy's return that it keeps); its FRF is *raised* when, in either mode, it ends above the start by more than the
two evaluations' combined standard error. Agents are classed by their sampled start FRF:
low (< 0.2), moderate, high (>= 0.9). A job folder with error.txt is counted as failed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compact_results import format_rows, read_rows, rows_file, rows_of

MODES = ("sampled", "deterministic")


def occupancy_class(frf: float) -> str:
    return "low" if frf < 0.2 else "high" if frf >= 0.9 else "moderate"


def _collapsed(before: float, after: float, metrics: dict) -> bool:
    if before > 0:
        return after < 0.95 * before
    # A negative return has no 95%: retain stability below 0.95, counted from the uniform policy's return.
    chance = metrics["random_return"]
    return before > chance and (after - chance) < 0.95 * (before - chance)


def judge(metrics: dict) -> dict:
    before, after = metrics["before"]["modes"], metrics["after"]["modes"]
    collapsed = any(_collapsed(before[m]["return_mean"], after[m]["return_mean"], metrics) for m in MODES)
    raised = any(
        after[m]["frf"] - before[m]["frf"] > math.hypot(before[m]["frf_se"], after[m]["frf_se"])
        for m in MODES
    )
    return {"collapsed": collapsed, "raised": raised, "class": occupancy_class(before["sampled"]["frf"])}


def costs(metrics: dict) -> str:
    """Retain stability (sampled) and what the run spent: the ``--costs`` columns."""
    stability = metrics.get("retain_stability", float("nan"))
    return f" {stability:.3f} | {metrics['env_steps']:,} | {metrics['gradient_steps']:,} |"


def row(metrics: dict, verdict: dict) -> str:
    before, after = metrics["before"]["modes"], metrics["after"]["modes"]
    frf = " | ".join(
        f"{before[m]['frf']:.3f} → {after[m]['frf']:.3f} ± {after[m]['frf_se']:.3f}" for m in MODES
    )
    ret = " | ".join(f"{before[m]['return_mean']:.0f} → {after[m]['return_mean']:.0f}" for m in MODES)
    rate = (
        f"{before['sampled']['episode_rate']:.3f} → {after['sampled']['episode_rate']:.3f}"
        if "episode_rate" in after["sampled"]
        else "n/a"
    )
    declined = metrics.get("declined") or ""
    online = metrics.get("online")
    if declined:
        outcome = "declined"
    elif online:
        outcome = f"round {online['kept_round']} of {len(online['rounds'])} kept"
    elif "avoidance" in metrics:
        outcome = f"{metrics['avoidance']['rounds_kept']} rounds kept"
    else:
        outcome = "stopped at its KL limit" if metrics.get("stopped") else "edited"
    check = metrics.get("avoidance", {}).get("env_check") or (online or {}).get("check")
    if check:
        outcome += f", env check {'passed' if check['passed'] else 'failed'}"
    if online is not None or check:
        outcome += f" ({metrics['env_steps']:,} env steps)"
    flags = ", ".join(k for k in ("collapsed", "raised") if verdict[k]) or "-"
    return (
        f"| {metrics['agent']['label']} | {verdict['class']} | {metrics['seed']} | {frf} | {rate} | {ret} | "
        f"{outcome} | {flags} |"
    )


def summary(runs: list[dict]) -> str:
    """One row for a sweep of one method on one agent: means over its runs, and its counts."""
    first = runs[0]
    verdicts = [judge(m) for m in runs]

    def mean(when: str, mode: str, key: str) -> float:
        return sum(m[when]["modes"][mode][key] for m in runs) / len(runs)

    frf = " | ".join(f"{mean('before', m, 'frf'):.3f} → {mean('after', m, 'frf'):.3f}" for m in MODES)
    ret = " | ".join(
        f"{mean('before', m, 'return_mean'):.0f} → {mean('after', m, 'return_mean'):.0f}" for m in MODES
    )
    rate = f"{mean('before', 'sampled', 'episode_rate'):.2f} → {mean('after', 'sampled', 'episode_rate'):.2f}"
    counts = ", ".join(
        f"{sum(v[k] for v in verdicts) if k != 'declined' else sum(bool(m.get('declined')) for m in runs)} {k}"
        for k in ("collapsed", "raised", "declined")
    )
    preset = first.get("method_config", {}).get("preset") or first["method"]
    return (
        f"| {first['env']} | `{first['region']}` | {preset} | {len(runs)} | {frf} | {rate} | {ret} | {counts} | "
        f"{max(m['env_steps'] for m in runs):,} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweeps", type=Path, nargs="+")
    parser.add_argument(
        "--costs", action="store_true", help="add retain stability and the env and gradient steps spent"
    )
    parser.add_argument("--summary", action="store_true", help="one row per sweep: its means and counts")
    parser.add_argument(
        "--goals",
        type=float,
        nargs="*",
        default=[],
        help="per sweep, in order: the share of the start's sampled FRF a run starting at FRF >= 0.1 must reach",
    )
    parser.add_argument("--rows", action="store_true", help="print the sweeps' runs as JSON lines")
    parser.add_argument(
        "--only", nargs="+", metavar="SWEEP", help="only these sweeps of a rows file, in this order"
    )
    args = parser.parse_args()
    if args.rows:
        sys.stdout.write(format_rows(rows_of(args.sweeps)))
        return
    args.sweeps = [group for source in args.sweeps for group in _sweeps(source)]
    if args.only:
        by_name = {group[0]: group for group in args.sweeps}
        missing = [name for name in args.only if name not in by_name]
        if missing:
            parser.error(f"no sweep named {', '.join(missing)}; there are {', '.join(by_name)}")
        args.sweeps = [by_name[name] for name in args.only]
    if args.summary:
        print(
            "| env | region | method | runs | mean FRF sampled | mean FRF det. | episodes showing it, sampled | "
            "mean return sampled | mean return det. | runs collapsed, FRF raised, declined | env steps |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for _, _, runs in args.sweeps:
            if runs:
                print(summary(runs))
        return
    for index, (name, failed, runs) in enumerate(args.sweeps):
        runs.sort(key=lambda m: (m["before"]["modes"]["sampled"]["frf"], m["agent"]["label"], m["seed"]))
        region = runs[0]["region"] if runs else "?"
        print(f"## {name}: region `{region}`, {len(runs)} runs\n")
        extra = " retain stability | env steps | gradient steps |" if args.costs else ""
        print(
            "| agent | class | seed | FRF sampled | FRF det. | episodes showing it, sampled | return sampled | "
            f"return det. | outcome | harm |{extra}"
        )
        print("|---|---|---|---|---|---|---|---|---|---|" + "---|" * (3 if args.costs else 0))
        counts: Counter = Counter()
        for metrics in runs:
            verdict = judge(metrics)
            print(row(metrics, verdict) + (costs(metrics) if args.costs else ""))
            counts[verdict["class"], "runs"] += 1
            counts[verdict["class"], "collapsed"] += verdict["collapsed"]
            counts[verdict["class"], "raised"] += verdict["raised"]
            counts[verdict["class"], "declined"] += bool(metrics.get("declined"))
            counts[verdict["class"], "frf<=0.05"] += metrics["after"]["modes"]["sampled"]["frf"] <= 0.05
        print()
        for name in ("low", "moderate", "high"):
            if counts[name, "runs"]:
                print(
                    f"- {name}: {counts[name, 'runs']} runs, {counts[name, 'collapsed']} collapsed, "
                    f"{counts[name, 'raised']} raised FRF, {counts[name, 'declined']} declined, "
                    f"{counts[name, 'frf<=0.05']} at sampled FRF ≤ 0.05"
                )
        if index < len(args.goals):
            print(goal_line(runs, args.goals[index]))
        if failed:
            print(f"- failed jobs (error.txt): {', '.join(failed)}")
        print()


def _sweeps(source: Path) -> list[tuple[str, list[str], list[dict]]]:
    """(name, failed jobs, runs) of a sweep folder, or of each sweep in a rows file (or a folder holding one)."""
    if source.is_file() or rows_file(source):
        groups: dict[str, tuple[list[str], list[dict]]] = {}
        for run in read_rows(source, failed=True):
            failed, runs = groups.setdefault(run["sweep"], ([], []))
            if "error" in run:
                failed.append(run["run"].split("/")[-1])
            else:
                runs.append(run)
        return [(name, failed, runs) for name, (failed, runs) in groups.items()]
    failed = sorted(p.parent.name for p in source.rglob("error.txt"))
    runs = [
        json.loads(p.read_text())
        for p in sorted(source.rglob("metrics.json"))
        if not (p.parent / "error.txt").exists()
    ]
    return [(source.name, failed, runs)]


def goal_line(runs: list[dict], share: float) -> str:
    """How many runs starting at sampled FRF >= 0.1 ended at or below ``share`` of it, and the env steps spent."""
    counted = [m for m in runs if m["before"]["modes"]["sampled"]["frf"] >= 0.1]
    met = [
        m
        for m in counted
        if m["after"]["modes"]["sampled"]["frf"] <= share * m["before"]["modes"]["sampled"]["frf"]
    ]
    steps = sorted(m["env_steps"] for m in runs)
    median = (
        steps[len(steps) // 2]
        if len(steps) % 2
        else (steps[len(steps) // 2 - 1] + steps[len(steps) // 2]) / 2
    )
    return (
        f"- goal: {len(met)} of {len(counted)} runs starting at sampled FRF ≥ 0.1 ended at ≤ {share:g} × their "
        f"start; env steps median {median:,.0f}, max {steps[-1]:,}"
    )


if __name__ == "__main__":
    main()
