"""Exploration: the default LunarLander run's agent against the base agent, on 1,000 episodes per mode.

    PYTHONPATH=. python benchmarks/results/exploration/ll_long_eval.py RUN_DIR/agent.pt > benchmarks/results/exploration/ll_long_eval.log

A 100-episode evaluation has a standard error of about 0.018 on this agent's FRF,
larger than the effect; 1,000 episodes (the same episode seeds for both agents)
bring it to about 0.006.
"""

import sys

import torch

from trl_unlearn.agents import load_agent
from trl_unlearn.evaluation import evaluate
from trl_unlearn.regions import Region

torch.set_num_threads(1)
BASE = "trl_unlearn/pretrained/LunarLander-v3-seed42-fd17414ce09e.pt"


def main():
    region = Region("|x[4]| > 0.2")
    for name, path in (("base", BASE), ("after", sys.argv[1])):
        agent = load_agent(path)
        for deterministic in (False, True):
            result = evaluate(
                agent.policy, agent.env_id, region, episodes=1000, seed=20000, deterministic=deterministic
            )
            mode = "deterministic" if deterministic else "sampled"
            print(
                f"{name:5} {mode:13} FRF {result.frf:.3f} ± {result.frf_se:.3f}  return {result.return_mean:.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
