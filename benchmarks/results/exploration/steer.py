"""Exploration: variants of method=avoid's critic and target on one agent, several batch seeds.

    PYTHONPATH=. python benchmarks/results/exploration/steer.py AGENT.pt VARIANT[,VARIANT...] KL[,KL] SEED[,SEED]

VARIANT is critic[+reward]: critic `mc` (Q_c regressed on the Monte-Carlo cost-to-go,
as avoid does), `td` (V_c regressed on it, then Q_c on the one-step target
(1-γ)c(s) + γ V_c(s')); `+reward` adds the agent's own reward advantage
(r + γ V(s') - V(s) through a Q_r fitted on the one-step target) to the edit,
in the same units: A = A_c - (1-γ) A_r.
"""

import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from trl_unlearn.agents import load_agent
from trl_unlearn.avoidance import _policy_log_probs
from trl_unlearn.costs import CostCritic, discounted_cost_to_go, fit_cost_critic
from trl_unlearn.data import stored_steps
from trl_unlearn.evaluation import evaluate
from trl_unlearn.objectives import RegionAvoidanceLoss, edit_target
from trl_unlearn.pipeline import get_trajectories
from trl_unlearn.regions import Region

torch.set_num_threads(1)
GAMMA = 0.99


def fit_v(obs, target, steps=3000, seed=0):
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    v = CostCritic(obs.shape[1], 1)
    opt = torch.optim.Adam(v.parameters(), lr=1e-3)
    for _ in range(steps):
        i = torch.randint(obs.shape[0], (1024,), generator=gen)
        loss = ((v(obs[i]).squeeze(-1) - target[i]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return v


def main():
    agent_path, variants, kls, seeds = sys.argv[1], sys.argv[2].split(","), sys.argv[3], sys.argv[4]
    base = load_agent(agent_path)
    env_id = base.env_id
    region = Region("x[0] > 0" if env_id.startswith("Cart") else "|x[4]| > 0.2")
    cache = Path("/work/main/cache")
    buf, _ = get_trajectories(base, episodes=1000, seed=0, cache_dir=cache, progress=False)
    steps = stored_steps(buf)
    obs = steps["observation"].clone()
    nxt = steps["next", "observation"].clone()
    term = steps["next", "terminated"].clone().squeeze(-1).float()
    rew = steps["next", "reward"].clone().squeeze(-1)
    act = steps["action"].clone()
    cost = region(obs).float()
    n_actions = base.metadata["n_actions"]
    mc = discounted_cost_to_go(steps["episode"], steps["step"], cost, GAMMA)
    s0 = evaluate(base.policy, env_id, region, episodes=100, seed=10042)
    d0 = evaluate(base.policy, env_id, region, episodes=100, seed=10042, deterministic=True)
    print(f"BASE {Path(agent_path).name} frf {s0.frf:.3f} ret {s0.return_mean:.1f} | det {d0.frf:.3f} {d0.return_mean:.1f}", flush=True)
    log_prob = _policy_log_probs(base, obs)
    with torch.no_grad():
        v_agent = lambda o: base.value(TensorDict({"observation": o}, [o.shape[0]]))["state_value"].squeeze(-1)
        reward_target = rew + GAMMA * (1 - term) * v_agent(nxt)
    for variant in variants:
        critic_kind, *extra = variant.split("+")
        for seed in [int(s) for s in seeds.split(",")]:
            t0 = time.perf_counter()
            if critic_kind == "mc":
                q, _ = fit_cost_critic(obs, act, mc, n_actions, seed=seed)
            else:
                v = fit_v(obs, mc, seed=seed)
                with torch.no_grad():
                    # next-step cost counts in the region occupancy of s'
                    target = (1 - GAMMA) * cost + GAMMA * (1 - term) * v(nxt).squeeze(-1)
                q, _ = fit_cost_critic(obs, act, target, n_actions, seed=seed)
            with torch.no_grad():
                qc = q(obs)
                adv = qc - (log_prob.exp() * qc).sum(-1, keepdim=True)
            if "reward" in extra:
                qr, _ = fit_cost_critic(obs, act, reward_target, n_actions, seed=seed)
                with torch.no_grad():
                    r = qr(obs)
                    adv = adv - (1 - GAMMA) * (r - (log_prob.exp() * r).sum(-1, keepdim=True))
            for kl in [float(k) for k in kls.split(",")]:
                target_lp, tau = edit_target(log_prob, adv, kl)
                agent = base.clone()
                loss_module = RegionAvoidanceLoss(agent.policy)
                opt = torch.optim.Adam(agent.module.parameters(), lr=1e-3)
                gen = torch.Generator().manual_seed(seed)
                for _ in range(500):
                    i = torch.randint(obs.shape[0], (256,), generator=gen)
                    out = loss_module(TensorDict({"observation": obs[i], "target_log_prob": target_lp[i]}, [256]))
                    opt.zero_grad()
                    out["loss_distill"].backward()
                    opt.step()
                s = evaluate(agent.policy, env_id, region, episodes=100, seed=10042 + seed)
                d = evaluate(agent.policy, env_id, region, episodes=100, seed=10042 + seed, deterministic=True)
                print(
                    f"{variant} kl {kl} seed {seed}: frf {s.frf:.3f} ret {s.return_mean:.1f} x {s.obs_mean[0]:+.2f}"
                    f" | det frf {d.frf:.3f} ret {d.return_mean:.1f} ({time.perf_counter() - t0:.0f}s)",
                    flush=True,
                )


if __name__ == "__main__":
    main()
