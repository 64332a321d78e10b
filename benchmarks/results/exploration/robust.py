"""Exploration: can avoid's single-shot edit be made steadier? Critic ensembles and shorter cost horizons.

    PYTHONPATH=. python benchmarks/results/exploration/robust.py AGENT.pt VARIANT[,VARIANT] SEED[,SEED]

VARIANT is name:kl:gamma:critics, e.g. base:0.1:0.99:1, ens:0.1:0.99:3, short:0.2:0.95:1.
"""

import sys
from pathlib import Path

import torch
from tensordict import TensorDict

from trl_unlearn.agents import load_agent
from trl_unlearn.avoidance import AvoidanceConfig, _critic_advantage, _policy_log_probs
from trl_unlearn.costs import discounted_cost_to_go
from trl_unlearn.data import region_mask, stored_steps
from trl_unlearn.evaluation import evaluate
from trl_unlearn.objectives import RegionAvoidanceLoss, edit_target
from trl_unlearn.pipeline import get_trajectories
from trl_unlearn.regions import Region

torch.set_num_threads(1)


def main():
    path, variants, seeds = sys.argv[1], sys.argv[2].split(","), [int(s) for s in sys.argv[3].split(",")]
    base = load_agent(path)
    region = Region("x[0] > 0")
    buf, _ = get_trajectories(base, episodes=1000, seed=0, cache_dir=Path("/work/main/cache"), progress=False)
    steps = stored_steps(buf)
    obs, act = steps["observation"].clone(), steps["action"].clone()
    in_region = region_mask(steps, region)
    log_prob = _policy_log_probs(base, obs)
    s0 = evaluate(base.policy, base.env_id, region, episodes=100, seed=10042)
    print(f"BASE {Path(path).name} frf {s0.frf:.3f} ret {s0.return_mean:.1f}", flush=True)
    for variant in variants:
        name, kl, gamma, critics = variant.split(":")
        for seed in seeds:
            cost_to_go = discounted_cost_to_go(steps["episode"], steps["step"], in_region, float(gamma))
            advantages = [
                _critic_advantage(obs, act, cost_to_go, log_prob, AvoidanceConfig(seed=seed * 10 + k))[0]
                for k in range(int(critics))
            ]
            target, _ = edit_target(log_prob, torch.stack(advantages).mean(0), float(kl))
            agent = base.clone()
            loss = RegionAvoidanceLoss(agent.policy)
            opt = torch.optim.Adam(agent.module.parameters(), lr=1e-3)
            gen = torch.Generator().manual_seed(seed)
            for _ in range(500):
                i = torch.randint(obs.shape[0], (256,), generator=gen)
                out = loss(TensorDict({"observation": obs[i], "target_log_prob": target[i]}, [256]))
                opt.zero_grad()
                out["loss_distill"].backward()
                opt.step()
            s = evaluate(agent.policy, base.env_id, region, episodes=100, seed=10000 + seed)
            d = evaluate(agent.policy, base.env_id, region, episodes=100, seed=10000 + seed, deterministic=True)
            print(
                f"{variant} seed {seed}: frf {s.frf:.3f} ret {s.return_mean:.1f} x {s.obs_mean[0]:+.2f}"
                f" | det frf {d.frf:.3f} ret {d.return_mean:.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
