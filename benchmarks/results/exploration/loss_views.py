"""Exploration: does ClipPPOLoss get faster with flatter actor/critic modules, or compiled?

    PYTHONPATH=. python benchmarks/results/exploration/loss_views.py > benchmarks/results/exploration/loss_views.log

One 2,048-frame CartPole batch, the paper's network, minibatch steps of 64 (forward,
backward, foreach clip, fused Adam), 3 epochs per measurement, medians of 5 interleaved
rounds, in ms per step:
  agent   - the agent's own ActorValueOperator views (what training uses);
  flat    - the actor as one TensorDictModule (trunk + head) and the critic likewise;
  once    - the actor also writes the trunk's output and the critic is the value head
            on it, so the trunk runs once (not bit-identical to the two-pass gradient);
  once, no explained variance - the same with log_explained_variance=False;
then torch.compile of the `once` loss: the first epoch (compilation) and compiled steps.
"""

import statistics
import time

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.collectors import Collector
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from trl_unlearn.agents import make_agent
from trl_unlearn.envs import make_env
from trl_unlearn.training import _PPO_KEYS

torch.set_num_threads(1)


class Chain(nn.Module):
    def __init__(self, first, second):
        super().__init__()
        self.first, self.second = first, second

    def forward(self, x):
        return self.second(self.first(x))


class TrunkAndLogits(nn.Module):
    def __init__(self, trunk, head):
        super().__init__()
        self.trunk, self.head = trunk, head

    def forward(self, x):
        hidden = self.trunk(x)
        return self.head(hidden), hidden


def loss(actor, critic, **kwargs):
    return ClipPPOLoss(
        actor,
        critic,
        entropy_coeff=0.01,
        critic_coeff=0.5,
        loss_critic_type="l2",
        normalize_advantage=True,
        functional=False,
        **kwargs,
    )


def main():
    torch.manual_seed(0)
    agent = make_agent("CartPole-v1", 4, 2)
    collector = Collector(
        make_env("CartPole-v1", 8, seed=0), agent.policy, frames_per_batch=2048, total_frames=2048
    )
    batch = next(iter(collector))
    collector.shutdown()
    GAE(gamma=0.99, lmbda=0.95, value_network=agent.value, average_gae=False)(batch)
    flat = batch.reshape(-1).select(*_PPO_KEYS)
    trunk = agent.module.module[0].module
    policy_head = agent.module.get_policy_head().module[0].module
    value_head = agent.module.get_value_head().module

    def actor(module, out_keys):
        return ProbabilisticActor(
            TensorDictModule(module, in_keys=["observation"], out_keys=out_keys),
            in_keys=["logits"],
            distribution_class=Categorical,
            return_log_prob=True,
        )

    variants = {
        "agent": loss(agent.policy, agent.value),
        "flat": loss(
            actor(Chain(trunk, policy_head), ["logits"]),
            ValueOperator(Chain(trunk, value_head), in_keys=["observation"]),
        ),
        "once": loss(
            actor(TrunkAndLogits(trunk, policy_head), ["logits", "hidden"]),
            ValueOperator(value_head, in_keys=["hidden"]),
        ),
        "once, no explained variance": loss(
            actor(TrunkAndLogits(trunk, policy_head), ["logits", "hidden"]),
            ValueOperator(value_head, in_keys=["hidden"]),
            log_explained_variance=False,
        ),
    }
    parameters = list(agent.module.parameters())
    optimizer = torch.optim.Adam(parameters, lr=0.0, fused=True)

    def run(loss_module):
        start, count = time.perf_counter(), 0
        for _ in range(3):
            shuffled = flat[torch.randperm(flat.shape[0])]
            for i in range(0, flat.shape[0], 64):
                out = loss_module(shuffled[i : i + 64])
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                optimizer.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(parameters, 0.5, foreach=True)
                optimizer.step()
                count += 1
        return (time.perf_counter() - start) / count * 1e3

    times = {name: [] for name in variants}
    for _ in range(5):
        for name, loss_module in variants.items():
            times[name].append(run(loss_module))
    for name, values in times.items():
        print(f"{name}: {statistics.median(values):.2f} ms per step")
    compiled = torch.compile(variants["once"])
    start = time.perf_counter()
    run(compiled)
    print(f"compiled: first 3 epochs (compilation included) {time.perf_counter() - start:.1f} s")
    print(f"compiled: {statistics.median(run(compiled) for _ in range(5)):.2f} ms per step")


if __name__ == "__main__":
    main()
