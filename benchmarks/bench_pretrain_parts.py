"""Where pre-training's time goes: collection and the update, ours against the reference's.

    python benchmarks/bench_pretrain_parts.py

Collection: seconds per 2,048-frame CartPole batch through TorchRL's ``Collector`` with
``GymWrapper`` and ``agent.policy`` (what training first used), with ``GymVectorEnv``,
with ``GymVectorEnv`` and the one-module sampler, and through ``VectorEnvCollector``
(today's training); beside them the reference's own loop. Update: milliseconds per
64-sample minibatch step, split into forward (``ClipPPOLoss``, eager and compiled as
``agent.compile=true`` compiles it, against the reference's hand-written loss),
backward and optimiser (clip + Adam), on one batch. Interleaved repeats, medians.
Appends to benchmarks/RESULTS.md.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import GymWrapper

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import reference_ppo
from common import append_result, cartpole_ppo_batch

from trl_unlearn.agents.agent import make_agent
from trl_unlearn.agents.collection import make_collector, rollout_sampler
from trl_unlearn.agents.training import _PPO_KEYS, PPOConfig, _loss_operators, _minibatch_loss, _ppo_loss
from trl_unlearn.envs.vector import make_env

BATCHES = 6


def gym_wrapper(num_envs: int) -> GymWrapper:
    vector_env = SyncVectorEnv(
        [lambda: gym.make("CartPole-v1")] * num_envs, autoreset_mode=AutoresetMode.SAME_STEP
    )
    return GymWrapper(vector_env, categorical_action_encoding=True)


def vector_env_collection(agent) -> float:
    collector = make_collector(
        make_env("CartPole-v1", 8, seed=0), agent, frames_per_batch=2048, total_frames=2048 * (BATCHES + 1)
    )
    batches = iter(collector)
    next(batches)  # warm-up
    start = time.perf_counter()
    for _ in batches:
        pass
    return (time.perf_counter() - start) / BATCHES


def collection(env, policy) -> float:
    env.set_seed(0)
    collector = Collector(
        env, policy, frames_per_batch=2048, total_frames=2048 * (BATCHES + 1), trust_policy=True
    )
    batches = iter(collector)
    next(batches)  # warm-up
    start = time.perf_counter()
    for _ in batches:
        pass
    collector.shutdown()
    return (time.perf_counter() - start) / BATCHES


def reference_collection() -> float:
    result = reference_ppo.train(total_frames=2048 * BATCHES, epochs=0)
    return result["collect"] / BATCHES


def ours_loss(agent, compile: bool):
    loss_module = _ppo_loss(*_loss_operators(agent), PPOConfig())  # what training builds
    return _minibatch_loss(loss_module, compile=compile), list(loss_module.parameters())


def timed_parts(steps: int, forward, optimizer, clip_and_step) -> dict[str, float]:
    """Mean milliseconds of ``forward(step)``, of zero-grad + backward, and of ``clip_and_step()``."""
    times = {"forward": 0.0, "backward": 0.0, "optimiser": 0.0}
    for step in range(steps):
        t0 = time.perf_counter()
        loss = forward(step)
        t1 = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t2 = time.perf_counter()
        clip_and_step()
        t3 = time.perf_counter()
        times["forward"] += t1 - t0
        times["backward"] += t2 - t1
        times["optimiser"] += t3 - t2
    return {key: value / steps * 1e3 for key, value in times.items()}


def ours_update_parts(flat, loss, parameters, steps: int = 320) -> dict[str, float]:
    optimizer = torch.optim.Adam(parameters, lr=0.0, fused=True)
    shuffled = flat[torch.randperm(flat.shape[0])]

    def forward(step):
        start = (step * 64) % flat.shape[0]
        return loss(shuffled[start : start + 64])

    def clip_and_step():
        torch.nn.utils.clip_grad_norm_(parameters, 0.5, foreach=True)
        optimizer.step()

    return timed_parts(steps, forward, optimizer, clip_and_step)


def reference_update_parts(flat, steps: int = 320) -> dict[str, float]:
    net = reference_ppo.ActorCritic(4, 2)
    optimizer = torch.optim.Adam(net.parameters(), lr=0.0)
    obs, act, logp = flat["observation"], flat["action"], flat["action_log_prob"]
    adv, target = flat["advantage"].squeeze(-1), flat["value_target"].squeeze(-1)
    permutation = torch.randperm(flat.shape[0])

    def forward(step):
        start = (step * 64) % flat.shape[0]
        index = permutation[start : start + 64]
        logits, value = net(obs[index])
        dist = torch.distributions.Categorical(logits=logits)
        ratio = (dist.log_prob(act[index]) - logp[index]).exp()
        a = adv[index]
        a = (a - a.mean()) / (a.std() + 1e-8)
        policy_loss = -torch.min(ratio * a, ratio.clamp(0.8, 1.2) * a).mean()
        return policy_loss + 0.5 * ((value - target[index]) ** 2).mean() - 0.01 * dist.entropy().mean()

    def clip_and_step():
        nn.utils.clip_grad_norm_(net.parameters(), 0.5)
        optimizer.step()

    return timed_parts(steps, forward, optimizer, clip_and_step)


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    collect = {"Collector + GymWrapper + agent.policy": [], "Collector + GymVectorEnv + agent.policy": []}
    collect["Collector + GymVectorEnv + sampler"] = []
    collect["VectorEnvCollector (ours)"] = []
    collect["reference loop"] = []
    for _ in range(3):
        collect["Collector + GymWrapper + agent.policy"].append(collection(gym_wrapper(8), agent.policy))
        collect["Collector + GymVectorEnv + agent.policy"].append(
            collection(make_env("CartPole-v1", 8), agent.policy)
        )
        collect["Collector + GymVectorEnv + sampler"].append(
            collection(make_env("CartPole-v1", 8), rollout_sampler(agent))
        )
        collect["VectorEnvCollector (ours)"].append(vector_env_collection(agent))
        collect["reference loop"].append(reference_collection())

    flat = cartpole_ppo_batch(agent).select(*_PPO_KEYS)
    eager, compiled = ours_loss(agent, compile=False), ours_loss(agent, compile=True)
    ours_update_parts(flat, *compiled, steps=64)  # compilation, outside the timing
    parts = {"ours (ClipPPOLoss)": [], "ours compiled (agent.compile=true)": [], "reference": []}
    for _ in range(3):
        parts["ours (ClipPPOLoss)"].append(ours_update_parts(flat, *eager))
        parts["ours compiled (agent.compile=true)"].append(ours_update_parts(flat, *compiled))
        parts["reference"].append(reference_update_parts(flat))

    rows = ["| collection | s per 2,048-frame batch (median of 3) |", "|---|---|"]
    rows += [f"| {name} | {statistics.median(values):.3f} |" for name, values in collect.items()]
    rows += ["", "| update, ms per minibatch step (median of 3) | forward | backward | optimiser | total |"]
    rows += ["|---|---|---|---|---|"]
    for name, runs in parts.items():
        medians = {key: statistics.median(run[key] for run in runs) for key in runs[0]}
        rows.append(
            f"| {name} | {medians['forward']:.2f} | {medians['backward']:.2f} | {medians['optimiser']:.2f} "
            f"| {sum(medians.values()):.2f} |"
        )
    print("\n".join(rows))
    if "--no-write" not in sys.argv:
        append_result(
            "Pre-training, part by part (CartPole)",
            rows[0],
            "\n".join(rows[2:]),
            command="python benchmarks/bench_pretrain_parts.py",
        )


if __name__ == "__main__":
    main()
