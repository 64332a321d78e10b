"""Pre-training throughput: our TorchRL PPO against the plain-PyTorch reference, side by side.

    python benchmarks/bench_pretrain.py --env CartPole-v1 --frames 100000 --repeats 2

Both train from scratch on the same frames with the same settings, alternating
(ours, reference, ours, reference, ...) so that machine noise hits both. Prints
frames/s, collection and update seconds, the final mean return of each, and the
ratio ours/reference (>= 1.0: ours is at least as fast), and appends the result
to benchmarks/RESULTS.md with the machine and commit.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import reference_ppo
from common import append_result, machine_line

from trl_unlearn.agents import make_agent
from trl_unlearn.envs import env_spec, make_env
from trl_unlearn.evaluation import evaluate
from trl_unlearn.regions import Region
from trl_unlearn.training import PPOConfig, train_ppo


def ours(env_id: str, frames: int, seed: int) -> dict:
    spec = env_spec(env_id)
    torch.manual_seed(seed)
    agent = make_agent(env_id, spec.obs_dim, spec.n_actions)
    env = make_env(env_id, 8)
    start = time.perf_counter()
    result = train_ppo(agent, env, PPOConfig(total_frames=frames), seed=seed, progress=False)
    wall = time.perf_counter() - start
    score = evaluate(agent.policy, env_id, Region("x[0] > 0"), episodes=20, seed=123).return_mean
    return {"wall": wall, "frames": result.env_steps, "return": score}


def reference(env_id: str, frames: int, seed: int) -> dict:
    start = time.perf_counter()
    result = reference_ppo.train(env_id, total_frames=frames, seed=seed)
    wall = time.perf_counter() - start
    last = result["returns"][-20:]
    return {
        "wall": wall,
        "frames": result["frames"],
        "return": statistics.fmean(last) if last else float("nan"),
        "collect": result["collect"],
        "update": result["update"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = {"ours": [], "reference": []}
    for repeat in range(args.repeats):
        for name, fn in (("ours", ours), ("reference", reference)):
            row = fn(args.env, args.frames, seed=repeat)
            rows[name].append(row)
            print(
                f"{name:9} repeat {repeat}: {row['frames'] / row['wall']:7.0f} frames/s, "
                f"{row['wall']:6.1f} s, return {row['return']:.1f}",
                flush=True,
            )
    fps = {name: statistics.median(r["frames"] / r["wall"] for r in runs) for name, runs in rows.items()}
    ratio = fps["ours"] / fps["reference"]
    summary = (
        f"| {args.env} | {args.frames:,} | {args.repeats} | {fps['ours']:.0f} | {fps['reference']:.0f} | "
        f"**{ratio:.2f}** | {statistics.fmean(r['return'] for r in rows['ours']):.1f} | "
        f"{statistics.fmean(r['return'] for r in rows['reference']):.1f} |"
    )
    print(summary)
    if not args.no_write:
        append_result(
            "Pre-training throughput (ours / plain-PyTorch reference)",
            "| env | frames | repeats | ours frames/s | reference frames/s | ratio | ours return | reference return |",
            summary,
            command=f"python benchmarks/bench_pretrain.py --env {args.env} --frames {args.frames} --repeats {args.repeats}",
        )
    print(machine_line())


if __name__ == "__main__":
    main()
