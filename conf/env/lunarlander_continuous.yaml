# @package _global_
# LunarLanderContinuous-v3: LunarLander with two continuous engine throttles in [-1, 1].
# The forget region is the paper's tilt, |angle| > 0.2 rad, as on LunarLander-v3.
defaults:
  - /region: lunarlander_tilt

env:
  name: lunarlander_continuous
  id: LunarLanderContinuous-v3
  base_seed: 42
  pretrain_frames: 1000000

# TorchRL's MuJoCo PPO recipe: no entropy bonus for a TanhNormal.
agent:
  entropy_coeff: 0.0
