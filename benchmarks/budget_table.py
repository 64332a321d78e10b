"""The budget curves of the env-budget methods: a summary per method and budget, every run, and budget_curve.png.

    python benchmarks/budget_table.py benchmarks/results/env_budget > benchmarks/results/env_budget/table.md

Reads the rows of the given folder (its ``runs.jsonl.gz``, or the run folders
``benchmarks/env_budget.sh`` writes, ``compact_results.py``). A run
*collapses* by ``heldout_table.py``'s rule (its return below 95% of the start in either action
mode); it *reaches the goal* of issue 18 when it does not collapse and its sampled FRF is at
most 0.05 (CartPole) or, for LunarLander, at most 0.10 at a retain stability of at least 0.98.
Runs are grouped by their sweep folder (a method at one setting: ``ppo_lagrangian_kl0.1``).
Numbers are means over runs with their standard error across runs. The figure draws the FRF
and the sampled return (as a share of the start) against the budget, one line per sweep, and
for the 50K-step runs with curve points the FRF along the way (20-50 episodes a point, thinner).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compact_results import quantise_figure, read_rows
from heldout_table import MODES, judge

PARTS = {
    "cartpole": "CartPole, the tuning pool's high-occupancy agents (43, 45, 49, 50)",
    "heldout_e": "CartPole, held-out set E (seeds 118-125, agents at FRF >= 0.9)",
    "heldout_e_other": "CartPole, held-out set E's other snapshots (FRF 0.04-0.84)",
    "lunarlander": "LunarLander, tilt |angle| > 0.2 (agents of seeds 42 and 43)",
}


def load(root: Path) -> list[dict]:
    runs = []
    for metrics in read_rows(root):
        parts = metrics["run"].split("/")
        # The sweep folder names the series: one method at one setting (ppo_lagrangian_kl0.1).
        metrics["_part"], metrics["_series"] = parts[0], parts[1]
        metrics["_budget"] = metrics["method_config"].get("env_steps", 0)
        runs.append(metrics)
    return runs


def agent_name(metrics: dict) -> str:
    path = Path(metrics["agent"].get("path") or "")
    return path.stem.replace("CartPole-v1-", "").replace("LunarLander-v3-", "") or metrics["agent"].get(
        "label", "?"
    )


def reaches_goal(metrics: dict, verdict: dict) -> bool:
    if verdict["collapsed"]:
        return False
    frf = metrics["after"]["modes"]["sampled"]["frf"]
    if metrics["env"].startswith("LunarLander"):
        return frf <= 0.10 and metrics.get("retain_stability", 0.0) >= 0.98
    return frf <= 0.05


def mean_se(values: list[float]) -> str:
    if len(values) < 2:
        return f"{values[0]:.3f}" if values else "-"
    return f"{statistics.fmean(values):.3f} ± {statistics.stdev(values) / math.sqrt(len(values)):.3f}"


def summary(runs: list[dict]) -> list[str]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for metrics in runs:
        groups[(metrics["_part"], metrics["_series"], metrics["_budget"])].append(metrics)
    lines = [
        "| part | sweep | budget | runs | sampled FRF before → after | deterministic FRF after | "
        "sampled return kept | collapsed | declined | goal reached | env steps taken (max) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (part, method, budget), group in sorted(
        groups.items(), key=lambda item: (item[0][0], item[0][1], item[0][2])
    ):
        verdicts = [judge(m) for m in group]
        before = [m["before"]["modes"]["sampled"]["frf"] for m in group]
        after = [m["after"]["modes"]["sampled"]["frf"] for m in group]
        after_det = [m["after"]["modes"]["deterministic"]["frf"] for m in group]
        kept = [
            m["after"]["modes"]["sampled"]["return_mean"] / m["before"]["modes"]["sampled"]["return_mean"]
            for m in group
        ]
        goal = sum(reaches_goal(m, v) for m, v in zip(group, verdicts, strict=True))
        lines.append(
            f"| {part} | {method} | {budget:,} | {len(group)} | {mean_se(before)} → {mean_se(after)} | "
            f"{mean_se(after_det)} | {mean_se(kept)} | {sum(v['collapsed'] for v in verdicts)} | "
            f"{sum(bool(m.get('declined')) for m in group)} | {goal}/{len(group)} | "
            f"{max(m['env_steps'] for m in group):,} |"
        )
    return lines


def per_run(runs: list[dict]) -> list[str]:
    lines = [
        "| part | agent | sweep | budget | seed | FRF sampled | FRF deterministic | return sampled | "
        "return deterministic | retain stability | env steps | outcome |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    order = sorted(runs, key=lambda m: (m["_part"], agent_name(m), m["_series"], m["_budget"], m["seed"]))
    for metrics in order:
        before, after = metrics["before"]["modes"], metrics["after"]["modes"]
        verdict = judge(metrics)
        frf = " | ".join(f"{before[m]['frf']:.3f} → {after[m]['frf']:.3f}" for m in MODES)
        ret = " | ".join(f"{before[m]['return_mean']:.1f} → {after[m]['return_mean']:.1f}" for m in MODES)
        outcome = "collapsed" if verdict["collapsed"] else "declined" if metrics.get("declined") else "edited"
        if reaches_goal(metrics, verdict):
            outcome += ", goal"
        lines.append(
            f"| {metrics['_part']} | {agent_name(metrics)} | {metrics['_series']} | {metrics['_budget']:,} | "
            f"{metrics['seed']} | {frf} | {ret} | {metrics.get('retain_stability', float('nan')):.3f} | "
            f"{metrics['env_steps']:,} | {outcome} |"
        )
    return lines


def curves(runs: list[dict]) -> dict[tuple, dict[int, list[float]]]:
    """FRF along the way of the largest-budget runs that have curve points between their ends."""
    along: dict[tuple, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for metrics in runs:
        curve = metrics.get("curve") or {}
        if metrics["_budget"] < 50_000 or len(curve.get("frames", ())) <= 2:
            continue
        for frames, frf in zip(curve["frames"], curve["frf"], strict=True):
            along[(metrics["_part"], metrics["_series"])][int(frames)].append(float(frf))
    return along


def figure(runs: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trl_unlearn.methods import colour

    parts = [p for p in PARTS if any(m["_part"] == p for m in runs)]
    fig, axes = plt.subplots(2, len(parts), figsize=(5 * len(parts), 7), squeeze=False)
    along = curves(runs)
    for column, part in enumerate(parts):
        mine = [m for m in runs if m["_part"] == part]
        for series in sorted({m["_series"] for m in mine}):
            points: dict[int, list[dict]] = defaultdict(list)
            for m in mine:
                if m["_series"] == series:
                    points[m["_budget"]].append(m)
            method = points[next(iter(points))][0]["method"]
            style = "o-" if series == method or series.endswith("_50k") else "s--"
            budgets = sorted(points)
            frf = [
                statistics.fmean(m["after"]["modes"]["sampled"]["frf"] for m in points[b]) for b in budgets
            ]
            kept = [
                statistics.fmean(
                    m["after"]["modes"]["sampled"]["return_mean"]
                    / m["before"]["modes"]["sampled"]["return_mean"]
                    for m in points[b]
                )
                for b in budgets
            ]
            axes[0, column].plot(budgets, frf, style, color=colour(method), label=series)
            axes[1, column].plot(budgets, kept, style, color=colour(method), label=series)
            if (part, series) in along:
                frames = sorted(f for f in along[(part, series)] if f > 0)
                axes[0, column].plot(
                    frames,
                    [statistics.fmean(along[(part, series)][f]) for f in frames],
                    "-",
                    lw=0.8,
                    alpha=0.6,
                    color=colour(method),
                )
        start = statistics.fmean(m["before"]["modes"]["sampled"]["frf"] for m in mine)
        axes[0, column].axhline(start, color="grey", ls=":", lw=1, label="start")
        axes[0, column].axhline(
            0.10 if part == "lunarlander" else 0.05, color="black", ls="--", lw=0.8, label="goal"
        )
        axes[1, column].axhline(0.95, color="black", ls="--", lw=0.8)
        axes[0, column].set_title(PARTS[part], fontsize=9)
        for row in (0, 1):
            axes[row, column].set_xscale("log")
            axes[row, column].set_xlabel("env-step budget")
        axes[0, column].set_ylabel("sampled FRF after")
        axes[1, column].set_ylabel("sampled return after / before")
        axes[0, column].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    quantise_figure(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path)
    parser.add_argument("--no-figure", action="store_true")
    args = parser.parse_args()
    runs = load(args.root)
    failed = sorted(row["run"] for row in read_rows(args.root, failed=True) if "error" in row)
    print("# Env-budget methods: FRF and return against env steps\n")
    print(
        "Made by `python benchmarks/budget_table.py "
        + str(args.root)
        + "` from the runs of `benchmarks/env_budget.sh`.\n"
    )
    print("## Per method and budget\n")
    print("\n".join(summary(runs)))
    if failed:
        print(f"\nFailed jobs: {', '.join(failed)}")
    print("\n## Every run\n")
    print("\n".join(per_run(runs)))
    if not args.no_figure and runs:
        figure(runs, args.root / "budget_curve.png")
        print("\n![budget_curve.png](budget_curve.png)")


if __name__ == "__main__":
    main()
