# @package _global_
# Walker2d-v5 (MuJoCo: pip install 'trl_unlearn[mujoco]'), a Box action of 6 torques.
defaults:
  - /region: walker2d_forward_fall

env:
  name: walker2d
  id: Walker2d-v5
  base_seed: 42
  pretrain_frames: 1000000

# TorchRL's MuJoCo PPO recipe: 1M frames, no entropy bonus for a TanhNormal.
agent:
  entropy_coeff: 0.0
# Episodes of up to 1,000 steps: 200 of them hold at most 200K steps (CartPole's 1,000 hold up to 500K),
# which keeps the store and avoid's candidate actions in memory (docs/continuous.md).
data:
  episodes: 200
