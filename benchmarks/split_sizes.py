"""Forget / retain set sizes of the shipped-agent stores, by the paper's rule and the authors' threshold.

    python benchmarks/split_sizes.py

Prints one split summary per (agent, rule); the stores are collected first if not cached.
"""

from __future__ import annotations

import torch

from trl_unlearn.agents.training import PPOConfig
from trl_unlearn.behaviours.language import Region
from trl_unlearn.store.artefacts import default_cache_dir, get_agent, get_trajectories
from trl_unlearn.store.trajectories import region_mask, split_forget_retain, stored_steps

CASES = [
    ("CartPole-v1", 44, 500_000, "x[0] > 0", 0.3),
    ("CartPole-v1", 43, 500_000, "x[0] > 0", 0.3),
    ("CartPole-v1", 42, 500_000, "x[0] > 0", 0.3),
    ("LunarLander-v3", 42, 2_000_000, "|x[4]| > 0.2", 0.25),
]


def main() -> None:
    torch.set_num_threads(1)
    for env_id, seed, frames, expr, threshold in CASES:
        agent, _ = get_agent(env_id, PPOConfig(total_frames=frames), seed, cache_dir=default_cache_dir())
        buffer, _ = get_trajectories(agent, episodes=1000, seed=0, cache_dir=default_cache_dir())
        steps = stored_steps(buffer)
        mask = region_mask(steps, Region(expr))
        for fraction in (0.0, threshold):
            split = split_forget_retain(
                steps["episode"], mask, min_region_fraction=fraction, min_retain_steps=64
            )
            print(env_id, f"agent {seed}", f"min_region_fraction={fraction}", split.summary())


if __name__ == "__main__":
    main()
