# @package _global_
# method=ours (and method=online) on env=lunarlander_continuous: LunarLander's preset
# (conf/method/online_lunarlander.yaml). The same task with a Box action: the same 1,000-step
# episodes and return spread that preset was sized for; it was not tuned on this env.
defaults:
  - /method/online_lunarlander@method
