# @package _global_
# CartPole-v1; the paper's forget region is the right half of the track.
defaults:
  - /region: cartpole_right

env:
  name: cartpole
  id: CartPole-v1
  base_seed: 44
  pretrain_frames: 500000
