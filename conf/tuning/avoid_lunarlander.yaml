# @package _global_
# method=avoid on env=lunarlander runs as the named preset method=avoid_lunarlander.
defaults:
  - /method/avoid_lunarlander@method
