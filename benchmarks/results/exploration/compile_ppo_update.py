"""Exploration (issue 5): does torch.compile speed up the ClipPPOLoss minibatch step on a CPU?

    PYTHONPATH=. python benchmarks/results/exploration/compile_ppo_update.py

Eager against torch.compile(ClipPPOLoss) on the same 2,048-frame CartPole batch,
ms per minibatch step (forward, backward, clip, fused Adam), and the compile time.
"""

import sys
import time

import torch

sys.path.insert(0, ".")
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from trl_unlearn.agents import make_agent
from trl_unlearn.envs import make_env
torch.set_num_threads(1)
agent = make_agent("CartPole-v1", 4, 2)
col = Collector(make_env("CartPole-v1", 8, seed=0), agent.policy, frames_per_batch=2048, total_frames=2048, auto_register_policy_transforms=False)
batch = next(iter(col))
GAE(gamma=0.99, lmbda=0.95, value_network=agent.value, average_gae=False)(batch)
flat = batch.reshape(-1).select("observation", "action", "action_log_prob", "advantage", "value_target")
def make():
    return ClipPPOLoss(agent.policy, agent.value, entropy_coeff=0.01, critic_coeff=0.5, loss_critic_type="l2", normalize_advantage=True, functional=False)
params = list(agent.module.parameters())
opt = torch.optim.Adam(params, lr=3e-4, fused=True)
def step(lm, mb):
    out = lm(mb)
    loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    opt.zero_grad(); loss.backward()
    torch.nn.utils.clip_grad_norm_(params, 0.5, foreach=True); opt.step()
def bench(lm, epochs=3):
    n=2048; c=0; t=time.perf_counter()
    for _ in range(epochs):
        p=torch.randperm(n)
        for i in range(0,n,64):
            step(lm, flat[p[i:i+64]]); c+=1
    return (time.perf_counter()-t)/c*1000
lm = make()
print("eager", bench(lm), bench(lm))
mode = sys.argv[1] if len(sys.argv)>1 else "default"
t=time.perf_counter()
clm = torch.compile(lm, mode=None if mode=="default" else mode, dynamic=False)
try:
    print("first", bench(clm, 1), "compile+1 epoch s", time.perf_counter()-t)
    print("compiled", bench(clm), bench(clm))
except Exception as e:
    print("compile failed", type(e).__name__, str(e)[:500])
