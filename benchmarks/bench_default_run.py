"""A run (the default one unless ``--args``) against a plain PyTorch PPO loop training 102,400 CartPole frames.

    python benchmarks/bench_default_run.py                # 3 pairs, alternated; appends to RESULTS.md
    python benchmarks/bench_default_run.py --args env=lunarlander --pairs 1
    python benchmarks/bench_default_run.py --pairs 1 --no-write

Both are whole processes, timed from start to exit: ``python -m trl_unlearn`` (the default run,
its store cached by a first, untimed run) and ``reference_ppo.train(total_frames=102400)`` (the
plain loop, CleanRL's way). They alternate, so a machine that gets busier slows both; the ratio
of the medians is the figure (issue 36's goals: at most 0.67 for the default run; the LunarLander
headline under 180 s).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import append_result

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = "import reference_ppo; reference_ppo.train('CartPole-v1', total_frames=102400, seed=0)"


def timed(command: list[str], cwd: Path) -> float:
    start = time.perf_counter()
    subprocess.run(command, cwd=cwd, check=True, capture_output=True, text=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--args", nargs="*", default=[], help="overrides of the run, e.g. env=lunarlander")
    parser.add_argument("--no-write", action="store_true", help="print only; do not append to RESULTS.md")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        ours = [
            sys.executable,
            "-m",
            "trl_unlearn",
            *args.args,
            "progress=false",
            f"hydra.run.dir={scratch}/run",
        ]
        reference = [sys.executable, "-c", REFERENCE]
        subprocess.run(
            [*ours[:-1], f"hydra.run.dir={scratch}/warm"], cwd=ROOT, check=True, capture_output=True
        )
        times: dict[str, list[float]] = {"run": [], "reference": []}
        for pair in range(args.pairs):
            times["run"].append(timed([*ours[:-1], f"{ours[-1]}{pair}"], ROOT))
            times["reference"].append(timed(reference, ROOT / "benchmarks"))
            print(f"pair {pair + 1}: run {times['run'][-1]:.1f} s, reference {times['reference'][-1]:.1f} s")
    run, plain = statistics.median(times["run"]), statistics.median(times["reference"])
    row = f"| {run:.1f} | {plain:.1f} | {run / plain:.2f} | {args.pairs} |"
    print(f"run {run:.1f} s, plain PPO 102,400 frames {plain:.1f} s: ratio {run / plain:.2f}")
    if not args.no_write:
        overrides = f" --args {' '.join(args.args)}" if args.args else ""
        append_result(
            "A run against plain PPO for 102,400 frames (whole processes, medians)",
            "| run, s | plain PPO, s | ratio | pairs |",
            row,
            command=f"python benchmarks/bench_default_run.py{overrides} --pairs {args.pairs}",
        )


if __name__ == "__main__":
    main()
