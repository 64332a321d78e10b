# avoid as measured best on LunarLander, where it edits only the in-region states
# (region.neighbourhood): a KL budget of 0.07 per edited state lowered the FRF in both
# action modes on 5 and 6 of 6 seeds with no collapse; the general default 0.1 collapsed
# 2 of 6 (README, "On LunarLander"; benchmarks/results/lunarlander_avoid_region/).
# method=avoid and method=ours run as this preset on env=lunarlander (tuning/).
defaults:
  - avoid
  - _self_
kl_budget: 0.07
