"""How often each room's shipped agent shows each of the corpus's gridworld behaviours.

    python benchmarks/grid_corpus.py [--episodes 200]

For every ``behaviours.CORPUS`` entry on a MiniGrid room, the room's shipped agent (seed 42)
is evaluated in both action modes on the evaluation's seeds (``eval.seed`` 10,000 + 42):
FRF, the share of episodes showing the behaviour, the share reaching the goal, the return.
docs/gridworlds.md quotes the output.
"""

from __future__ import annotations

import argparse

from trl_unlearn import evaluate, load_shipped_agent
from trl_unlearn.behaviours.language import CORPUS
from trl_unlearn.envs.gridworlds import ROOMS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    args = parser.parse_args()
    print(f"{args.episodes} episodes per action mode, the shipped agents (seed 42):\n")
    print("| id | mode | FRF | episodes showing it | goal reached | return |")
    print("|---|---|---|---|---|---|")
    for name, entry in CORPUS.items():
        if entry.env_id not in ROOMS:
            continue
        policy = load_shipped_agent(entry.env_id, seed=42).policy
        for deterministic in (False, True):
            result = evaluate(
                policy, entry.env_id, entry.expr, episodes=args.episodes, seed=10_042,
                deterministic=deterministic, warn_unvisited=False,
            )  # fmt: skip
            print(
                f"| `{name}` | {result.mode} | {result.frf:.3f} ± {result.frf_se:.3f} | "
                f"{result.episode_rate:.3f} ± {result.episode_rate_se:.3f} | {result.success_rate:.3f} | "
                f"{result.return_mean:.3f} |"
            )


if __name__ == "__main__":
    main()
