# @package _global_
# method=avoid on env=fourrooms runs as the named preset method=avoid_fourrooms.
defaults:
  - /method/avoid_fourrooms@method
