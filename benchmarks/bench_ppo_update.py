"""Milliseconds per PPO minibatch step (ClipPPOLoss, batch 64) under each optimisation we took.

    python benchmarks/bench_ppo_update.py

One 2,048-frame CartPole batch, the paper's network; each variant runs the same
3 epochs of 32 minibatches, interleaved over 3 rounds, median reported. This is
the measurement behind the choices in trl_unlearn/agents/training.py.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from common import append_result, cartpole_ppo_batch
from torchrl.objectives import ClipPPOLoss

from trl_unlearn.agents.agent import make_agent

VARIANTS = {
    "functional ClipPPOLoss, all keys, Adam": dict(functional=True, select=False, foreach=False, fused=False),
    "functional=False": dict(functional=False, select=False, foreach=False, fused=False),
    "+ select the loss's keys": dict(functional=False, select=True, foreach=False, fused=False),
    "+ foreach grad clip": dict(functional=False, select=True, foreach=True, fused=False),
    "+ fused Adam (ours)": dict(functional=False, select=True, foreach=True, fused=True),
}


def run(flat, agent, functional, select, foreach, fused) -> float:
    loss_module = ClipPPOLoss(
        agent.policy,
        agent.value,
        entropy_coeff=0.01,
        critic_coeff=0.5,
        loss_critic_type="l2",
        normalize_advantage=True,
        functional=functional,
    )
    params = list(agent.module.parameters())
    optimizer = torch.optim.Adam(params, lr=3e-4, **({"fused": True} if fused else {}))
    data = (
        flat.select("observation", "action", "action_log_prob", "advantage", "value_target")
        if select
        else flat
    )
    n, count = data.shape[0], 0
    start = time.perf_counter()
    for _ in range(3):
        permutation = torch.randperm(n)
        for i in range(0, n, 64):
            out = loss_module(data[permutation[i : i + 64]])
            loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 0.5, foreach=foreach or None)
            optimizer.step()
            count += 1
    return (time.perf_counter() - start) / count * 1000


def main() -> None:
    torch.set_num_threads(1)
    agent = make_agent("CartPole-v1", 4, 2)
    flat = cartpole_ppo_batch(agent)
    times = {name: [] for name in VARIANTS}
    for _ in range(3):
        for name, options in VARIANTS.items():
            times[name].append(run(flat, agent, **options))
    rows = [f"| {name} | {statistics.median(v):.2f} |" for name, v in times.items()]
    print("\n".join(rows))
    if "--no-write" not in sys.argv:
        append_result(
            "PPO minibatch step (ClipPPOLoss, 64 samples, CartPole network)",
            "| variant | ms per minibatch step (median of 3) |",
            "\n".join(rows),
            command="python benchmarks/bench_ppo_update.py",
        )


if __name__ == "__main__":
    main()
