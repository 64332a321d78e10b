"""Exploration: offline policy iteration against the region cost (avoid, then FQE re-evaluation and a second edit).

    PYTHONPATH=. python benchmarks/results/exploration/iterate.py AGENT.pt ROUNDS KL_PER_ROUND FQE_STEPS SEED[,SEED]

Round 1 is avoid's edit (3 MC-fitted critics averaged). Each later round re-evaluates
the current policy by fitted Q evaluation on the stored transitions, starting from the
previous critics: y = (1-g) c(s) + g (1 - terminated) E_{a'~pi_k} Q_target(s', a'),
then edits pi_k within the budget and distils. 500 policy steps in all.
"""

import copy
import sys
from pathlib import Path

import torch
from tensordict import TensorDict

from trl_unlearn.agents import load_agent
from trl_unlearn.avoidance import _policy_log_probs
from trl_unlearn.costs import discounted_cost_to_go, fit_cost_critic
from trl_unlearn.data import region_mask, stored_steps
from trl_unlearn.evaluation import evaluate
from trl_unlearn.objectives import RegionAvoidanceLoss, edit_target
from trl_unlearn.pipeline import get_trajectories
from trl_unlearn.regions import Region

torch.set_num_threads(1)
G = 0.99


def q_all(critics, obs):
    return torch.stack([torch.cat([c(x) for x in obs.split(65536)]) for c in critics]).mean(0)


def fqe(critics, obs, act, nxt, cost, term, next_prob, steps, seed):
    gen = torch.Generator().manual_seed(seed)
    out = []
    for critic in critics:
        critic = copy.deepcopy(critic).train()
        target_net = copy.deepcopy(critic)
        opt = torch.optim.Adam(critic.parameters(), lr=3e-4)
        for i in range(steps):
            if i % 100 == 0:
                target_net.load_state_dict(critic.state_dict())
            idx = torch.randint(obs.shape[0], (1024,), generator=gen)
            with torch.no_grad():
                v_next = (next_prob[idx] * target_net(nxt[idx])).sum(-1)
                y = (1 - G) * cost[idx] + G * (1 - term[idx]) * v_next
            pred = critic(obs[idx]).gather(-1, act[idx].unsqueeze(-1)).squeeze(-1)
            loss = ((pred - y) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        out.append(critic.eval())
    return out


def main():
    path, rounds, kl, fqe_steps, seeds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    base = load_agent(path)
    region = Region("x[0] > 0")
    buf, _ = get_trajectories(base, episodes=1000, seed=0, cache_dir=Path("/work/main/cache"), progress=False)
    steps = stored_steps(buf)
    obs, act = steps["observation"].clone(), steps["action"].clone()
    nxt = steps["next", "observation"].clone()
    term = steps["next", "terminated"].reshape(-1).float()
    in_region = region_mask(steps, region)
    cost = in_region.float()
    support = float(sys.argv[6]) if len(sys.argv) > 6 else 0.0
    if support:
        # pessimism: leaving the stored data's central box costs as much as the region
        low, high = torch.quantile(obs[::7], support, dim=0), torch.quantile(obs[::7], 1 - support, dim=0)
        outside = ((obs < low) | (obs > high)).any(-1)
        print(f"support box {low.tolist()} {high.tolist()}: {outside.float().mean():.3f} of steps outside", flush=True)
        cost = (in_region | outside).float()
        in_region = in_region | outside
    mc = discounted_cost_to_go(steps["episode"], steps["step"], in_region, G)
    s0 = evaluate(base.policy, base.env_id, region, episodes=100, seed=10042)
    print(f"BASE {Path(path).name} frf {s0.frf:.3f} ret {s0.return_mean:.1f}", flush=True)
    for seed in [int(s) for s in seeds.split(",")]:
        agent = base.clone()
        critics = [fit_cost_critic(obs, act, mc, 2, seed=seed + 1000 * k)[0] for k in range(3)]
        gen = torch.Generator().manual_seed(seed)
        for r in range(rounds):
            log_prob = _policy_log_probs(agent, obs)
            if r > 0:
                with torch.no_grad():
                    next_prob = _policy_log_probs(agent, nxt).exp()
                critics = fqe(critics, obs, act, nxt, cost, term, next_prob, fqe_steps, seed + r)
            with torch.no_grad():
                q = q_all(critics, obs)
            adv = q - (log_prob.exp() * q).sum(-1, keepdim=True)
            target, _ = edit_target(log_prob, adv, kl)
            loss = RegionAvoidanceLoss(agent.policy)
            opt = torch.optim.Adam(agent.module.parameters(), lr=1e-3)
            for _ in range(500 // rounds):
                i = torch.randint(obs.shape[0], (256,), generator=gen)
                out = loss(TensorDict({"observation": obs[i], "target_log_prob": target[i]}, [256]))
                opt.zero_grad()
                out["loss_distill"].backward()
                opt.step()
            s = evaluate(agent.policy, base.env_id, region, episodes=100, seed=10000 + seed)
            print(f"  round {r + 1}: frf {s.frf:.3f} ret {s.return_mean:.1f} x {s.obs_mean[0]:+.2f}", flush=True)
        d = evaluate(agent.policy, base.env_id, region, episodes=100, seed=10000 + seed, deterministic=True)
        print(f"rounds {rounds} kl {kl} fqe {fqe_steps} support {support} seed {seed}: frf {s.frf:.3f} ret {s.return_mean:.1f} | det frf {d.frf:.3f} ret {d.return_mean:.1f}", flush=True)


if __name__ == "__main__":
    main()
