"""BehavioralUnlearningLoss inside torchrl.trainers.Trainer, next to PPO.

    python examples/unlearn_with_trainer.py --frames 20480 --episodes 100

The Trainer owns the loop: it collects, runs the registered ops (GAE on each batch,
minibatch sampling) and steps the optimiser on the sum of every ``loss_*`` entry the
loss module returns. The loss module here is PPO on the fresh minibatch plus the
unlearning loss on a batch of stored steps: one LossModule, composed of two.
"""

import argparse
import tempfile

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss, LossModule
from torchrl.objectives.value import GAE
from torchrl.trainers import Trainer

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


class PPOWithUnlearning(LossModule):
    """ClipPPOLoss on the trainer's minibatch + BehavioralUnlearningLoss on stored steps."""

    def __init__(self, ppo: ClipPPOLoss, unlearning: BehavioralUnlearningLoss, steps, split, batch_size=32):
        super().__init__()
        self.ppo, self.unlearning = ppo, unlearning
        self.steps, self.split, self.batch_size = steps, split, batch_size
        self.generator = torch.Generator().manual_seed(0)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def stored_batch(self) -> TensorDictBase:
        n = self.batch_size
        forget = self.split.forget_index[
            torch.randint(self.split.forget_index.numel(), (n,), generator=self.generator)
        ]
        retain = self.split.retain_index[
            torch.randint(self.split.retain_index.numel(), (n,), generator=self.generator)
        ]
        index = torch.cat([forget, retain])
        batch = TensorDict({k: self.steps[k][index] for k in ("observation", "action")}, [2 * n])
        batch["forget"] = torch.arange(2 * n) < n
        return batch

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return TensorDict({**self.ppo(tensordict), **self.unlearning(self.stored_batch())})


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
        loss = PPOWithUnlearning(
            ClipPPOLoss(
                agent.policy, agent.value, entropy_coeff=0.01, critic_coeff=0.5, normalize_advantage=True
            ),
            BehavioralUnlearningLoss(agent.policy, alpha=1.0, beta=0.1),
            steps,
            split,
        )
        gae = GAE(gamma=0.99, lmbda=0.95, value_network=agent.value, average_gae=False)
        collector = Collector(
            make_env("CartPole-v1", 8, seed=0),
            agent.policy,
            frames_per_batch=2048,
            total_frames=args.frames,
            auto_register_policy_transforms=False,
        )
        trainer = Trainer(
            collector=collector,
            total_frames=args.frames,
            frame_skip=1,
            optim_steps_per_batch=32,
            loss_module=loss,
            optimizer=torch.optim.Adam(agent.module.parameters(), lr=1e-4),
            clip_grad_norm=True,
            clip_norm=0.5,
            progress_bar=False,
            save_trainer_file=None,
        )

        def advantage(batch: TensorDictBase) -> TensorDictBase:
            with torch.no_grad():
                gae(batch)
            return batch.reshape(-1)

        trainer.register_op("batch_process", advantage)
        trainer.register_op("process_optim_batch", lambda batch: batch[torch.randint(batch.shape[0], (64,))])
        trainer.train()
        collector.shutdown()
    after = evaluate(agent.policy, "CartPole-v1", region, episodes=20, seed=1)
    print(
        f"FRF {before.frf:.3f} -> {after.frf:.3f}, return {before.return_mean:.1f} -> {after.return_mean:.1f}"
    )


if __name__ == "__main__":
    main()
