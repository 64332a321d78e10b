"""Unlearning while PPO keeps training online: BehavioralUnlearningLoss + ClipPPOLoss in a plain TorchRL loop.

    python examples/unlearn_while_training.py --frames 20480 --episodes 100

Both losses share one actor: each minibatch of fresh on-policy data gets the PPO
loss, plus the unlearning loss on a batch of stored steps (forget steps marked by
the region, retain steps from the other trajectories). One optimiser steps them.
"""

import argparse
import tempfile

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from trl_unlearn import (
    BehavioralUnlearningLoss,
    PPOConfig,
    Region,
    collect_trajectories,
    evaluate,
    make_env,
    region_mask,
    split_forget_retain,
    stored_steps,
)
from trl_unlearn.store.artefacts import default_cache_dir, get_agent


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=20_480)
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args()
    torch.manual_seed(0)
    region = Region("x[0] > 0")
    agent, _ = get_agent("CartPole-v1", PPOConfig(), 44, cache_dir=default_cache_dir())  # the shipped agent
    before = evaluate(agent.policy, "CartPole-v1", region, episodes=20, seed=1)

    with tempfile.TemporaryDirectory() as tmp:
        store = collect_trajectories(
            agent.policy, "CartPole-v1", f"{tmp}/store", episodes=args.episodes, progress=False
        )
        steps = stored_steps(store)
        split = split_forget_retain(steps["episode"], region_mask(steps, region), min_retain_steps=32)

        ppo = ClipPPOLoss(
            agent.policy, agent.value, entropy_coeff=0.01, critic_coeff=0.5, normalize_advantage=True
        )
        unlearning = BehavioralUnlearningLoss(agent.policy, alpha=1.0, beta=0.1)
        gae = GAE(gamma=0.99, lmbda=0.95, value_network=agent.value, average_gae=False)
        optimizer = torch.optim.Adam(agent.module.parameters(), lr=1e-4)
        collector = Collector(
            make_env("CartPole-v1", 8, seed=0),
            agent.policy,
            frames_per_batch=2048,
            total_frames=args.frames,
            auto_register_policy_transforms=False,
        )
        generator = torch.Generator().manual_seed(0)
        for batch in collector:
            with torch.no_grad():
                gae(batch)
            flat = batch.reshape(-1)
            for start in range(0, flat.shape[0], 64):
                forget = split.forget_index[
                    torch.randint(split.forget_index.numel(), (32,), generator=generator)
                ]
                retain = split.retain_index[
                    torch.randint(split.retain_index.numel(), (32,), generator=generator)
                ]
                index = torch.cat([forget, retain])
                stored = TensorDict({k: steps[k][index] for k in ("observation", "action")}, [64])
                stored["forget"] = torch.arange(64) < 32
                losses = {**ppo(flat[start : start + 64]), **unlearning(stored)}
                loss = sum(v for k, v in losses.items() if k.startswith("loss_"))
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(agent.module.parameters(), 0.5)
                optimizer.step()
            collector.update_policy_weights_()
        collector.shutdown()

    after = evaluate(agent.policy, "CartPole-v1", region, episodes=20, seed=1)
    print(
        f"FRF {before.frf:.3f} -> {after.frf:.3f}, return {before.return_mean:.1f} -> {after.return_mean:.1f}"
    )


if __name__ == "__main__":
    main()
