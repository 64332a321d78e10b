# @package _global_
# Pendulum-v1: swing up and balance, a Box action (torque in [-2, 2]); returns are negative
# (0 is the best). The region is the authors' left half of the circle.
defaults:
  - /region: pendulum_left

env:
  name: pendulum
  id: Pendulum-v1
  base_seed: 42
  pretrain_frames: 200000

# TorchRL's MuJoCo PPO recipe (no entropy bonus for a TanhNormal), with Stable-Baselines3
# zoo's discount and learning rate for Pendulum: at γ 0.99 and lr 3e-4 it learns slower.
agent:
  entropy_coeff: 0.0
  gamma: 0.9
  lr: 0.001
