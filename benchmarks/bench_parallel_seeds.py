"""Seeds in parallel: a four-run multirun with the joblib launcher against the basic launcher.

    python benchmarks/bench_parallel_seeds.py

Both sweeps run the same four jobs (method=avoid, seeds 1-4, the shipped agent,
its cached store), one after the other in one invocation.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import append_result

ROOT = Path(__file__).resolve().parent.parent


def timed(*args: str) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                "-m",
                "trl_unlearn",
                *args,
                "progress=false",
                f"hydra.sweep.dir={tmp}/s",
                f"hydra.run.dir={tmp}/r",
            ],
            cwd=ROOT,
            check=True,
            capture_output=True,
        )
        return time.perf_counter() - start


def sweep(*extra: str) -> float:
    return timed("-m", "seed=1,2,3,4", *extra)


def main() -> None:
    timed()  # warm the cache (the trajectory store) outside the timed sweeps
    basic = sweep()
    joblib = sweep("hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    row = f"| 4 | {basic:.1f} | {joblib:.1f} | **{basic / joblib:.2f}** |"
    print(row)
    if "--no-write" not in sys.argv:
        append_result(
            "Seeds in parallel (4-run multirun, method=avoid)",
            "| runs | basic launcher s | joblib (2 jobs) s | speed-up |",
            row,
            command="python benchmarks/bench_parallel_seeds.py",
        )


if __name__ == "__main__":
    main()
