"""Pre-training throughput: our TorchRL PPO against the plain-PyTorch reference, side by side.

    python benchmarks/bench_pretrain.py --env CartPole-v1 --frames 500000 --repeats 1

Our pre-training as it ships (eager), ours with ``agent.compile=true`` and the
reference train from scratch on the same frames with the same settings, taking
turns (eager, compiled, reference, eager, ...) so that machine noise hits all
three. The compiled run's time includes its compilation; the table says whether
inductor's on-disk cache was warm at the start. Prints frames/s and the final mean
return of each, and the ratios ours/reference (>= 1.0: ours is at least as fast),
and appends the result to benchmarks/RESULTS.md with the machine and commit.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from torch._inductor.runtime.cache_dir_utils import cache_dir

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import reference_ppo
from common import append_result, machine_line

from trl_unlearn.agents.agent import make_agent
from trl_unlearn.agents.evaluation import evaluate
from trl_unlearn.agents.training import PPOConfig, train_ppo
from trl_unlearn.behaviours.language import Region
from trl_unlearn.envs.vector import env_spec, make_env


def ours(env_id: str, frames: int, seed: int, compile: bool = False) -> dict:
    spec = env_spec(env_id)
    torch.manual_seed(seed)
    agent = make_agent(env_id, spec.obs_dim, spec.n_actions)
    env = make_env(env_id, 8)
    start = time.perf_counter()
    result = train_ppo(agent, env, PPOConfig(total_frames=frames, compile=compile), seed=seed, progress=False)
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
    parser.add_argument("--frames", type=int, default=500_000)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cache = "warm" if any(Path(cache_dir()).glob("*")) else "cold"
    variants = {
        "ours": ours,
        "ours compiled": lambda *a, **k: ours(*a, **k, compile=True),
        "reference": reference,
    }
    rows = {name: [] for name in variants}
    for repeat in range(args.repeats):
        for name, fn in variants.items():
            row = fn(args.env, args.frames, seed=repeat)
            rows[name].append(row)
            print(
                f"{name:13} repeat {repeat}: {row['frames'] / row['wall']:7.0f} frames/s, "
                f"{row['wall']:6.1f} s, return {row['return']:.1f}",
                flush=True,
            )
    fps = {name: statistics.median(r["frames"] / r["wall"] for r in runs) for name, runs in rows.items()}
    returns = {name: statistics.fmean(r["return"] for r in runs) for name, runs in rows.items()}
    summary = (
        f"| {args.env} | {args.frames:,} | {args.repeats} | {fps['ours']:.0f} | {fps['ours compiled']:.0f} | "
        f"{fps['reference']:.0f} | **{fps['ours'] / fps['reference']:.2f}** | "
        f"**{fps['ours compiled'] / fps['reference']:.2f}** | {cache} | {returns['ours']:.1f} | "
        f"{returns['ours compiled']:.1f} | {returns['reference']:.1f} |"
    )
    print(summary)
    if not args.no_write:
        append_result(
            "Pre-training throughput (ours, eager and compiled / plain-PyTorch reference)",
            "| env | frames | repeats | ours frames/s | ours compiled frames/s | reference frames/s "
            "| ratio | ratio compiled | inductor cache | ours return | ours compiled return | reference return |",
            summary,
            command=f"python benchmarks/bench_pretrain.py --env {args.env} --frames {args.frames} --repeats {args.repeats}",
        )
    print(machine_line())


if __name__ == "__main__":
    main()
