# @package _global_
# MiniGrid's Empty-8x8 (pip install 'trl_unlearn[minigrid]'): from the top-left corner to the goal
# in the bottom-right one. The agent sees its 7x7 view and direction; behaviours read its cell
# and the other features of trl_unlearn.envs.gridworlds.
defaults:
  - /region: empty8x8_bottom_left

env:
  name: empty8x8
  id: MiniGridFlat-Empty-8x8-v0
  base_seed: 42
  pretrain_frames: 200000
