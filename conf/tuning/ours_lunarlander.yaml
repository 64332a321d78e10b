# @package _global_
# method=ours is avoid: on env=lunarlander it runs as method=avoid_lunarlander too.
defaults:
  - /method/avoid_lunarlander@method
