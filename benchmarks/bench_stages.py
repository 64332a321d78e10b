"""Unlearning, data loading and evaluation: wall time and peak memory, and how they scale.

    python benchmarks/bench_stages.py                # 1K and 10K stored CartPole episodes
    python benchmarks/bench_stages.py --episodes 1000 --no-write

Each case runs in its own subprocess so that its peak resident memory (ru_maxrss)
is its own. The stores are memory-mapped: the peak should not grow with the
number of stored trajectories beyond what the batches and the region pass need.
Results are appended to benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import append_result

ROOT = Path(__file__).resolve().parent.parent

CASE = r"""
import json, resource, sys, time, torch
torch.set_num_threads(1)
from pathlib import Path
from trl_unlearn.artefacts import get_agent, get_trajectories
from trl_unlearn.training import PPOConfig
from trl_unlearn.data import load_trajectories, region_mask, split_forget_retain, stored_steps
from trl_unlearn.methods.paper import UnlearningConfig, unlearn
from trl_unlearn.methods.avoid import AvoidanceConfig, avoid
from trl_unlearn.evaluation import evaluate
from trl_unlearn.regions import Region
kind, episodes, steps_n, cache = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4])
agent, _ = get_agent("CartPole-v1", PPOConfig(total_frames=500000), 44, cache_dir=cache, progress=False)
region = Region("x[0] > 0")
out = {}
if kind == "evaluate":
    evaluate(agent.policy, "CartPole-v1", region, episodes=4, seed=0)  # warm-up
    start = time.perf_counter()
    result = evaluate(agent.policy, "CartPole-v1", region, episodes=episodes, seed=0)
    out["seconds"] = time.perf_counter() - start
    out["episodes_per_s"] = episodes / out["seconds"]
else:
    _, path = get_trajectories(agent, episodes=episodes, seed=0, cache_dir=cache, progress=False)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    steps = stored_steps(load_trajectories(path))
    mask = region_mask(steps, region)
    out["load_s"] = time.perf_counter() - start
    out["stored_steps"] = int(steps.shape[0])
    start = time.perf_counter()
    if kind == "ours":
        split = split_forget_retain(steps["episode"], mask, min_retain_steps=64)
        unlearn(agent.clone(), steps, split, UnlearningConfig(steps=steps_n, lr=1e-4, policy_loss="nll"),
                progress=False)
    else:
        avoid(agent.clone(), steps, mask, AvoidanceConfig(steps=steps_n), progress=False)
    out["unlearn_s"] = time.perf_counter() - start
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["rss_before_load_mb"] = base / 1024
print(json.dumps(out))
"""


def run_case(*args: str, cache: Path) -> dict:
    result = subprocess.run(
        [sys.executable, "-c", CASE, *args, str(cache)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, nargs="+", default=[1000, 10_000])
    parser.add_argument("--steps", type=int, nargs="+", default=[500, 5000])
    parser.add_argument("--cache", default=str(Path("~/.cache/trl_unlearn").expanduser()))
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    cache = Path(args.cache)
    torch.set_num_threads(1)
    # Collect (or find) the stores first, in their own processes, so that no measured
    # process carries the collection's memory peak.
    for episodes in args.episodes:
        run_case("ours", str(episodes), "0", cache=cache)
    rows = []
    for episodes in args.episodes:
        for method in ("ours", "avoid"):
            for steps in args.steps:
                out = run_case(method, str(episodes), str(steps), cache=cache)
                row = (
                    f"| {method} | {episodes:,} | {out['stored_steps']:,} | {steps:,} | {out['load_s']:.2f} | "
                    f"{out['unlearn_s']:.1f} | {out['peak_rss_mb']:.0f} |"
                )
                print(row, flush=True)
                rows.append(row)
    eval_rows = []
    for episodes in (20, 100):
        out = run_case("evaluate", str(episodes), "0", cache=cache)
        row = f"| {episodes} | {out['seconds']:.2f} | {out['episodes_per_s']:.1f} |"
        print(row, flush=True)
        eval_rows.append(row)
    if not args.no_write:
        command = f"python benchmarks/bench_stages.py --episodes {' '.join(map(str, args.episodes))} --steps {' '.join(map(str, args.steps))}"
        append_result(
            "Unlearning and data loading (CartPole, shipped agent seed 44)",
            "| method | stored episodes | stored steps | gradient steps | load + region pass s | unlearning s | peak RSS MB |",
            "\n".join(rows),
            command=command,
        )
        append_result(
            "Evaluation (CartPole, shipped agent seed 44, sampled, episodes side by side)",
            "| episodes | seconds | episodes/s |",
            "\n".join(eval_rows),
            command=command,
        )


if __name__ == "__main__":
    main()
