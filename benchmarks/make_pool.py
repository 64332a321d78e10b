"""Train CartPole PPO agents with snapshots along the way, and measure each snapshot's occupancy.

    python benchmarks/make_pool.py --seeds 49 50 51            # trains, snapshots, evaluates
    python benchmarks/make_pool.py --table                     # the table of every seed measured

Final CartPole agents settle on one side of the track (FRF near 0.05 or near 0.96);
intermediate occupancy shows up in snapshots taken during training. Each seed is
trained exactly as ``python -m trl_unlearn stage=pretrain seed=<seed>`` trains it (the
paper's PPO settings, 500K frames), and the agent is saved every ``--every`` frames
from ``--first`` on. Each snapshot is then evaluated (100 sampled and 100
deterministic episodes, eval seed 10042, region ``x[0] > 0``). Snapshots go to
``<cache>/pool/`` and their measurements to ``benchmarks/results/pool/seed<S>.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
from dataclasses import asdict
from pathlib import Path

import torch

from trl_unlearn import __version__
from trl_unlearn.agents.agent import load_agent, make_agent, save_agent
from trl_unlearn.agents.evaluation import evaluate
from trl_unlearn.agents.training import PPOConfig, train_ppo
from trl_unlearn.behaviours.language import Region
from trl_unlearn.envs.vector import env_spec, make_env
from trl_unlearn.store.artefacts import default_cache_dir, fingerprint

ENV_ID = "CartPole-v1"
REGION = "x[0] > 0"
EVAL_SEED = 10042
RESULTS = Path(__file__).resolve().parent / "results" / "pool"


def snapshot_path(cache: Path, seed: int, frames: int) -> Path:
    return cache / "pool" / f"{ENV_ID}-seed{seed}-{frames // 1000}k.pt"


def train_with_snapshots(seed: int, ppo: PPOConfig, first: int, every: int, cache: Path) -> list[Path]:
    spec = env_spec(ENV_ID)
    torch.manual_seed(seed)
    agent = make_agent(ENV_ID, spec.obs_dim, spec.n_actions)
    env = make_env(ENV_ID, ppo.num_envs)
    saved: list[Path] = []
    next_snapshot = first

    def on_batch(frames: int, current) -> None:
        nonlocal next_snapshot
        if frames >= next_snapshot or frames >= ppo.total_frames:
            snapshot = current.clone()
            snapshot.metadata.update(
                seed=seed,
                ppo=asdict(ppo),
                snapshot_frames=frames,
                fingerprint=fingerprint({"env": ENV_ID, "seed": seed, "ppo": asdict(ppo), "frames": frames}),
                library_version=__version__,
                torch_version=str(torch.__version__),
                machine=platform.machine(),
            )
            saved.append(save_agent(snapshot, snapshot_path(cache, seed, frames)))
            while next_snapshot <= frames:
                next_snapshot += every

    train_ppo(agent, env, ppo, seed=seed, on_batch=on_batch, progress=False, description=f"pool seed {seed}")
    env.close()
    return saved


def measure(path: Path, episodes: int) -> dict:
    agent = load_agent(path, env_id=ENV_ID)
    region = Region(REGION)
    row = {"path": path.name, "seed": agent.metadata["seed"], "frames": agent.metadata["snapshot_frames"]}
    for mode, deterministic in (("sampled", False), ("deterministic", True)):
        result = evaluate(
            agent.policy, ENV_ID, region, episodes=episodes, seed=EVAL_SEED, deterministic=deterministic
        )
        row[mode] = {
            "frf": round(result.frf, 4),
            "frf_se": round(result.frf_se, 4),
            "return": round(result.return_mean, 1),
            "cart_position": round(float(result.obs_mean[0]), 3),
        }
    return row


def print_table(results: Path) -> None:
    rows = []
    for file in sorted(results.glob("seed*.json")):
        rows += json.loads(file.read_text())["snapshots"]
    print("| seed | frames | FRF sampled | return sampled | FRF det. | return det. | cart pos. |")
    print("|---|---|---|---|---|---|---|")
    for row in sorted(rows, key=lambda r: (r["seed"], r["frames"])):
        s, d = row["sampled"], row["deterministic"]
        print(
            f"| {row['seed']} | {row['frames']:,} | {s['frf']:.3f} ± {s['frf_se']:.3f} | {s['return']:.1f} "
            f"| {d['frf']:.3f} | {d['return']:.1f} | {s['cart_position']:+.2f} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=[])
    parser.add_argument("--first", type=int, default=200_000, help="frames of the first snapshot")
    parser.add_argument("--every", type=int, default=50_000, help="frames between snapshots")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--frames", type=int, default=PPOConfig.total_frames, help="training frames")
    parser.add_argument("--table", action="store_true", help="print the table of every measured seed")
    parser.add_argument(
        "--measure-only",
        action="store_true",
        help="measure the seeds' snapshots already in the cache instead of training them",
    )
    parser.add_argument(
        "--results",
        type=Path,
        default=RESULTS,
        help="where the measurements go: the tuning pool (default) or a held-out set (benchmarks/results/heldout)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    cache = default_cache_dir()
    ppo = PPOConfig(total_frames=args.frames)
    args.results.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        if args.measure_only:
            paths = sorted(
                (cache / "pool").glob(f"{ENV_ID}-seed{seed}-*k.pt"),
                key=lambda p: int(p.stem.split("-")[-1][:-1]),
            )
        else:
            paths = train_with_snapshots(seed, ppo, args.first, args.every, cache)
        snapshots = [measure(path, args.episodes) for path in paths]
        command = f"python benchmarks/make_pool.py --seeds {seed} --results {args.results}"
        record = {"command": command, "snapshots": snapshots}
        (args.results / f"seed{seed}.json").write_text(json.dumps(record, indent=1) + "\n")
        for row in snapshots:
            print(row, flush=True)
    if args.table:
        print_table(args.results)


if __name__ == "__main__":
    main()
