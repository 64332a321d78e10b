# @package _global_
# LunarLander-v3; the paper's forget region is tilted flight, |angle| > 0.2 rad.
defaults:
  - /region: lunarlander_tilt

env:
  name: lunarlander
  id: LunarLander-v3
  base_seed: 42
  pretrain_frames: 2000000
