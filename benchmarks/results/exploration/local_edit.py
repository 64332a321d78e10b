"""Exploration: avoid on LunarLander with the policy edited only near the region.

    PYTHONPATH=. python benchmarks/results/exploration/local_edit.py THRESHOLD[,THRESHOLD] KL[,KL] SEED[,SEED]

The default avoid tilts the policy at every stored state; on LunarLander every
budget tried cost return (README). Here the cost advantage is zeroed at states
with |angle| <= THRESHOLD, so the target equals the policy there and only the
states near or in the region (|angle| > 0.2) are edited. THRESHOLD 0 is the default.
"""

import sys
from pathlib import Path

import torch

from trl_unlearn import avoidance
from trl_unlearn.agents import load_agent
from trl_unlearn.avoidance import AvoidanceConfig, avoid
from trl_unlearn.data import region_mask, stored_steps
from trl_unlearn.evaluation import evaluate
from trl_unlearn.pipeline import get_trajectories
from trl_unlearn.regions import Region

torch.set_num_threads(1)
AGENT = "trl_unlearn/pretrained/LunarLander-v3-seed42-fd17414ce09e.pt"


def main():
    thresholds = [float(t) for t in sys.argv[1].split(",")]
    budgets = [float(k) for k in sys.argv[2].split(",")]
    seeds = [int(s) for s in sys.argv[3].split(",")]
    base = load_agent(AGENT)
    region = Region("|x[4]| > 0.2")
    buf, _ = get_trajectories(base, episodes=1000, seed=0, cache_dir=Path("/work/main/cache"), progress=False)
    steps = stored_steps(buf)
    in_region = region_mask(steps, region)
    original = avoidance._advantage
    for seed in seeds:
        s0 = evaluate(base.policy, base.env_id, region, episodes=100, seed=10000 + seed)
        print(f"BASE seed {seed}: frf {s0.frf:.3f} ret {s0.return_mean:.1f}", flush=True)
        for threshold in thresholds:

            def local(critics, observation, log_prob, threshold=threshold):
                advantage = original(critics, observation, log_prob)
                return advantage * (observation[:, 4].abs() > threshold).unsqueeze(-1)

            avoidance._advantage = local
            for kl in budgets:
                agent = base.clone()
                avoid(agent, steps, in_region, AvoidanceConfig(kl_budget=kl, seed=seed), progress=False)
                s = evaluate(agent.policy, base.env_id, region, episodes=100, seed=10000 + seed)
                d = evaluate(
                    agent.policy, base.env_id, region, episodes=100, seed=10000 + seed, deterministic=True
                )
                print(
                    f"threshold {threshold} kl {kl} seed {seed}: frf {s.frf:.3f} ret {s.return_mean:.1f}"
                    f" | det frf {d.frf:.3f} ret {d.return_mean:.1f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
