# @package _global_
# MiniGrid's FourRooms (pip install 'trl_unlearn[minigrid]') with its doors fixed, the goal at
# (13, 3) in the top-right room as the authors' corpus pins it, and a start anywhere in the
# bottom-left room: two routes to the goal, through the top-left or the bottom-right room.
# Unless a method is named, it runs method=plan: the layout is fixed, so the stored episodes map
# the room, and avoid (method=ours) declined every FourRooms agent measured (docs/gridworlds.md).
defaults:
  - /region: fourrooms_bottom_right
  - override /method: plan

env:
  name: fourrooms
  id: MiniGridFlat-FourRooms-v0
  base_seed: 42
  pretrain_frames: 1500000
