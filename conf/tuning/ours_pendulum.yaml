# @package _global_
# method=ours (and method=online) on env=pendulum: conf/method/online_pendulum.yaml.
defaults:
  - /method/online_pendulum@method
