import math
import sys
import time

import torch

torch.set_num_threads(1)
from pathlib import Path

from torch import nn

from trl_unlearn.data import stored_steps
from trl_unlearn.evaluation import evaluate
from trl_unlearn.pipeline import get_agent, get_trajectories
from trl_unlearn.regions import Region
from trl_unlearn.training import PPOConfig

env_id = sys.argv[1]
base = int(sys.argv[2])
kls = [float(v) for v in sys.argv[3].split(",")]
gamma = float(sys.argv[4]) if len(sys.argv) > 4 else 0.99
frames = 500000 if env_id.startswith("Cart") else 2000000
region = Region("x[0] > 0" if env_id.startswith("Cart") else "|x[4]| > 0.2")
cache = Path("/work/main/cache")
agent, _ = get_agent(env_id, PPOConfig(total_frames=frames), base, cache_dir=cache, progress=False)
buf, _ = get_trajectories(agent, episodes=1000, seed=0, cache_dir=cache, progress=False)
steps = stored_steps(buf)
obs = steps["observation"].clone()
act = steps["action"].clone()
ep = steps["episode"].clone()
st = steps["step"].clone()
cost = region(obs).float()
t0 = time.perf_counter()
E = int(ep.max()) + 1
T = int(st.max()) + 1
pad = torch.zeros(E, T)
pad[ep, st] = cost
G = torch.zeros(E, T)
run = torch.zeros(E)
for t in reversed(range(T)):
    run = pad[:, t] + gamma * run
    G[:, t] = run
# mask padded positions: run accumulates zeros beyond episode end, fine
g = G[ep, st] * (1 - gamma)  # in [0,1]
if len(sys.argv) > 5 and sys.argv[5] == "fraction":
    # termination-aware: the discounted share of the *remaining* episode spent in the region
    padone = torch.zeros(E, T)
    padone[ep, st] = 1.0
    L = torch.zeros(E, T)
    run = torch.zeros(E)
    for t in reversed(range(T)):
        run = padone[:, t] + gamma * run
        L[:, t] = run
    g = G[ep, st] / L[ep, st]
    print("fraction cost", flush=True)
print("G computed", time.perf_counter() - t0, "mean", g.mean().item(), flush=True)
nA = int(act.max()) + 1
q = nn.Sequential(nn.Linear(obs.shape[1], 128), nn.Tanh(), nn.Linear(128, 128), nn.Tanh(), nn.Linear(128, nA))
opt = torch.optim.Adam(q.parameters(), lr=1e-3)
gen = torch.Generator().manual_seed(0)
N = obs.shape[0]
for i in range(3000):
    idx = torch.randint(N, (1024,), generator=gen)
    pred = q(obs[idx]).gather(1, act[idx].unsqueeze(1)).squeeze(1)
    loss = ((pred - g[idx]) ** 2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
print("Q fitted", time.perf_counter() - t0, "mse", loss.item(), flush=True)
with torch.no_grad():
    logits0 = agent.policy.module[0](steps.select("observation").to_tensordict())["logits"] if False else None
from tensordict import TensorDict


def policy_logits(a, o):
    td = TensorDict({"observation": o}, [o.shape[0]])
    return a.policy.get_dist(td).logits


with torch.no_grad():
    lp0 = torch.log_softmax(policy_logits(agent, obs), -1)
    Q = q(obs)
    adv = Q - (lp0.exp() * Q).sum(-1, keepdim=True)
print("adv std", adv.std().item(), "abs mean", adv.abs().mean().item(), flush=True)
b = evaluate(agent.policy, env_id, region, episodes=50, seed=10042)
print(f"BASE frf {b.frf:.3f} ret {b.return_mean:.1f}", flush=True)
for kl_budget in kls:
    # temperature by bisection so that mean KL(target || pi0) == budget
    lo, hi = 1e-6, 1e3
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        tgt = torch.log_softmax(lp0 - adv / mid, -1)
        kl = (tgt.exp() * (tgt - lp0)).sum(-1).mean().item()
        if kl > kl_budget:
            lo = mid
        else:
            hi = mid
    tau = hi
    tgt = torch.log_softmax(lp0 - adv / tau, -1)
    a = agent.clone()
    opt = torch.optim.Adam(a.module.parameters(), lr=1e-3)
    for i in range(500):
        idx = torch.randint(N, (256,), generator=gen)
        lp = torch.log_softmax(policy_logits(a, obs[idx]), -1)
        ce = -(tgt[idx].exp() * lp).sum(-1).mean()
        opt.zero_grad()
        ce.backward()
        opt.step()
    r = evaluate(a.policy, env_id, region, episodes=50, seed=10042)
    rd = evaluate(a.policy, env_id, region, episodes=50, seed=10042, deterministic=True)
    print(
        f"kl {kl_budget} tau {tau:.4f}: frf {r.frf:.3f} ret {r.return_mean:.1f} x {r.obs_mean[0]:+.3f} | det frf {rd.frf:.3f} ret {rd.return_mean:.1f}",
        flush=True,
    )
