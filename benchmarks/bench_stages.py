"""Unlearning, data loading and evaluation: wall time and peak memory, and how they scale.

    python benchmarks/bench_stages.py                       # 1K, 10K and 50K stored CartPole episodes
    python benchmarks/bench_stages.py --episodes 1000 --no-write

Side by side in one invocation: the paper's loss (``unlearn``, the reference the memory goal is
set against), ``avoid`` as committed, and ``avoid`` at ``--reference-commit`` (the code before
issue 19, run from a git worktree of that commit) up to ``--reference-max-episodes``.

The 1K store is the shipped agent's own (collected or found in ``--cache``). The larger ones are
that store tiled (its episodes repeated, renumbered) and written beside it in the same format:
collecting 50,000 episodes takes over an hour here, and time and memory depend on the store's
size, not on what its episodes hold. Each case runs in its own subprocess so that its peak
resident memory (ru_maxrss) is its own; ``store pages`` is the growth of the file-backed resident
memory over the case (the memory-mapped store's pages it touched), and ``peak less store`` the
peak without them: the memory goal is about the latter. Results are appended to
benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import append_result

ROOT = Path(__file__).resolve().parent.parent

CASE = r"""
import json, resource, sys, time, torch
torch.set_num_threads(1)
from pathlib import Path
from trl_unlearn.store.artefacts import load_shipped_agent
from trl_unlearn.store.trajectories import load_trajectories, region_mask, split_forget_retain, stored_steps
from trl_unlearn.methods.paper import UnlearningConfig, unlearn
from trl_unlearn.methods.avoid import AvoidanceConfig, avoid
from trl_unlearn.agents.evaluation import evaluate
from trl_unlearn.behaviours.language import Region

def file_rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("RssFile:"):
            return int(line.split()[1]) / 1024

kind, store, steps_n = sys.argv[1], sys.argv[2], int(sys.argv[3])
agent = load_shipped_agent("CartPole-v1", 44)
region = Region("x[0] > 0")
out = {}
if kind == "evaluate":
    evaluate(agent.policy, "CartPole-v1", region, episodes=4, seed=0)  # warm-up
    start = time.perf_counter()
    result = evaluate(agent.policy, "CartPole-v1", region, episodes=steps_n, seed=0)
    out["seconds"] = time.perf_counter() - start
    out["episodes_per_s"] = steps_n / out["seconds"]
else:
    file_before = file_rss_mb()
    start = time.perf_counter()
    steps = stored_steps(load_trajectories(store))
    mask = region_mask(steps, region)
    out["load_s"] = time.perf_counter() - start
    out["stored_steps"] = int(steps.shape[0])
    start = time.perf_counter()
    if kind == "paper":
        split = split_forget_retain(steps["episode"], mask, min_retain_steps=64)
        unlearn(agent.clone(), steps, split, UnlearningConfig(steps=steps_n, lr=1e-4, policy_loss="nll"),
                progress=False)
    else:
        result = avoid(agent.clone(), steps, mask, AvoidanceConfig(steps=steps_n, seed=42), progress=False)
        out["outcome"] = "declined" if result.declined else f"{result.rounds_kept} rounds kept"
    out["unlearn_s"] = time.perf_counter() - start
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["store_pages_mb"] = file_rss_mb() - file_before
print(json.dumps(out))
"""

STORE_CASE = r"""
import sys
from pathlib import Path
from trl_unlearn.store.artefacts import get_trajectories, load_shipped_agent
_, path = get_trajectories(load_shipped_agent("CartPole-v1", 44), episodes=1000, seed=0,
                           cache_dir=Path(sys.argv[1]), progress=False)
print(path)
"""


TILE_CASE = r"""
import sys
from pathlib import Path
sys.path.insert(0, "benchmarks")
from bench_stages import tiled_store
print(tiled_store(Path(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])))
"""


def tiled_store(source: Path, episodes: int, folder: Path) -> Path:
    """``source`` (a 1,000-episode store) repeated to ``episodes`` episodes, written once in its format."""
    from trl_unlearn.store.trajectories import (
        MANIFEST_FILE,
        METADATA_FILE,
        _describe_files,
        load_trajectories,
        read_metadata,
        stored_steps,
    )

    target = folder / f"{source.name}-tiled-{episodes}"
    if (target / MANIFEST_FILE).is_file():
        return target
    info = read_metadata(source)
    copies = episodes // info["episodes"]
    steps = stored_steps(load_trajectories(source)).to_tensordict()
    tiles = []
    for copy in range(copies):
        tile = steps.clone()
        tile["episode"] = steps["episode"] + copy * info["episodes"]
        tiles.append(tile)
    tiled = torch.cat(tiles)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=folder))
    tiled.memmap(prefix=tmp / "storage")
    meta = {
        **info,
        "episodes": copies * info["episodes"],
        "steps": int(tiled.shape[0]),
        "tiled_from": str(source),
    }
    (tmp / METADATA_FILE).write_text(json.dumps(meta, indent=2))
    (tmp / MANIFEST_FILE).write_text(json.dumps(_describe_files(tmp), indent=2))
    tmp.rename(target)
    return target


def run_case(script: str, *args: str, code: Path = ROOT) -> dict | str:
    result = subprocess.run(
        [sys.executable, "-c", script, *args],
        capture_output=True,
        text=True,
        cwd=code,
        check=True,
        env={"PYTHONPATH": str(code), "PATH": "/usr/bin:/bin"},
    )
    last = result.stdout.strip().splitlines()[-1]
    return json.loads(last) if last.startswith("{") else last


@contextlib.contextmanager
def reference_worktree(commit: str) -> Iterator[Path]:
    """A checkout of ``commit`` beside this one, removed on the way out."""
    worktree = Path(tempfile.mkdtemp()) / "reference"
    subprocess.run(
        ["git", "worktree", "add", "--detach", str(worktree), commit],
        cwd=ROOT,
        check=True,
        capture_output=True,
    )
    try:
        yield worktree
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(worktree)], cwd=ROOT, check=False)
        shutil.rmtree(worktree.parent, ignore_errors=True)


def default_run(code: Path, cache: Path) -> float:
    """Wall seconds of the headline command in ``code``, its store and baselines cached in ``cache``."""
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        subprocess.run(
            [sys.executable, "-m", "trl_unlearn", f"hydra.run.dir={out}", "progress=false"],
            cwd=code,
            check=True,
            capture_output=True,
            env={"PYTHONPATH": str(code), "PATH": "/usr/bin:/bin", "TRL_UNLEARN_CACHE": str(cache)},
        )
        return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, nargs="+", default=[1000, 10_000, 50_000])
    parser.add_argument("--steps", type=int, nargs="+", default=[500])
    parser.add_argument("--cache", default=str(Path("~/.cache/trl_unlearn").expanduser()))
    parser.add_argument("--reference-commit", default="dd96d54", help="avoid as it was before issue 19")
    parser.add_argument("--reference-max-episodes", type=int, default=10_000)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    cache = Path(args.cache)
    torch.set_num_threads(1)
    # The stores first, in their own processes, so that no measured process carries their making.
    source = Path(run_case(STORE_CASE, str(cache)))
    # Tiled in a child too: a child's ru_maxrss starts from its parent's at the fork.
    stores = {
        n: source if n == 1000 else Path(run_case(TILE_CASE, str(source), str(n), str(cache / "bench_tiled")))
        for n in args.episodes
    }
    rows, default_rows = [], []
    with reference_worktree(args.reference_commit) as worktree:
        for episodes, store in stores.items():
            for steps in args.steps:
                cases = [("paper", ROOT), ("avoid", ROOT)]
                if episodes <= args.reference_max_episodes:
                    cases.append((f"avoid at {args.reference_commit}", worktree))
                for label, code in cases:
                    out = run_case(CASE, label.split()[0], str(store), str(steps), code=code)
                    row = (
                        f"| {label} | {episodes:,} | {out['stored_steps']:,} | {steps:,} | {out['load_s']:.2f} | "
                        f"{out['unlearn_s']:.1f} | {out['peak_rss_mb']:.0f} | {out['store_pages_mb']:.0f} | "
                        f"{out['peak_rss_mb'] - out['store_pages_mb']:.0f} | {out.get('outcome', '')} |"
                    )
                    print(row, flush=True)
                    rows.append(row)
        for label, code in (("as committed", ROOT), (f"at {args.reference_commit}", worktree)):
            row = f"| {label} | {default_run(code, cache):.1f} |"
            print(row, flush=True)
            default_rows.append(row)
    eval_rows = []
    for episodes in (20, 100):
        out = run_case(CASE, "evaluate", "", str(episodes))
        row = f"| {episodes} | {out['seconds']:.2f} | {out['episodes_per_s']:.1f} |"
        print(row, flush=True)
        eval_rows.append(row)
    if not args.no_write:
        command = (
            f"python benchmarks/bench_stages.py --episodes {' '.join(map(str, args.episodes))} "
            f"--steps {' '.join(map(str, args.steps))} --reference-commit {args.reference_commit}"
        )
        append_result(
            "Unlearning and data loading (CartPole, shipped agent seed 44; stores above 1K tiled from it)",
            "| method | stored episodes | stored steps | gradient steps | load + region pass s | unlearning s "
            "| peak RSS MB | store pages MB | peak less store MB | outcome |",
            "\n".join(rows),
            command=command,
        )
        append_result(
            "The default run, `python -m trl_unlearn`, its store cached (whole process)",
            "| code | seconds |",
            "\n".join(default_rows),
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
