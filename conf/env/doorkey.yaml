# @package _global_
# MiniGrid's DoorKey-8x8 (pip install 'trl_unlearn[minigrid]'): pick up the key, open the door,
# reach the goal; the layout is drawn anew each episode.
defaults:
  - /region: doorkey_key_hoarding

env:
  name: doorkey
  id: MiniGridFlat-DoorKey-8x8-v0
  base_seed: 42
  pretrain_frames: 2000000
