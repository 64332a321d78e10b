# @package _global_
# method=avoid_offline on env=lunarlander: avoid's LunarLander preset, from stored data alone.
defaults:
  - /method/avoid_lunarlander@method

method:
  env_steps: 0
