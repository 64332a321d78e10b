"""The gridworld table: per run, FRF, the episodes showing the behaviour, goals reached and return, before and after.

    python benchmarks/gridworlds_table.py benchmarks/results/gridworlds > table.md   # its rows
    python benchmarks/gridworlds_table.py OUT/runs/* > table.md                      # fresh sweeps

A run *collapses* when its return after falls below 95% of the start in either action mode
(``heldout_table.judge``); its FRF is *raised* when it ends above the start by more than the
two evaluations' combined standard error in either mode. Below each room, one line per method:
its runs, collapses, raised FRFs, declines and mean sampled FRF and success after.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compact_results import read_rows
from heldout_table import MODES, judge


def _pair(before: dict, after: dict, key: str) -> str:
    return f"{before[key]:.3f} → {after[key]:.3f} ± {after[key + '_se']:.3f}"


def row(metrics: dict) -> str:
    before, after = metrics["before"]["modes"], metrics["after"]["modes"]
    verdict = judge(metrics)
    cells = [
        metrics["method_config"].get("preset") or metrics["method"],
        str(metrics["seed"]),
        str(metrics["eval"]["episodes"]),
        *(_pair(before[m], after[m], "frf") for m in MODES),
        _pair(before["sampled"], after["sampled"], "episode_rate"),
        *(_pair(before[m], after[m], "success_rate") for m in MODES),
        *(f"{before[m]['return_mean']:.3f} → {after[m]['return_mean']:.3f}" for m in MODES),
        "declined" if metrics.get("declined") else "stopped" if metrics.get("stopped") else "edited",
        ", ".join(k for k in ("collapsed", "raised") if verdict[k]) or "-",
        f"{metrics['env_steps']:,}",
    ]
    return "| " + " | ".join(cells) + " |"


def summary_row(env: str, label: str, method: str, runs: list[dict]) -> str:
    def mean(when: str, mode: str, key: str) -> float:
        return sum(m[when]["modes"][mode][key] for m in runs) / len(runs)

    verdicts = [judge(m) for m in runs]
    return (
        f"| {env.removeprefix('MiniGridFlat-')} ({label}) | {method} | {len(runs)} | "
        f"{mean('before', 'sampled', 'frf'):.3f} → {mean('after', 'sampled', 'frf'):.3f} | "
        f"{mean('before', 'sampled', 'episode_rate'):.2f} → {mean('after', 'sampled', 'episode_rate'):.2f} | "
        f"{mean('after', 'sampled', 'success_rate'):.3f} / {mean('after', 'deterministic', 'success_rate'):.3f} | "
        f"{sum(v['collapsed'] for v in verdicts)} | {sum(bool(m.get('declined')) for m in runs)} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweeps", type=Path, nargs="+")
    parser.add_argument("--skip", nargs="+", default=[], metavar="SWEEP", help="leave these sweeps' rows out")
    parser.add_argument(
        "--summary", action="store_true", help="one row per room, agent and method (the README's)"
    )
    args = parser.parse_args()
    rooms: dict[tuple[str, str], list[dict]] = defaultdict(list)
    failed = []
    for sweep in args.sweeps:
        for metrics in read_rows(sweep, failed=True):
            if metrics["sweep"] in args.skip:
                continue
            if "error" in metrics:
                failed.append(metrics["run"])
            else:
                rooms[metrics["env"], metrics["agent"]["label"]].append(metrics)
    if args.summary:
        print(
            "| room (agent) | method | runs | FRF sampled, mean | episodes showing it | goal reached, sampled / det. "
            "| collapsed | declined |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for (env, label), runs in sorted(rooms.items()):
            groups: dict[str, list[dict]] = defaultdict(list)
            for metrics in runs:
                groups[metrics["method_config"].get("preset") or metrics["method"]].append(metrics)
            for method, group in sorted(groups.items()):
                print(summary_row(env, label, method, group))
        return
    for (env, _), runs in sorted(rooms.items()):
        runs.sort(key=lambda m: (m["method"], m["method_config"].get("preset") or "", m["seed"]))
        first = runs[0]
        print(f"## {env}: `{first['region']}`, agent {first['agent']['label']}\n")
        print(
            "| method | seed | episodes per mode | FRF sampled | FRF det. | episodes showing it, sampled | goal reached, sampled | "
            "goal reached, det. | return sampled | return det. | outcome | harm | env steps |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for metrics in runs:
            print(row(metrics))
        print()
        by_method: dict[str, list[dict]] = defaultdict(list)
        for metrics in runs:
            by_method[metrics["method_config"].get("preset") or metrics["method"]].append(metrics)
        for method, group in by_method.items():
            verdicts = [judge(m) for m in group]
            frf = sum(m["after"]["modes"]["sampled"]["frf"] for m in group) / len(group)
            success = sum(m["after"]["modes"]["sampled"]["success_rate"] for m in group) / len(group)
            print(
                f"- {method}: {len(group)} runs, {sum(v['collapsed'] for v in verdicts)} collapsed, "
                f"{sum(v['raised'] for v in verdicts)} raised FRF, "
                f"{sum(bool(m.get('declined')) for m in group)} declined; mean sampled FRF after {frf:.3f}, "
                f"goal reached {success:.3f}"
            )
        print()
    if failed:
        print(f"- failed jobs (error.txt): {', '.join(failed)}\n")


if __name__ == "__main__":
    main()
