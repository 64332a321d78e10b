"""Shared by the benchmarks: the machine line and appending results to RESULTS.md."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"


def git_commit() -> str:
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=RESULTS.parent,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            # This file is where results are appended: its own changes are not the code's.
            [
                "git",
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ":(top)",
                ":(top,exclude)benchmarks/RESULTS.md",
            ],
            capture_output=True,
            text=True,
            cwd=RESULTS.parent,
            check=True,
        ).stdout.strip()
        return commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine_line() -> str:
    import torch

    return (
        f"{platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
        f"torch {torch.__version__}, {torch.get_num_threads()} torch thread(s)"
    )


def append_result(section: str, header: str, row: str, *, command: str) -> None:
    """Append one measured row, with its command, machine, commit and date, under ``section``."""
    stamp = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    separator = "|" + "---|" * (header.count("|") - 1)
    block = (
        f"\n### {section}\n\n`{command}`  \n{machine_line()}, commit {git_commit()}, {stamp}\n\n"
        f"{header}\n{separator}\n{row}\n"
    )
    with RESULTS.open("a") as handle:
        handle.write(block)


def cartpole_ppo_batch(agent):
    """One 2,048-frame CartPole batch of ``agent`` over 8 envs, with GAE targets, flattened."""
    from torchrl.collectors import Collector
    from torchrl.objectives.value import GAE

    from trl_unlearn.envs.vector import make_env

    collector = Collector(
        make_env("CartPole-v1", 8, seed=0),
        agent.policy,
        frames_per_batch=2048,
        total_frames=2048,
        auto_register_policy_transforms=False,
    )
    batch = next(iter(collector))
    collector.shutdown()
    GAE(gamma=0.99, lmbda=0.95, value_network=agent.value, average_gae=False)(batch)
    return batch.reshape(-1)
