# @package _global_
# method=ours is avoid: on env=fourrooms it runs as method=avoid_fourrooms too.
defaults:
  - /method/avoid_fourrooms@method
