# @package _global_
# method=ours is avoid: the same LunarLander tuning.
defaults:
  - avoid_lunarlander
