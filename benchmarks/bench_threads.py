"""The Python API against the CLI: the same ``evaluate`` call, timed side by side.

    python benchmarks/bench_threads.py               # 100 CartPole episodes, 3 repeats each
    python benchmarks/bench_threads.py --no-write

Three ways of making the same call, each in its own fresh process so that none inherits
another's thread pool, alternated over the repeats (this machine is noisy):

- ``python``: a new user's script, torch at its default thread count; the library scopes
  its entry points to one thread (``trl_unlearn.common.threads``);
- ``cli``: the CLI's setting, ``torch.set_num_threads(1)`` before the call;
- ``unscoped``: the library's scoping switched off (``TRL_UNLEARN_THREADS=0``), which is how
  the Python API ran before: the reference the scoping is measured against.

Results are appended to benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import append_result

CASE = r"""
import json, sys, time, torch
if sys.argv[1] == "cli":
    torch.set_num_threads(1)
from trl_unlearn import Region, evaluate, load_shipped_agent
agent = load_shipped_agent("CartPole-v1", seed=44)
evaluate(agent.policy, "CartPole-v1", Region("x[0] > 0"), episodes=5)  # warm-up: imports, env start
start = time.perf_counter()
evaluate(agent.policy, "CartPole-v1", Region("x[0] > 0"), episodes=int(sys.argv[2]))
print(json.dumps({"seconds": time.perf_counter() - start, "torch_threads": torch.get_num_threads()}))
"""

WAYS = ("python", "cli", "unscoped")


def time_once(way: str, episodes: int) -> dict:
    env = dict(os.environ)
    env.pop("TRL_UNLEARN_THREADS", None)
    if way == "unscoped":
        env["TRL_UNLEARN_THREADS"] = "0"
    out = subprocess.run(
        [sys.executable, "-c", CASE, way, str(episodes)], capture_output=True, text=True, env=env, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    seconds = {way: [] for way in WAYS}
    for _ in range(args.repeats):
        for way in WAYS:
            seconds[way].append(time_once(way, args.episodes)["seconds"])
    median = {way: statistics.median(values) for way, values in seconds.items()}
    for way in WAYS:
        print(f"{way:9s} median {median[way]:.2f} s  ({', '.join(f'{s:.2f}' for s in seconds[way])})")
    row = (
        f"| {args.episodes} | {median['python']:.2f} | {median['cli']:.2f} | {median['unscoped']:.2f} | "
        f"{median['python'] / median['cli']:.2f} | {median['unscoped'] / median['cli']:.2f} |"
    )
    print(row)
    if not args.no_write:
        append_result(
            "Python API against the CLI: evaluate, CartPole, shipped agent 44",
            "| episodes | python s | cli s | unscoped s | python / cli | unscoped / cli |",
            row,
            command=f"python benchmarks/bench_threads.py --episodes {args.episodes} --repeats {args.repeats}",
        )


if __name__ == "__main__":
    main()
