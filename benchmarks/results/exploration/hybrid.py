"""Exploration: a small environment budget of PPO on the region-shaped reward, alone or after avoid.

    PYTHONPATH=. python benchmarks/results/exploration/hybrid.py AGENT.pt ENV_STEPS FPB[,FPB] OFFLINE_KL SEED[,SEED]

FPB is the PPO batch (frames per update); OFFLINE_KL 0 skips the offline avoid step.
"""

import sys
from dataclasses import replace
from pathlib import Path

import torch
from torchrl.envs import TransformedEnv

from trl_unlearn.agents import load_agent
from trl_unlearn.avoidance import AvoidanceConfig, avoid
from trl_unlearn.data import region_mask, stored_steps
from trl_unlearn.envs import make_env
from trl_unlearn.evaluation import evaluate
from trl_unlearn.pipeline import get_trajectories
from trl_unlearn.regions import Region
from trl_unlearn.training import PPOConfig, train_ppo
from trl_unlearn.transforms import RegionRewardShaping

torch.set_num_threads(1)


def main():
    path, env_steps, fpbs, offline_kl, seeds = sys.argv[1:6]
    base = load_agent(path)
    env_id = base.env_id
    region = Region("x[0] > 0" if env_id.startswith("Cart") else "|x[4]| > 0.2")
    s0 = evaluate(base.policy, env_id, region, episodes=100, seed=10042)
    print(f"BASE {Path(path).name} frf {s0.frf:.3f} ret {s0.return_mean:.1f}", flush=True)
    for fpb in [int(v) for v in fpbs.split(",")]:
        for seed in [int(v) for v in seeds.split(",")]:
            agent = base.clone()
            if float(offline_kl) > 0:
                buf, _ = get_trajectories(base, episodes=1000, seed=0, cache_dir=Path("/work/main/cache"), progress=False)
                steps = stored_steps(buf)
                avoid(agent, steps, region_mask(steps, region), AvoidanceConfig(kl_budget=float(offline_kl), seed=seed), progress=False)
            ppo = replace(PPOConfig(), total_frames=int(env_steps), frames_per_batch=fpb)
            env = TransformedEnv(make_env(env_id, ppo.num_envs), RegionRewardShaping(region, mode="replace", penalty=-1.0))
            result = train_ppo(agent, env, ppo, seed=seed, progress=False)
            s = evaluate(agent.policy, env_id, region, episodes=100, seed=10042 + seed)
            d = evaluate(agent.policy, env_id, region, episodes=100, seed=10042 + seed, deterministic=True)
            print(
                f"fpb {fpb} offline_kl {offline_kl} seed {seed} env_steps {result.env_steps}: frf {s.frf:.3f} ret {s.return_mean:.1f}"
                f" x {s.obs_mean[0]:+.2f} | det frf {d.frf:.3f} ret {d.return_mean:.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
