"""Where a run's time goes: a py-spy profile of one run, split into its stages.

    py-spy record -r 50 -f raw -o run.raw -- python -m trl_unlearn env=pendulum method=ours progress=false
    python benchmarks/profile_split.py run.raw

Each sample is given to the first stage, in the order of ``STAGES``, whose function is on its
stack (so a critic fit inside the env check counts as the check's); the rest is "other".
py-spy samples wall time, so the shares hold on a loaded machine, the seconds do not.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

# (stage, a function name that marks it on the stack), outermost first where they nest.
STAGES = (
    ("importing modules (torch, tensordict, torchrl; matplotlib for figures)", "_find_and_load"),
    ("composing and checking the config", "check_config"),
    ("loading the agent", "get_agent"),
    ("the trajectory store (read or collected)", "stored_data"),
    ("the env check of the kept candidate", "EnvCheck.__call__"),
    ("the most likely actions judged (rounds)", "_DeterministicJudge.judge"),
    ("the rounds' counted fresh episodes", "counted_episodes"),
    ("the rounds' critics (warm-up and refits)", "_fit"),
    ("the rounds' advantages", "_advantages"),
    ("the rounds' policy updates", "improve"),
    ("the set-point search (input_edit)", "_set_point_edit"),
    ("the evaluation, both modes", "evaluate_both_modes"),
    ("the random policy's return", "random_return"),
    ("figures", "run_figures"),
    ("writing the outputs", "save_agent"),
)


def split(raw: Path) -> tuple[Counter, int]:
    counts: Counter = Counter()
    total = 0
    for line in raw.read_text().splitlines():
        stack, _, samples = line.rpartition(" ")
        if not samples.isdigit():
            continue
        samples = int(samples)
        total += samples
        # A frame reads "function (file:line)"; its function name is the part before " (".
        names = {frame.split(" (")[0] for frame in stack.split(";")}
        stage = next((stage for stage, marker in STAGES if marker in names), "other")
        counts[stage] += samples
    return counts, total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("raw", type=Path, help="py-spy's raw (collapsed-stack) output")
    parser.add_argument("--rate", type=float, default=50.0, help="py-spy's sampling rate (-r), per second")
    args = parser.parse_args()
    counts, total = split(args.raw)
    if not total:
        print(f"{args.raw} holds no samples", file=sys.stderr)
        return 1
    print(f"{total} samples, {total / args.rate:.1f} s sampled\n")
    print("| stage | s | share |\n|---|---|---|")
    for stage, samples in counts.most_common():
        print(f"| {stage} | {samples / args.rate:.1f} | {samples / total:.0%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
