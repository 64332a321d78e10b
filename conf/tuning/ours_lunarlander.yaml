# @package _global_
# method=ours (and method=online) on env=lunarlander: conf/method/online_lunarlander.yaml.
defaults:
  - /method/online_lunarlander@method
