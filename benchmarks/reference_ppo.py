"""A plain PyTorch + gymnasium.vector PPO, the speed reference for our TorchRL pre-training.

The same network (shared 2x64 tanh trunk, policy and value heads, orthogonal
init), the same hyper-parameters (2,048 frames per batch over 8 envs, 10 epochs
of minibatch 64, Adam 3e-4, GAE 0.95/0.99, clip 0.2, entropy 0.01, value 0.5,
grad-norm 0.5, per-minibatch advantage normalisation) and same-step autoreset,
written the way CleanRL writes it: tensors, no TensorDict.
"""

from __future__ import annotations

import math
import time

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from torch import nn


def layer(n_in, n_out, gain):
    linear = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(linear.weight, gain)
    nn.init.zeros_(linear.bias)
    return linear


class ActorCritic(nn.Module):
    def __init__(self, obs_dim, n_actions, hidden=64):
        super().__init__()
        self.trunk = nn.Sequential(
            layer(obs_dim, hidden, math.sqrt(2)), nn.Tanh(), layer(hidden, hidden, math.sqrt(2)), nn.Tanh()
        )
        self.policy = layer(hidden, n_actions, 0.01)
        self.value = layer(hidden, 1, 1.0)

    def forward(self, obs):
        hidden = self.trunk(obs)
        return self.policy(hidden), self.value(hidden).squeeze(-1)


def train(
    env_id="CartPole-v1",
    total_frames=100_000,
    seed=0,
    num_envs=8,
    frames_per_batch=2048,
    epochs=10,
    minibatch=64,
    lr=3e-4,
    gamma=0.99,
    lam=0.95,
    clip=0.2,
    ent=0.01,
    vf=0.5,
    max_grad=0.5,
):
    torch.manual_seed(seed)
    envs = SyncVectorEnv([lambda: gym.make(env_id)] * num_envs, autoreset_mode=AutoresetMode.SAME_STEP)
    obs_dim, n_actions = envs.single_observation_space.shape[0], envs.single_action_space.n
    net = ActorCritic(obs_dim, n_actions)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    steps = frames_per_batch // num_envs
    obs_buf = torch.zeros(steps, num_envs, obs_dim)
    act_buf = torch.zeros(steps, num_envs, dtype=torch.long)
    logp_buf = torch.zeros(steps, num_envs)
    rew_buf = torch.zeros(steps, num_envs)
    term_buf = torch.zeros(steps, num_envs)
    done_buf = torch.zeros(steps, num_envs)
    val_buf = torch.zeros(steps, num_envs)
    next_val_buf = torch.zeros(steps, num_envs)
    obs, _ = envs.reset(seed=seed)
    obs = torch.as_tensor(obs, dtype=torch.float32)
    frames, returns, episode_return = 0, [], np.zeros(num_envs)
    timing = {"collect": 0.0, "update": 0.0}
    while frames < total_frames:
        start = time.perf_counter()
        with torch.no_grad():
            for t in range(steps):
                logits, value = net(obs)
                dist = torch.distributions.Categorical(logits=logits)
                action = dist.sample()
                next_obs, reward, terminated, truncated, info = envs.step(action.numpy())
                done = terminated | truncated
                final_obs = next_obs.copy()
                if done.any():  # same-step autoreset: the final observation is in info
                    for i in np.nonzero(done)[0]:
                        final_obs[i] = info["final_obs"][i]
                obs_buf[t], act_buf[t], logp_buf[t], val_buf[t] = obs, action, dist.log_prob(action), value
                rew_buf[t] = torch.as_tensor(reward)
                term_buf[t] = torch.as_tensor(terminated, dtype=torch.float32)
                done_buf[t] = torch.as_tensor(done, dtype=torch.float32)
                next_val_buf[t] = net(torch.as_tensor(final_obs, dtype=torch.float32))[1]
                episode_return += reward
                for i in np.nonzero(done)[0]:
                    returns.append(episode_return[i])
                    episode_return[i] = 0
                obs = torch.as_tensor(next_obs, dtype=torch.float32)
            advantages = torch.zeros(steps, num_envs)
            last = torch.zeros(num_envs)
            for t in reversed(range(steps)):
                delta = rew_buf[t] + gamma * next_val_buf[t] * (1 - term_buf[t]) - val_buf[t]
                last = delta + gamma * lam * (1 - done_buf[t]) * last
                advantages[t] = last
            targets = advantages + val_buf
        frames += steps * num_envs
        middle = time.perf_counter()
        b_obs, b_act, b_logp = obs_buf.reshape(-1, obs_dim), act_buf.reshape(-1), logp_buf.reshape(-1)
        b_adv, b_tgt = advantages.reshape(-1), targets.reshape(-1)
        n = b_obs.shape[0]
        for _ in range(epochs):
            perm = torch.randperm(n)
            for i in range(0, n, minibatch):
                idx = perm[i : i + minibatch]
                logits, value = net(b_obs[idx])
                dist = torch.distributions.Categorical(logits=logits)
                ratio = (dist.log_prob(b_act[idx]) - b_logp[idx]).exp()
                adv = b_adv[idx]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
                value_loss = ((value - b_tgt[idx]) ** 2).mean()
                loss = policy_loss + vf * value_loss - ent * dist.entropy().mean()
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(net.parameters(), max_grad)
                opt.step()
        end = time.perf_counter()
        timing["collect"] += middle - start
        timing["update"] += end - middle
    envs.close()
    return {"frames": frames, "returns": returns, **timing}
