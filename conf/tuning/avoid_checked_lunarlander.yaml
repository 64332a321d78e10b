# @package _global_
# method=avoid_checked on env=lunarlander: avoid's LunarLander preset, with the env check.
defaults:
  - /method/avoid_lunarlander@method

method:
  env_steps: 20000
