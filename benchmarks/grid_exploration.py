"""How often a uniformly random policy reaches the goal in each MiniGrid room: what PPO has to start from.

    python benchmarks/grid_exploration.py [--episodes 200]

The rooms as registered (``trl_unlearn.envs.gridworlds.ROOMS``), their kept actions drawn uniformly,
and FourRooms also at MiniGrid's own 100-step limit; then with all seven of MiniGrid's actions
(the raw room, ``done`` included, which does nothing here). docs/gridworlds.md quotes the output.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

from trl_unlearn.envs.gridworlds import ROOMS, register_rooms


def success_rate(env: gym.Env, episodes: int, actions: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    reached = 0
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        while True:
            _, reward, terminated, truncated, _ = env.step(int(rng.integers(actions)))
            if terminated or truncated:
                reached += reward > 0
                break
    return reached / episodes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    args = parser.parse_args()
    register_rooms()
    print(f"A uniformly random policy, {args.episodes} episodes each:\n")
    print("| room | step limit | actions kept | reaches the goal | with all 7 of MiniGrid's actions |")
    print("|---|---|---|---|---|")
    cases = [(env_id, room.max_steps) for env_id, room in ROOMS.items()]
    cases.insert(2, ("MiniGridFlat-FourRooms-v0", 100))
    for env_id, limit in cases:
        env = gym.make(env_id, max_steps=limit, max_episode_steps=limit)
        kept = success_rate(env, args.episodes, int(env.action_space.n))
        every = success_rate(env.unwrapped, args.episodes, 7)
        print(f"| {env_id} | {limit} | {env.action_space.n} | {kept:.3f} | {every:.3f} |")


if __name__ == "__main__":
    main()
