"""Learning curves of eager and compiled pre-training (``agent.compile``), seed by seed.

    python benchmarks/learning_curves.py --env LunarLander-v3 --frames 500000 --seeds 0 1 \
        --out benchmarks/results/learning_curves/LunarLander-v3-a.json

Compiled kernels round differently, so from the same seed a compiled run trains another
agent; this measures whether it learns as well. For each seed, eager then compiled, the
agent is evaluated every ``--every`` frames on ``--episodes`` sampled episodes (the same
evaluation seeds for both). Writes the curves to ``--out`` (JSON); ``--summarise`` prints
the mean curve per variant over every JSON file given.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import git_commit, machine_line

from trl_unlearn.agents.agent import new_agent
from trl_unlearn.agents.evaluation import evaluate
from trl_unlearn.agents.training import PPOConfig, train_ppo
from trl_unlearn.behaviours.language import Region
from trl_unlearn.envs.vector import env_spec, make_env


def curve(env_id: str, frames: int, seed: int, compile: bool, every: int, episodes: int) -> list[dict]:
    spec = env_spec(env_id)
    torch.manual_seed(seed)
    agent = new_agent(spec)
    points = []

    def record(done: int, current) -> None:
        if done // every > (points[-1]["frames"] // every if points else 0) or done >= frames:
            result = evaluate(current.policy, env_id, Region("x[0] > 0"), episodes=episodes, seed=1000)
            points.append({"frames": done, "return": round(result.return_mean, 2)})
            print(
                f"seed {seed} compile={compile} {done:>8} frames: return {result.return_mean:8.1f}",
                flush=True,
            )

    train_ppo(
        agent,
        make_env(env_id, 8),
        PPOConfig(total_frames=frames, compile=compile),
        seed=seed,
        on_batch=record,
        progress=False,
    )
    return points


def summarise(paths: list[Path]) -> None:
    runs = [run for path in paths for run in json.loads(path.read_text())["runs"]]
    for compile in (False, True):
        chosen = [run["curve"] for run in runs if run["compile"] is compile]
        print(f"compile={compile} ({len(chosen)} seeds): frames -> mean return (per seed)")
        for i, point in enumerate(chosen[0]):
            values = [c[i]["return"] for c in chosen]
            shown = ", ".join(f"{v:.0f}" for v in values)
            print(f"  {point['frames']:>8}: {statistics.fmean(values):7.1f}  ({shown})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="LunarLander-v3")
    parser.add_argument("--frames", type=int, default=500_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--every", type=int, default=100_000)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--summarise", type=Path, nargs="+")
    args = parser.parse_args()
    if args.summarise:
        summarise(args.summarise)
        return
    torch.set_num_threads(1)
    runs = []
    for seed in args.seeds:
        for compile in (False, True):
            points = curve(args.env, args.frames, seed, compile, args.every, args.episodes)
            runs.append({"seed": seed, "compile": compile, "curve": points})
    record = {
        "command": "python " + " ".join(sys.argv),
        "machine": machine_line(),
        "commit": git_commit(),
        "env": args.env,
        "frames": args.frames,
        "episodes": args.episodes,
        "runs": runs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
