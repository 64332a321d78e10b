"""Exploration: milliseconds per cost-critic regression step at 128 and 64 hidden units.

    PYTHONPATH=. python benchmarks/results/exploration/critic_width.py > benchmarks/results/exploration/critic_width.log

fit_cost_critic's step (batch 1,024, Adam) on 500,000 random CartPole-sized steps,
300 steps per measurement, widths interleaved over 3 rounds, medians, one torch thread.
"""

import statistics
import time

import torch

from trl_unlearn.costs import fit_cost_critic

torch.set_num_threads(1)


def main():
    n = 500_000
    generator = torch.Generator().manual_seed(0)
    observation = torch.randn(n, 4, generator=generator)
    action = torch.randint(0, 2, (n,), generator=generator)
    target = torch.rand(n, generator=generator)
    times = {128: [], 64: []}
    for _ in range(3):
        for hidden in times:
            start = time.perf_counter()
            fit_cost_critic(observation, action, target, 2, steps=300, hidden=hidden)
            times[hidden].append((time.perf_counter() - start) / 300 * 1e3)
    for hidden, values in times.items():
        print(f"{hidden} units: {statistics.median(values):.2f} ms per step")
    print(f"ratio 64/128: {statistics.median(times[64]) / statistics.median(times[128]):.2f}")


if __name__ == "__main__":
    main()
