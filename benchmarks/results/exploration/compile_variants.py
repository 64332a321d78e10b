"""What compiling buys in one PPO minibatch step, and what a first compilation costs.

    python benchmarks/results/exploration/compile_variants.py > benchmarks/results/exploration/compile_variants.log

Variants, each timed over 640 steps on one CartPole batch, interleaved five times
(medians): eager; the minibatch loss compiled as ``agent.compile=true`` does; that plus
a compiled clip-and-Adam step; that plus a critic that reads the trunk's output from
the actor's pass (the trunk once). Then, in a child process with an empty inductor cache, the time of the first
compiled call (a first compilation on a machine) against a second process that finds
the cache warm.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import torch
from common import cartpole_ppo_batch, git_commit, machine_line
from torchrl.objectives import ClipPPOLoss

from trl_unlearn.agents import make_agent
from trl_unlearn.training import _PPO_KEYS, _minibatch_loss


def variant(agent, *, compile_loss=False, compile_step=False, trunk_once=False):
    critic = agent.module.get_value_head() if trunk_once else agent.value
    loss_module = ClipPPOLoss(
        agent.policy,
        critic,
        entropy_coeff=0.01,
        critic_coeff=0.5,
        loss_critic_type="l2",
        functional=False,
        log_explained_variance=False,
    )
    parameters = list(loss_module.parameters())
    optimizer = torch.optim.Adam(parameters, lr=1e-5, fused=True)
    loss = _minibatch_loss(loss_module, compile=False)
    if compile_loss:
        loss = torch.compile(loss)

    def step():
        torch.nn.utils.clip_grad_norm_(parameters, 0.5, foreach=True)
        optimizer.step()

    return loss, torch.compile(step) if compile_step else step, optimizer


def run(flat, built, steps=640) -> float:
    loss, step, optimizer = built
    shuffled = flat[torch.randperm(flat.shape[0])]
    start = time.perf_counter()
    for i in range(steps):
        first = (i * 64) % flat.shape[0]
        total = loss(shuffled[first : first + 64])
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        step()
    return (time.perf_counter() - start) / steps * 1e3


def first_call_seconds() -> float:
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    flat = cartpole_ppo_batch(agent).select(*_PPO_KEYS)
    built = variant(agent, compile_loss=True)
    start = time.perf_counter()
    run(flat, built, steps=1)
    return time.perf_counter() - start


def main() -> None:
    torch.set_num_threads(1)
    if "--first-call" in sys.argv:
        print(f"{first_call_seconds():.1f}")
        return
    print(f"# {machine_line()}, commit {git_commit()}, {time.strftime('%Y-%m-%d %H:%M')}")
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    flat = cartpole_ppo_batch(agent).select(*_PPO_KEYS)
    variants = {
        "eager": {},
        "loss compiled (agent.compile=true)": {"compile_loss": True},
        "loss and clip + Adam compiled": {"compile_loss": True, "compile_step": True},
        "loss and clip + Adam compiled, trunk once": {
            "compile_loss": True,
            "compile_step": True,
            "trunk_once": True,
        },
    }
    built = {}
    for name, settings in variants.items():
        built[name] = variant(agent, **settings)
        start = time.perf_counter()
        run(flat, built[name], steps=64)
        print(f"{name}: first 64 steps (compilation included) {time.perf_counter() - start:.1f} s")
    times = {name: [] for name in variants}
    for _ in range(5):
        for name in variants:
            times[name].append(run(flat, built[name]))
    for name, values in times.items():
        print(f"{name}: {statistics.median(values):.2f} ms per step ({', '.join(f'{v:.2f}' for v in values)})")
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache}
        command = [sys.executable, __file__, "--first-call"]
        cold = subprocess.run(command, env=env, capture_output=True, text=True, check=True).stdout.split()[-1]
        warm = subprocess.run(command, env=env, capture_output=True, text=True, check=True).stdout.split()[-1]
    print(f"first compiled call in a new process: {cold} s with an empty inductor cache, {warm} s with it warm")


if __name__ == "__main__":
    main()
